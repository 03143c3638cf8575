"""MPC: the condensed programme, its solver, and its relation to LQG."""

import gymnasium as gym
import numpy as np
import pytest
from scipy.linalg import cholesky, solve_triangular
from scipy.optimize import lsq_linear

import rail_env  # noqa: F401
from agents import LQGController, MPCController
from agents.lqr import discrete_lqr
from agents.mpc import box_qp, condensed_qp
from agents.rollout import run_episodes
from rail_env.scenarios import eval_seeds

SENSORS = {"placement": "secondary", "actuator": "ideal", "track": "random"}


def exact_box_qp(hess, f):
    """The reference: ``min U'HU + 2f'U, |U| <= 1`` as least squares ``|L'U + L^-1 f|²``."""
    low = cholesky(hess, lower=True)
    target = -solve_triangular(low, f, lower=True)
    return lsq_linear(low.T, target, bounds=(-1.0, 1.0), method="bvls", tol=1e-14).x


def test_unconstrained_first_move_is_the_lqr_gain():
    """With the Riccati solution as terminal cost, the horizon's optimum starts with -K x0
    (Bellman): checked against python-control's dlqr on a random system with a cross term."""
    rng = np.random.default_rng(0)
    a = rng.normal(scale=0.5, size=(4, 4))
    b = rng.normal(size=(4, 2))
    c = rng.normal(size=(3, 4))
    q = c.T @ c + 0.1 * np.eye(4)
    r = np.diag([0.5, 2.0])
    n = 0.05 * rng.normal(size=(4, 2))
    k, p = discrete_lqr(a, b, q, r, n)
    for horizon in (1, 5):
        hess, lin = condensed_qp(a, b, q, r, n, p, horizon)
        first = -np.linalg.solve(hess, lin)[:2]
        np.testing.assert_allclose(first, -k, rtol=1e-8, atol=1e-10)


def test_condensed_cost_is_the_simulated_cost():
    rng = np.random.default_rng(1)
    a, b = rng.normal(scale=0.4, size=(3, 3)), rng.normal(size=(3, 1))
    q, r, n, p = np.diag([1.0, 2.0, 0.5]), np.eye(1), 0.1 * rng.normal(size=(3, 1)), np.eye(3)
    x0, u = rng.normal(size=3), rng.normal(size=(4, 1))
    hess, lin = condensed_qp(a, b, q, r, n, p, 4)
    x, cost = x0, 0.0
    for k in range(4):
        cost += x @ q @ x + u[k] @ r @ u[k] + 2 * x @ n @ u[k]
        x = a @ x + b @ u[k]
    cost += x @ p @ x
    x, free = x0, 0.0  # the part in x0 alone: the cost with U = 0
    for _ in range(4):
        free += x @ q @ x
        x = a @ x
    free += x @ p @ x
    flat = u.reshape(-1)
    assert flat @ hess @ flat + 2 * x0 @ lin.T @ flat + free == pytest.approx(cost, rel=1e-12)


def test_box_qp_matches_scipy_lsq_linear():
    rng = np.random.default_rng(2)
    m = rng.normal(size=(12, 12))
    hess = m @ m.T + 0.5 * np.eye(12)
    f = rng.normal(scale=8.0, size=(5, 12))  # large enough that bounds bind
    u = box_qp(hess, f, np.zeros_like(f), 3000)
    for row in range(5):
        exact = exact_box_qp(hess, f[row])
        assert np.abs(exact).max() == pytest.approx(1.0)  # the box is active
        np.testing.assert_allclose(u[row], exact, atol=1e-6)


@pytest.mark.parametrize("observation", ["sensors", "full"])
def test_mpc_is_lqg_where_the_force_limit_is_not_reached(observation):
    # a smooth track: no saturation
    kw = {**SENSORS, "spectrum": "fra6", "speed": 10.0, "observation": observation}
    env = gym.make("QuarterBogie-v0", **kw)
    lqg, mpc = LQGController.from_env(env), MPCController.from_env(env)
    obs, _ = env.reset(seed=0)
    for _ in range(300):
        a_lqg, _ = lqg.predict(obs)
        a_mpc, _ = mpc.predict(obs)
        assert np.abs(mpc._plan).max() < 0.99  # no command of the plan at the limit
        np.testing.assert_allclose(a_mpc, a_lqg, atol=1e-6)  # measured 2e-9
        obs, *_ = env.step(a_lqg)


def test_mpc_solves_its_programme_when_saturated():
    env = gym.make("QuarterBogie-v0", **SENSORS)
    mpc = MPCController.from_env(env, design_weights={"effort": 0.001})
    obs, _ = env.reset(seed=eval_seeds(1)[0])
    worst, saturated = 0.0, 0
    for _ in range(400):
        action, _ = mpc.predict(obs)
        estimate = np.hstack([mpc._last, mpc._track])
        if np.abs(mpc._plan).max() > 0.999:  # the limit binds in the plan
            exact = exact_box_qp(mpc.hessian, (estimate @ mpc._lin)[0])
            worst = max(worst, float(np.abs(action[0] - exact[0])))
            saturated += 1
        obs, *_ = env.step(action)
    assert saturated > 20
    assert worst < 1e-6  # measured 2e-8 with the default iterations (9e-5 with 50)


def test_mpc_has_no_higher_cost_than_lqg_and_resets_per_row():
    seeds = eval_seeds(4, 2000)
    env = gym.make("QuarterBogie-v0", **SENSORS)
    weights = {"effort": 0.002}  # forces often at the limit
    costs = {}
    for cls in (LQGController, MPCController):
        ctrl = cls.from_env(env, design_weights=weights)
        ep = run_episodes(ctrl, {**SENSORS, "reward_weights": weights}, seeds)
        costs[cls.name] = -ep.returns.mean()
    assert costs["mpc"] <= costs["lqg"] * 1.001, costs
    mpc = MPCController.from_env(env, design_weights=weights)
    obs = np.random.default_rng(0).normal(size=(5, 2, env.observation_space.shape[0]))
    for o in obs[:4]:
        mpc.predict(o)
    out, _ = mpc.predict(obs[4], episode_start=np.array([True, False]))
    fresh = MPCController.from_env(env, design_weights=weights)
    assert out[0] == pytest.approx(fresh.predict(obs[4][:1])[0][0])  # row 0 forgot its plan
    assert out[1] != pytest.approx(out[0])


def test_mpc_bad_input():
    env = gym.make("QuarterBogie-v0", **SENSORS)
    for kwargs in ({"horizon": 0}, {"iterations": 2.5}, {"horizon": True}):
        with pytest.raises(ValueError, match="must be an integer >= 1"):
            MPCController.from_env(env, **kwargs)
