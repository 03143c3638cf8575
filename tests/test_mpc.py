"""MPC: the condensed programme, its solver, and its relation to LQG."""

import gymnasium as gym
import numpy as np
import pytest
from scipy.linalg import cholesky, solve_triangular
from scipy.optimize import lsq_linear

import rail_env  # noqa: F401
from agents import LQGController, MPCController, make_controller
from agents.lqr import control_step_model, discrete_lqr
from agents.mpc import (
    COMPILED_QP_WORK,
    PreviewMPCController,
    _box_qp_numpy,
    box_qp,
    condensed_qp,
    disturbance_cost_model,
    track_state_given_changes,
)
from agents.rollout import run_episodes
from rail_env.envs.core import EnvConfig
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


@pytest.mark.parametrize("solver", [box_qp, _box_qp_numpy], ids=["compiled", "numpy"])
def test_box_qp_matches_scipy_lsq_linear(solver):
    rng = np.random.default_rng(2)
    m = rng.normal(size=(12, 12))
    hess = m @ m.T + 0.5 * np.eye(12)
    f = rng.normal(scale=8.0, size=(5, 12))  # large enough that bounds bind
    u = solver(hess, f, np.zeros_like(f), 3000, 1.0 / np.linalg.eigvalsh(hess)[-1])
    for row in range(5):
        exact = exact_box_qp(hess, f[row])
        assert np.abs(exact).max() == pytest.approx(1.0)  # the box is active
        np.testing.assert_allclose(u[row], exact, atol=1e-6)


def test_the_compiled_solver_iterates_as_the_numpy_one():
    """Iterate by iterate (few iterations: not yet converged, so a change of the method
    would show), on an MPC's own programme and from a warm start outside the box; a
    larger batch takes the NumPy path."""
    env = gym.make("QuarterBogie-v0", **SENSORS)
    mpc = MPCController.from_env(env, design_weights={"effort": 0.001})
    rng = np.random.default_rng(3)
    n = mpc.hessian.shape[0]
    f, start = rng.normal(scale=5.0, size=(7, n)), rng.normal(scale=2.0, size=(7, n))
    for iterations in (1, 3, 40):
        fast = box_qp(mpc.hessian, f, start, iterations, mpc._step)
        slow = _box_qp_numpy(mpc.hessian, f, start, iterations, mpc._step)
        assert np.abs(slow).max() == 1.0  # the box binds
        np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-13)
    start[2, 5] = np.nan  # as np.clip, a NaN stays one
    assert np.isnan(box_qp(mpc.hessian, f, start, 3, mpc._step)[2]).any()
    big = int(np.sqrt(COMPILED_QP_WORK / 2)) + 1
    m = rng.normal(size=(big, big))
    hess, f = m @ m.T / big + np.eye(big), rng.normal(scale=3.0, size=(2, big))
    step = 1.0 / np.linalg.eigvalsh(hess)[-1]
    np.testing.assert_array_equal(
        box_qp(hess, f, np.zeros_like(f), 5), _box_qp_numpy(hess, f, np.zeros_like(f), 5, step)
    )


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
        with pytest.raises(ValueError, match=r"must be an integer in \[1, "):
            MPCController.from_env(env, **kwargs)
    # a (10^6)^2 Hessian was a MemoryError after the attempt; 10^9 iterations a hang
    with pytest.raises(ValueError, match=r"horizon must be an integer in \[1, 1000\], got 1000000"):
        MPCController.from_env(env, horizon=10**6)
    with pytest.raises(ValueError, match=r"iterations must be an integer in \[1, 10000\]"):
        MPCController.from_env(env, iterations=10**9)


# -- MPC with a preview of the track ---------------------------------------------------
PREVIEW = {**SENSORS, "preview_seconds": 0.2, "preview_points": 20}


