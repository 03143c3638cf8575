"""The preview bound: the least a_w of any policy that knows the track."""

import gymnasium as gym
import numpy as np
import pytest

import rail_env  # noqa: F401
from agents import make_controller, observation_for
from agents.bounds import preview_bound
from agents.rollout import run_episodes
from rail_env.scenarios import eval_seeds

SHORT = {"track": "random", "episode_seconds": 2.0}


@pytest.mark.parametrize("placement", ["secondary", "both"])
def test_bound_is_reached_by_its_commands_and_below_every_controller(placement):
    kw = {**SHORT, "placement": placement}
    seeds = eval_seeds(3, 4000)
    bound = preview_bound(kw, seeds)
    assert np.all(np.abs(bound.actions) <= 1.0)
    # the reference: the env itself, driven by the bound's commands
    replay = run_episodes(_Replay(bound.actions), kw, seeds)
    np.testing.assert_allclose(replay.weighted_rms_accel(), bound.weighted_rms_accel, rtol=1e-6)
    passive = run_episodes(make_controller("passive", gym.make("QuarterBogie-v0", **kw)), kw, seeds)
    np.testing.assert_allclose(
        bound.passive_weighted_rms_accel, passive.weighted_rms_accel(), rtol=1e-9
    )
    for name in ("pid", "lqg", "mpc"):
        kw_c = {**kw, "observation": observation_for(name)}
        ctrl = make_controller(name, gym.make("QuarterBogie-v0", **kw_c))
        a_w = run_episodes(ctrl, kw_c, seeds).weighted_rms_accel()
        assert np.all(bound.weighted_rms_accel <= a_w), name


def test_a_smaller_force_limit_raises_the_bound():
    from rail_env.params import SuspensionLimits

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


class _Replay:
    """Plays recorded actions ``(steps, episodes, m)``, one step per call."""

    def __init__(self, actions):
        self.actions, self.k = actions, 0

    def predict(self, obs, episode_start=None, deterministic=True):
        self.k = 0 if episode_start is not None and np.all(episode_start) else self.k
        action = self.actions[self.k]
        self.k += 1
        return action.astype(np.float32), None
