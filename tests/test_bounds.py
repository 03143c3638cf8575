"""The preview bound: the least a_w of any policy that knows the track."""

import gymnasium as gym
import numpy as np
import pytest
from scipy.optimize import lsq_linear

import rail_env  # noqa: F401
from agents import make_controller, observation_for
from agents.bounds import preview_bound
from agents.rollout import ActionReplay, run_episodes
from rail_env.params import SuspensionLimits
from rail_env.scenarios import eval_seeds

SHORT = {"track": "random", "episode_seconds": 0.5}


@pytest.mark.parametrize("placement", ["secondary", "both"])
def test_bound_is_certified_reached_by_its_commands_and_below_every_controller(placement):
    kw = {**SHORT, "placement": placement}
    seeds = eval_seeds(3, 4000)
    bound = preview_bound(kw, seeds)
    assert np.all(np.abs(bound.actions) <= 1.0)
    # the reference: the env itself, driven by the bound's commands
    replay = run_episodes(ActionReplay(bound.actions.astype(np.float32)), kw, seeds)
    # (float32 actions: both actuators together cancel a_w to ~1e-14 on 0.5 s)
    np.testing.assert_allclose(replay.weighted_rms_accel(), bound.achieved, rtol=1e-6, atol=1e-7)
    passive = run_episodes(make_controller("passive", gym.make("QuarterBogie-v0", **kw)), kw, seeds)
    np.testing.assert_allclose(
        bound.passive_weighted_rms_accel, passive.weighted_rms_accel(), rtol=1e-9
    )
    # the exact optimum (SciPy's bounded least squares on the env's own responses)
    exact = np.array([_exact_optimum(kw, seed) for seed in seeds])
    assert np.all(bound.weighted_rms_accel <= exact * (1 + 1e-9))
    assert np.all(exact <= bound.achieved * (1 + 1e-9) + 1e-12)
    for name in ("pid", "lqg", "mpc"):
        kw_c = {**kw, "observation": observation_for(name)}
        ctrl = make_controller(name, gym.make("QuarterBogie-v0", **kw_c))
        a_w = run_episodes(ctrl, kw_c, seeds).weighted_rms_accel()
        assert np.all(bound.weighted_rms_accel <= a_w), name


def test_few_iterations_loosen_the_bound_but_never_break_it():
    seeds = eval_seeds(2, 4200)
    tight = preview_bound(SHORT, seeds)
    loose = preview_bound(SHORT, seeds, iterations=3)
    assert np.all(loose.weighted_rms_accel <= tight.weighted_rms_accel * (1 + 1e-9))
    assert np.all(loose.achieved >= tight.achieved * (1 - 1e-9))
    np.testing.assert_allclose(tight.weighted_rms_accel, tight.achieved, rtol=0.02)


def _exact_optimum(kw, seed):
    """min over |u| <= 1 of the RMS of passive + sum_j u_j (response to a pulse at j),
    each response simulated by the env (no Toeplitz structure assumed)."""
    env = gym.make("QuarterBogie-v0", **kw)
    steps, m = env.unwrapped.config.max_steps, env.action_space.shape[0]

    def run(actions):
        env.reset(seed=seed)
        return np.array([env.step(a)[4]["weighted_accel"] for a in actions])

    zero = np.zeros((steps, m), dtype=np.float32)
    passive = run(zero)
    columns = []
    for j in range(m):
        for k in range(steps):
            pulse = zero.copy()
            pulse[k, j] = 1.0
            columns.append(run(pulse) - passive)
    fit = lsq_linear(np.array(columns).T, -passive, bounds=(-1, 1), method="bvls", tol=1e-14)
    return np.sqrt(2 * fit.cost / steps)


def test_a_smaller_force_limit_raises_the_bound():
    seeds = eval_seeds(2, 4100)
    full = preview_bound(SHORT, seeds).weighted_rms_accel
    weak = SuspensionLimits(secondary_force_max=1e3)
    small = preview_bound({**SHORT, "limits": weak}, seeds).weighted_rms_accel
    assert np.all(small > full)


def test_bound_needs_a_linear_bogie():
    with pytest.raises(ValueError, match="linear actuator"):
        preview_bound({**SHORT, "actuator": "hydraulic"}, [0])
    with pytest.raises(ValueError, match="randomize_params"):
        preview_bound({**SHORT, "randomize_params": True}, [0])