def test_disturbance_model_is_the_env_step_and_its_reward():
    """``s' = A s + B u + E d`` and the per-step cost of ``[u, d]`` against the env: its
    full observation (the state), its track (``d``) and its reward (the cost)."""
    kw = {**SENSORS, "observation": "full", "spectrum": "fra5", "speed": 20.0}
    step = control_step_model(EnvConfig.from_kwargs(**kw))
    e, q, r, nn = disturbance_cost_model(step)
    env = gym.make("QuarterBogie-v0", **kw)
    obs, _ = env.reset(seed=3)
    road = env.unwrapped.sim.tracks[0]
    rng = np.random.default_rng(0)
    s, t = step.state_from_obs @ obs, 0.0
    for _ in range(150):
        u = rng.uniform(-0.5, 0.5, 1)
        d = road.level(t + step.sample_offsets) - road.level(np.array([t]))[0]
        obs, reward, *_ = env.step(u)
        v = np.r_[u, d]
        assert s @ q @ s + v @ r @ v + 2 * s @ nn @ v == pytest.approx(-reward, rel=1e-4)
        predicted = step.a @ s + step.b @ u + e @ d
        s, t = step.state_from_obs @ obs, t + env.unwrapped.config.dt
        # within float32 rounding of the observation, in each state's typical size
        assert np.abs((predicted - s) / step.state_scale).max() < 1e-5


def dynamic_programming_first_move(a, b, e, q, r, nn, terminal, terminal_vec, x0, disturbances):
    """The unconstrained optimum's first command by the backward Riccati recursion with
    a known disturbance ``d_k`` (value ``x'P x + 2 p'x``; at the end ``terminal`` and
    ``terminal_vec``): the reference for the condensed programme."""
    m = b.shape[1]
    r_uu, r_ud = r[:m, :m], r[:m, m:]
    n_u, n_d = nn[:, :m], nn[:, m:]
    p_mat, p_vec = terminal, terminal_vec
    for d in disturbances[::-1]:
        h_uu = r_uu + b.T @ p_mat @ b
        h_ux = n_u.T + b.T @ p_mat @ a
        h_u = r_ud @ d + b.T @ p_mat @ e @ d + b.T @ p_vec
        gain = np.linalg.solve(h_uu, np.column_stack([h_ux, h_u]))
        p_vec = n_d @ d + a.T @ p_mat @ e @ d + a.T @ p_vec - h_ux.T @ gain[:, -1]
        p_mat = q + a.T @ p_mat @ a - h_ux.T @ gain[:, :-1]
        first = -(gain[:, :-1] @ x0 + gain[:, -1])
    return first


def test_track_state_given_changes_is_the_gaussian_conditional_mean():
    """Against conditioning the joint Gaussian of the track model's state and the level
    changes directly (its covariance built from the model's noises, no recursion)."""
    env = gym.make("QuarterBogie-v0", **PREVIEW)
    track = LQGController.from_env(env).model.track
    steps, k = 6, track.transition.shape[0]
    phi, c = track.transition, track.level_change[-1]
    j = track.level_change.shape[0] - 1
    noise = track.noise_cov[np.ix_([j, *range(j + 1, j + 1 + k)], [j, *range(j + 1, j + 1 + k)])]
    # every quantity as a linear map of w = [xi_0 - mean, (nu_level, nu_xi) per step]
    width = k + steps * (1 + k)
    xi = np.hstack([np.eye(k), np.zeros((k, width - k))])
    rows = []
    for step in range(steps):
        nu = np.zeros((1 + k, width))
        nu[:, k + step * (1 + k) : k + (step + 1) * (1 + k)] = np.eye(1 + k)
        rows.append(c @ xi + nu[0])
        xi = phi @ xi + nu[1:]
    z = np.array(rows)
    cov_w = np.zeros((width, width))
    cov_w[:k, :k] = track.stationary_cov
    for step in range(steps):
        sl = slice(k + step * (1 + k), k + (step + 1) * (1 + k))
        cov_w[sl, sl] = noise
    s_zz, s_xz = z @ cov_w @ z.T, xi @ cov_w @ z.T
    rng = np.random.default_rng(5)
    mean0 = rng.normal(size=k) * np.sqrt(np.diag(track.stationary_cov))
    changes = rng.normal(scale=1e-4, size=steps)
    mean_z = np.array([c @ np.linalg.matrix_power(phi, i) @ mean0 for i in range(steps)])
    want = np.linalg.matrix_power(phi, steps) @ mean0 + s_xz @ np.linalg.solve(
        s_zz, changes - mean_z
    )
    m_map, g_map = track_state_given_changes(track, steps)
    got = m_map @ mean0 + g_map @ changes
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-9 * np.abs(want).max())


def test_preview_mpc_programme_is_the_dynamic_programming_optimum():
    env = gym.make("QuarterBogie-v0", **PREVIEW)
    mpc = PreviewMPCController.from_env(env)
    step = control_step_model(env.unwrapped.config)
    e, q, r, nn = disturbance_cost_model(step)
    plant, ns = step.design, mpc.n_plant
    p_ss, p_sx = mpc.riccati[:ns, :ns], mpc.riccati[:ns, ns:]
    rng = np.random.default_rng(4)
    x0 = 0.3 * rng.normal(size=ns) * plant.state_scale
    xi0 = rng.normal(size=p_sx.shape[1]) * np.sqrt(np.diag(mpc.model.track.stationary_cov))
    ahead = np.cumsum(rng.normal(scale=4e-4, size=20))  # m, at 0.01 .. 0.2 s
    knots = np.r_[0.0, env.unwrapped.config.preview_offsets]
    starts = np.arange(20) * env.unwrapped.config.dt
    disturbances = [
        np.interp(t0 + step.sample_offsets, knots, np.r_[0.0, ahead])
        - np.interp(t0, knots, np.r_[0.0, ahead])
        for t0 in starts
    ]
    m_map, g_map = track_state_given_changes(mpc.model.track, 20)
    xi_end = m_map @ xi0 + g_map @ np.diff(np.r_[0.0, ahead])
    want = dynamic_programming_first_move(
        plant.a, plant.b, e, q, r, nn, p_ss, p_sx @ xi_end, x0, disturbances
    )
    f = x0 @ mpc._lin + ahead @ mpc._lin_ahead + xi0 @ mpc._lin_track
    got = -np.linalg.solve(mpc.hessian, f)[:1]
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-9)
    assert abs(want[0]) > 0.05  # the track ahead mattered


def test_preview_mpc_acts_before_a_step_and_lowers_the_cost():
    kw = {**PREVIEW, "track": "step", "step_amplitude": 0.01, "step_time": 0.5}
    actions = {}
    for cls in (PreviewMPCController, MPCController):
        env = gym.make("QuarterBogie-v0", **kw)
        ctrl = cls.from_env(env)
        obs, _ = env.reset(seed=0)
        actions[cls.name] = []
        for _ in range(49):  # up to 0.49 s: the step is 0.01-0.2 s ahead from 0.3 s on
            action, _ = ctrl.predict(obs)
            actions[cls.name].append(abs(float(action[0])))
            obs, *_ = env.step(action)
    assert max(actions["mpc"]) == 0.0  # at rest on a level track, MPC without preview waits
    early = actions["preview_mpc"]
    assert max(early[:29]) < 1e-9 < min(early[31:])  # it starts when the step is in view
    seeds = eval_seeds(3, 3000)
    costs = {
        ctrl.name: -run_episodes(ctrl, PREVIEW, seeds).returns.mean()
        for ctrl in (PreviewMPCController.from_env(env), MPCController.from_env(env))
    }
    assert costs["preview_mpc"] < 0.8 * costs["mpc"], costs  # measured 46.6 against 161.4


def test_preview_mpc_needs_a_preview():
    with pytest.raises(ValueError, match="needs an env with a preview of at least one"):
        PreviewMPCController.from_env(gym.make("QuarterBogie-v0", **SENSORS))
    with pytest.raises(ValueError, match="preview_seconds=0.005"):
        PreviewMPCController.from_env(gym.make("QuarterBogie-v0", preview_seconds=0.005))
    with pytest.raises(ValueError, match="'preview_mpc'"):
        make_controller("nothing", gym.make("QuarterBogie-v0"))
