import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import rail_env  # noqa: F401
from rail_env.envs import QuarterBogieVectorEnv, core
from rail_env.reward import TERMS, RewardWeights

try:  # the SB3 face needs torch: on a Python without it (README) the rest still runs
    from rail_env.envs import QuarterBogieSB3VecEnv
except ImportError:
    QuarterBogieSB3VecEnv = None
needs_sb3 = pytest.mark.skipif(
    QuarterBogieSB3VecEnv is None, reason="stable-baselines3 not installed"
)

KW = {"track": "mixed", "episode_seconds": 0.3, "placement": "both", "actuator": "lag"}
N = 4


def actions_for(steps, seed=0):
    return np.random.default_rng(seed).uniform(-1, 1, (steps, N, 2))


def single_rollouts(steps, actions, seed, autoreset, terminals=None):
    """N single envs, seeds seed + i, reset after truncation (next step or same step);
    ``terminals``, if given, gets each episode's last observation by (step, env)."""
    out = []
    for i in range(N):
        env = gym.make("QuarterBogie-v0", **KW)
        obs, _ = env.reset(seed=seed + i)
        traj, rewards, pending = [], [], False
        for k in range(steps):
            if pending and autoreset == "next":
                obs, _ = env.reset()
                r, pending = 0.0, False
            else:
                obs, r, _, trunc, _ = env.step(actions[k, i])
                if trunc:
                    if terminals is not None:
                        terminals[(k, i)] = obs
                    if autoreset == "same":
                        obs, _ = env.reset()
                    else:
                        pending = True
            traj.append(obs)
            rewards.append(r)
        out.append((np.array(traj), np.array(rewards)))
    return out


def test_make_vec_uses_the_batched_env():
    envs = gym.make_vec("QuarterBogie-v0", num_envs=3, **KW)
    assert isinstance(envs.unwrapped, QuarterBogieVectorEnv)
    assert envs.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    obs, infos = envs.reset(seed=0)
    assert obs.shape == (3, envs.single_observation_space.shape[0])
    assert envs.single_action_space.shape == (2,)


def test_gymnasium_vector_env_equals_single_envs_across_autoreset():
    steps = 70  # two episodes of 30 steps and their resets
    actions = actions_for(steps)
    envs = QuarterBogieVectorEnv(num_envs=N, **KW)
    obs0, _ = envs.reset(seed=10)
    batch_obs, batch_rewards, truncs = [], [], []
    for k in range(steps):
        obs, rewards, terminated, truncated, infos = envs.step(actions[k])
        assert not terminated.any()
        batch_obs.append(obs)
        batch_rewards.append(rewards)
        truncs.append(truncated)
    batch_obs, batch_rewards = np.array(batch_obs), np.array(batch_rewards)
    assert np.array(truncs)[29].all() and not np.array(truncs)[30].any()
    for i, (traj, rewards) in enumerate(single_rollouts(steps, actions, 10, "next")):
        np.testing.assert_allclose(batch_obs[:, i], traj, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(batch_rewards[:, i], rewards, rtol=1e-9, atol=1e-12)
    assert set(infos) >= {"time", "state", "accel", "track", "force", "reward_terms"}
    assert infos["state"].shape == (N, 6)


@pytest.mark.parametrize("weighting", ["Wb", "Sperling"])
@pytest.mark.parametrize("actuator", ["ideal", "hydraulic"])
def test_a_batch_of_another_weighting_equals_single_envs(weighting, actuator):
    """Sperling's filter has 3 states, not 8: the batch's kernels take any number."""
    kw = {**KW, "episode_seconds": 2.0, "weighting": weighting, "actuator": actuator}
    envs = QuarterBogieVectorEnv(num_envs=N, **kw)
    envs.reset(seed=10)
    singles = [gym.make("QuarterBogie-v0", **kw) for _ in range(N)]
    for i, env in enumerate(singles):
        env.reset(seed=10 + i)
    actions = actions_for(199)  # within one episode of 200 steps
    for k in range(199):
        obs, rewards, *_ = envs.step(actions[k])
        for i, env in enumerate(singles):
            single_obs, reward, *_ = env.step(actions[k, i])
            np.testing.assert_allclose(obs[i], single_obs, rtol=1e-6, atol=1e-6)
            assert rewards[i] == pytest.approx(reward, rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_gymnasium_s_own_vector_envs_of_the_single_env_equal_the_batch(mode):
    """gym.make_vec's "sync" and "async" modes (the single env in a loop, or one per
    subprocess: it must pickle) step as the batched env, across a next-step autoreset."""
    steps = 70
    actions = actions_for(steps).astype(np.float32)
    runs = []
    for vectorization_mode in (mode, "vector_entry_point"):
        envs = gym.make_vec("QuarterBogie-v0", N, vectorization_mode=vectorization_mode, **KW)
        first, _ = envs.reset(seed=5)
        stepped = [envs.step(a) for a in actions]
        envs.close()
        obs = np.array([first] + [s[0] for s in stepped])
        rewards, truncated = (np.array([s[i] for s in stepped]) for i in (1, 3))
        forces = np.array([s[4]["force"] for s in stepped])
        runs.append((obs, rewards, truncated, forces))
    (obs, rewards, truncated, forces), batch = runs
    assert truncated[29].all() and truncated.sum() == 2 * N
    np.testing.assert_allclose(obs, batch[0], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(rewards, batch[1], rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(truncated, batch[2])
    np.testing.assert_allclose(forces, batch[3], rtol=1e-9, atol=1e-9)


@needs_sb3
def test_sb3_vec_env_equals_single_envs_with_same_step_reset():
    steps = 65
    actions = actions_for(steps, seed=1)
    venv = QuarterBogieSB3VecEnv(num_envs=N, seed=20, **KW)
    venv.reset()
    batch_obs, batch_rewards, batch_terminals = [], [], {}
    for k in range(steps):
        obs, rewards, dones, infos = venv.step(actions[k])
        batch_obs.append(obs)
        batch_rewards.append(rewards)
        for i in range(N):
            if dones[i]:
                assert infos[i]["TimeLimit.truncated"] is True
                batch_terminals[(k, i)] = infos[i]["terminal_observation"]
                assert not np.allclose(infos[i]["terminal_observation"], obs[i])
            else:
                assert "terminal_observation" not in infos[i]
    batch_obs, batch_rewards = np.array(batch_obs), np.array(batch_rewards)
    terminals: dict = {}
    for i, (traj, rewards) in enumerate(single_rollouts(steps, actions, 20, "same", terminals)):
        np.testing.assert_allclose(batch_obs[:, i], traj, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(batch_rewards[:, i], rewards, rtol=1e-6, atol=1e-7)
    # each episode's last observation, the one PPO bootstraps from at the time limit
    assert sorted(batch_terminals) == sorted(terminals) and len(terminals) == 2 * N
    for key, last in terminals.items():
        np.testing.assert_allclose(batch_terminals[key], last, rtol=1e-6, atol=1e-6)


@needs_sb3
def test_sb3_vec_env_infos_equal_single_envs_and_share_no_memory():
    steps = 12
    actions = actions_for(steps, seed=2)
    venv = QuarterBogieSB3VecEnv(num_envs=N, seed=30, **KW)
    venv.reset()
    singles = [gym.make("QuarterBogie-v0", **KW) for _ in range(N)]
    for i, env in enumerate(singles):
        env.reset(seed=30 + i)
    arrays = ("state", "accel", "force")
    previous, copies = None, None
    for k in range(steps):
        infos = venv.step(actions[k])[3]
        for i, env in enumerate(singles):
            expected = env.step(actions[k, i])[4]
            assert set(infos[i]) == set(expected)
            assert infos[i]["reward_terms"] == pytest.approx(expected["reward_terms"], abs=1e-9)
            for key in ("time", "track", "weighted_accel", *arrays):
                np.testing.assert_allclose(infos[i][key], expected[key], rtol=1e-9, atol=1e-12)
            for key in arrays:
                assert not np.shares_memory(infos[i][key], venv.sim.state)
                assert not np.shares_memory(infos[i][key], infos[(i + 1) % N][key])
        if previous is not None:  # the last step's infos were not overwritten by this one
            for info, copy in zip(previous, copies, strict=True):
                for key in arrays:
                    np.testing.assert_array_equal(info[key], copy[key])
        infos[0]["state"][:] = np.nan  # a user's change reaches neither env 1 nor the sim
        assert np.isfinite(infos[1]["state"]).all()
        previous = infos
        copies = [{key: info[key].copy() for key in arrays} for info in infos]


def test_gymnasium_vector_env_infos_are_arrays_of_their_own():
    """A step's infos stay as they were through later steps, and share no memory with
    the simulation's arrays or with each other."""
    envs = QuarterBogieVectorEnv(num_envs=N, **KW)
    envs.reset(seed=3)
    actions = actions_for(3, seed=4)
    infos = envs.step(actions[0])[4]

    def arrays(info):
        return {k: v for k, v in info.items() if isinstance(v, np.ndarray)} | {
            f"reward_terms.{t}": v for t, v in info["reward_terms"].items()
        }

    kept = {k: v.copy() for k, v in arrays(infos).items()}
    assert {"time", "state", "accel", "track", "force", "weighted_accel"} <= set(kept)
    sim = envs.sim
    owned = (sim._buffer, sim._res, sim.terms, sim._episode_terms, sim.steps)
    for key, value in arrays(infos).items():
        assert not any(np.shares_memory(value, a) for a in owned), key
    for step in actions[1:]:
        later = envs.step(step)[4]
        for key, value in arrays(infos).items():
            np.testing.assert_array_equal(value, kept[key], err_msg=key)
            assert not any(np.shares_memory(value, v) for v in arrays(later).values()), key


@needs_sb3
def test_sb3_vec_env_without_step_infos_is_the_same_env():
    steps = 65  # two episodes' ends
    actions = actions_for(steps, seed=3)
    full = QuarterBogieSB3VecEnv(num_envs=N, seed=40, **KW)
    lean = QuarterBogieSB3VecEnv(num_envs=N, seed=40, step_infos=False, **KW)
    np.testing.assert_array_equal(full.reset(), lean.reset())
    ends = 0
    for k in range(steps):
        f_obs, f_rew, f_done, f_infos = full.step(actions[k])
        l_obs, l_rew, l_done, l_infos = lean.step(actions[k])
        np.testing.assert_array_equal(f_obs, l_obs)
        np.testing.assert_array_equal(f_rew, l_rew)
        np.testing.assert_array_equal(f_done, l_done)
        for i in range(N):
            if f_done[i]:
                ends += 1
                assert set(l_infos[i]) == {
                    "terminal_observation",
                    "TimeLimit.truncated",
                    "episode_scenario",
                    "episode_weighted_rms_accel",
                    "episode_reward_terms",
                }
                np.testing.assert_array_equal(
                    l_infos[i]["terminal_observation"], f_infos[i]["terminal_observation"]
                )
            else:
                assert l_infos[i] == {} and "reward_terms" in f_infos[i]
    assert ends == 2 * N


@needs_sb3
def test_sb3_vec_env_attributes_and_methods():
    venv = QuarterBogieSB3VecEnv(num_envs=3, seed=0, track="random")
    venv.reset()
    assert venv.get_attr("render_mode") == [None] * 3
    scenarios = venv.get_attr("scenario")
    assert all(s["kind"] == "random" for s in scenarios)
    assert venv.get_attr("time", indices=[1]) == [0.0]
    obs, info = venv.env_method("reset", seed=5, options={"track": "step"}, indices=1)[0]
    assert info["scenario"]["kind"] == "step"
    assert venv.get_attr("scenario")[1]["kind"] == "step"
    assert venv.reset_infos[1]["scenario"]["kind"] == "step"  # it kept the random track's
    with pytest.raises(ValueError, match="seed must be an integer >= 0"):
        venv.env_method("reset", seed=-1, indices=1)  # gymnasium.error.Error, before
    assert venv.env_is_wrapped(gym.Wrapper) == [False] * 3
    with pytest.raises(AttributeError):
        venv.set_attr("time", 3.0)
    # An env argument set here would change nothing: the batch's settings are fixed.
    with pytest.raises(AttributeError, match="'dt' is an argument of QuarterBogie-v0, fixed"):
        venv.set_attr("dt", 0.005)
    assert venv.get_attr("config")[0].dt == 0.01
    with pytest.raises(AttributeError, match=r"in get_attr\('config'\): config.placement"):
        venv.get_attr("placement")  # an argument, read where both faces keep it
    with pytest.raises(AttributeError, match=r"did you mean config.placement \(get_attr"):
        venv.get_attr("placment")
    venv.set_attr("curriculum_level", 2, indices=[0])  # what a user's callback keeps, kept
    assert venv.get_attr("curriculum_level", indices=[0]) == [2]
    assert venv.get_attr("time", indices=-1) == [0.0]  # as a list counts from its end
    # before: a list's bare "list index out of range" (env_is_wrapped: False for an env
    # the batch does not have)
    for call in (
        lambda: venv.get_attr("time", indices=[0, 3]),
        lambda: venv.env_method("reset", indices=3),
        lambda: venv.set_attr("curriculum_level", 1, indices=[-4]),
        lambda: venv.env_is_wrapped(gym.Wrapper, indices=[3]),
    ):
        with pytest.raises(IndexError, match=r"env indices \[(3|-4)\] are out of range: the batch"):
            call()


@needs_sb3
def test_sb3_vec_env_seeding():
    a = QuarterBogieSB3VecEnv(num_envs=2, seed=3, track="random")
    b = QuarterBogieSB3VecEnv(num_envs=2, track="random")
    b.seed(3)
    np.testing.assert_array_equal(a.reset(), b.reset())
    for _ in range(5):
        oa = a.step(np.zeros((2, 1)))[0]
        ob = b.step(np.zeros((2, 1)))[0]
    np.testing.assert_array_equal(oa, ob)
    assert not np.allclose(oa[0], oa[1])  # env i gets seed + i
    assert b.seed(7) == [7, 8]
    for bad in (-1, 1.5, True):  # at seed(), not at the next reset
        with pytest.raises(ValueError, match=r"seed must be an integer >= 0"):
            b.seed(bad)
    with pytest.raises(ValueError, match=r"seed must be an integer >= 0"):
        QuarterBogieSB3VecEnv(num_envs=2, seed=-1)


def test_gymnasium_vector_env_reset_seeds():
    envs = QuarterBogieVectorEnv(num_envs=3, track="random")
    first = envs.reset(seed=4)[0]
    np.testing.assert_array_equal(first, envs.reset(seed=[4, 5, 6])[0])  # seed + i
    np.testing.assert_array_equal(first, envs.reset(seed=np.array([4, 5, 6]))[0])
    envs.reset(seed=[1, None, 3])
    for bad in (1.5, -3, True, "4", [1, 2, -1], [1, 2.0, 3]):  # were TypeErrors or Gymnasium's
        with pytest.raises(ValueError, match=r"seed must be an integer >= 0 .* got"):
            envs.reset(seed=bad)
    with pytest.raises(ValueError, match="expected 3 seeds, got 2"):
        envs.reset(seed=[1, 2])


def test_reset_mask_resets_those_envs_as_gymnasium_s_sync_vector_env_does():
    """``options={"reset_mask": mask}`` against Gymnasium's SyncVectorEnv of single envs
    (next-step autoreset): one masked reset mid-episode, one just after the envs'
    episodes ended (an env that is reset then skips its pending autoreset)."""
    mask = np.array([True, False, True, False])
    actions = actions_for(75, seed=3)
    batch = QuarterBogieVectorEnv(num_envs=N, **KW)
    sync = gym.vector.SyncVectorEnv(
        [lambda: gym.make("QuarterBogie-v0", **KW) for _ in range(N)],
        autoreset_mode=AutoresetMode.NEXT_STEP,
    )
    options = {"reset_mask": mask, "track": "step", "step_time": 0.1}
    for env in (batch, sync):
        env.reset(seed=10)
    for k in range(75):
        if k in (12, 30):  # mid-episode; just after step 30 truncated every episode
            seed = 20 + k
            got, want = (env.reset(seed=seed, options=dict(options)) for env in (batch, sync))
            np.testing.assert_allclose(got[0], want[0], rtol=1e-6, atol=1e-6)
            np.testing.assert_array_equal(got[1]["_scenario"], mask)
            assert list(got[1]["scenario"]["kind"][mask]) == ["step", "step"]
            np.testing.assert_array_equal(got[1]["_scenario"], want[1]["_scenario"])
        got, want = (env.step(actions[k]) for env in (batch, sync))
        np.testing.assert_allclose(got[0], want[0], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(got[1], want[1], rtol=1e-9, atol=1e-12)
        np.testing.assert_array_equal(got[3], want[3])
    assert options["reset_mask"] is mask  # the caller's dict is left as it was
    for bad in (mask.tolist(), mask.astype(int), mask[:3], np.zeros(N, bool)):
        with pytest.raises(ValueError, match=r"reset_mask'\] must be a boolean NumPy array"):
            batch.reset(options={"reset_mask": bad})
    fresh = QuarterBogieVectorEnv(num_envs=N, **KW)
    fresh.reset(seed=0, options={"reset_mask": mask})
    with pytest.raises(gym.error.ResetNeeded):  # envs 1 and 3 have no episode yet
        fresh.step(actions[0])


def close_trees(got, want):
    """Two vector infos alike: the same keys in the same order, masks equal, values to
    rounding (the single envs' fast path and the batch's round differently)."""
    assert list(got) == list(want)
    for key, value in want.items():
        if isinstance(value, dict):
            close_trees(got[key], value)
        elif key.startswith("_"):
            np.testing.assert_array_equal(got[key], value)
        else:
            np.testing.assert_allclose(got[key], value, rtol=1e-6, atol=1e-9, err_msg=key)


@pytest.mark.parametrize("mode", [AutoresetMode.SAME_STEP, AutoresetMode.DISABLED])
def test_autoreset_modes_follow_gymnasium_s_sync_vector_env(mode):
    """SAME_STEP and DISABLED against Gymnasium's SyncVectorEnv of single envs, over two
    episodes of 30 steps (DISABLED: the caller resets the finished envs by mask)."""
    actions = actions_for(75, seed=5)
    batch = gym.make_vec("QuarterBogie-v0", num_envs=N, autoreset_mode=mode, **KW)
    sync = gym.vector.SyncVectorEnv(
        [lambda: gym.make("QuarterBogie-v0", **KW) for _ in range(N)], autoreset_mode=mode
    )
    assert batch.metadata["autoreset_mode"] == mode
    assert QuarterBogieVectorEnv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    got, want = batch.reset(seed=7), sync.reset(seed=7)
    for k in range(75):
        if mode == AutoresetMode.DISABLED and k in (30, 60):  # both ended at the last step
            with pytest.raises(gym.error.ResetNeeded, match=r"env\(s\) \[0, 1, 2, 3\] ended"):
                batch.step(actions[k])
            mask = np.ones(N, dtype=bool)
            got, want = (e.reset(options={"reset_mask": mask}) for e in (batch, sync))
            np.testing.assert_allclose(got[0], want[0], rtol=1e-6, atol=1e-6)
        got, want = batch.step(actions[k]), sync.step(actions[k])
        np.testing.assert_allclose(got[0], want[0], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(got[1], want[1], rtol=1e-9, atol=1e-12)
        np.testing.assert_array_equal(got[3], want[3])
        if mode == AutoresetMode.SAME_STEP:
            np.testing.assert_array_equal(got[4].get("_final_obs"), want[4].get("_final_obs"))
            if got[3].any():
                assert k in (29, 59)
                for i in range(N):
                    np.testing.assert_allclose(
                        got[4]["final_obs"][i], want[4]["final_obs"][i], rtol=1e-6, atol=1e-6
                    )
                close_trees(got[4]["final_info"], want[4]["final_info"])
                assert got[4]["final_info"]["time"] == pytest.approx(0.3)
                np.testing.assert_array_equal(got[4]["_scenario"], want[4]["_scenario"])
    with pytest.raises(ValueError, match="unknown autoreset_mode 'sometimes'"):
        QuarterBogieVectorEnv(num_envs=2, autoreset_mode="sometimes")


@needs_sb3
def test_a_bad_reset_option_for_one_env_resets_none():
    """Before, the envs ahead of the bad dict had been reset: their episodes were lost."""
    gym_face = QuarterBogieVectorEnv(num_envs=3, track="random")
    sb3_face = QuarterBogieSB3VecEnv(3, seed=0, track="random")
    gym_face.reset(seed=0)
    sb3_face.reset()
    for _ in range(5):
        gym_face.step(np.zeros((3, 1)))
        sb3_face.step(np.zeros((3, 1)))
    before = [face.sim.state.copy() for face in (gym_face, sb3_face)]
    with pytest.raises(ValueError, match="unknown track 'nope'"):
        gym_face.reset(options=[{"track": "step"}, {"track": "step"}, {"track": "nope"}])
    sb3_face.set_options([{"track": "step"}, {"track": "step"}, {"trak": "step"}])
    with pytest.raises(ValueError, match=r"unknown reset option\(s\) \['trak'\]"):
        sb3_face.reset()
    for face, state in zip((gym_face, sb3_face), before, strict=True):
        np.testing.assert_array_equal(face.sim.state, state)
        np.testing.assert_allclose(face.sim.time, 0.05)


def test_start_infos_are_gymnasium_s_add_info_built_a_key_at_a_time():
    """merge_infos against Gymnasium's own VectorEnv._add_info, one env at a time: the
    same keys in the same order, dtypes, values and masks, on every kind of track and
    with drawn bogies, for all envs and for a few (an autoreset's)."""
    from gymnasium.vector import VectorEnv

    from rail_env.envs.core import params_dict
    from rail_env.envs.vector import merge_infos

    envs = QuarterBogieVectorEnv(num_envs=12, track="mixed", randomize_params=True)
    envs.reset(seed=20)
    kinds = {s["kind"] for s in envs.sim.scenarios}
    assert kinds == {"step", "bump", "random"}  # keys that only some envs have

    def same(got, want):
        assert list(got) == list(want)
        for key, value in want.items():
            if isinstance(value, dict):
                same(got[key], value)
            else:
                assert got[key].dtype == value.dtype and got[key].shape == value.shape, key
                assert got[key].tolist() == value.tolist(), key

    for rows in (list(range(12)), [7, 2, 9]):
        starts = [
            {"params": params_dict(envs.sim.env_params[i]), "scenario": envs.sim.scenarios[i]}
            for i in rows
        ]
        want = {"time": np.zeros(12)}
        for i, start in zip(rows, starts, strict=True):
            want = VectorEnv._add_info(envs, want, start, i)
        same(merge_infos({"time": np.zeros(12)}, starts, rows, 12), want)


@needs_sb3
def test_vector_bad_actions():
    envs = QuarterBogieVectorEnv(num_envs=2)
    envs.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(2, 1\)"):
        envs.step(np.zeros((3, 1)))
    with pytest.raises(ValueError, match=r"env\(s\) \[1\]"):
        envs.step(np.array([[0.0], [np.nan]]))
    with pytest.raises(ValueError, match="booleans"):
        envs.step(np.array([[True], [False]]))
    with pytest.raises(ValueError, match="actions must be numbers, got"):
        envs.step([["up"], ["down"]])
    sb3 = QuarterBogieSB3VecEnv(num_envs=2)
    sb3.reset()
    with pytest.raises(ValueError, match="booleans"):
        sb3.step(np.array([True, False]))
    with pytest.raises(ValueError, match="num_envs must be an integer >= 1"):
        QuarterBogieVectorEnv(num_envs=0)


@needs_sb3
def test_vector_render():
    envs = QuarterBogieVectorEnv(num_envs=2, render_mode="rgb_array")
    envs.reset(seed=0)
    frames = envs.render()
    assert len(frames) == 2 and frames[0].ndim == 3
    with pytest.warns(UserWarning, match="render_mode=.rgb_array"):  # as classic_control
        assert QuarterBogieVectorEnv(num_envs=2).render() is None
    for fresh in (  # before any reset: an AttributeError from the drawing, before
        QuarterBogieVectorEnv(num_envs=2, render_mode="rgb_array"),
        QuarterBogieSB3VecEnv(2, render_mode="rgb_array"),
    ):
        with pytest.raises(gym.error.ResetNeeded, match=r"call reset\(\) before render"):
            fresh.render()
    venv = QuarterBogieSB3VecEnv(2)
    venv.reset()
    with pytest.raises(ValueError, match=r"unknown render_mode 'human'"):  # was kept, drew None
        venv.set_attr("render_mode", "human")
    venv.set_attr("render_mode", "rgb_array")
    assert venv.render().ndim == 3  # SB3 tiles the frames


def test_hydraulic_batch_equals_single_envs_through_contact_and_track_steps():
    """The batch's hydraulic path (8 systems at a time in vector lanes: a full block
    and a short one) against single envs, each stepped alone: track steps that drive
    the strokes into the stops, bumps and random tracks."""
    kw = {"actuator": "hydraulic", "placement": "both", "episode_seconds": 3.0}
    step = {"track": "step", "step_amplitude": 0.06, "step_time": 0.505}
    options = [step] * 4 + [{"track": "bump"}] * 3 + [{"track": "random"}] * 3
    num_envs, steps = len(options), 300
    envs = QuarterBogieVectorEnv(num_envs=num_envs, **kw)
    envs.reset(seed=40, options=options)
    actions = np.random.default_rng(4).uniform(-1, 1, (steps, num_envs, 2)).astype(np.float32)
    batch = [envs.step(a) for a in actions]
    contact, worst = 0, 0.0
    for i in range(num_envs):
        env = gym.make("QuarterBogie-v0", **kw)
        env.reset(seed=40 + i, options=options[i])
        for k in range(steps):
            obs, reward, _, _, info = env.step(actions[k, i])
            b_obs, b_rewards, _, _, b_infos = batch[k]
            np.testing.assert_allclose(obs, b_obs[i], rtol=1e-6, atol=1e-6, err_msg=f"{i} {k}")
            assert reward == pytest.approx(b_rewards[i], rel=1e-8), (i, k)
            worst = max(worst, np.abs(info["state"] - b_infos["state"][i]).max())
            contact += info["reward_terms"]["bump_stop"] > 0
    assert contact > 0
    assert worst < 1e-11  # m and m/s: rounding (1e-14 seen), amplified in contact


@pytest.mark.parametrize(("actuator", "num_envs"), [("ideal", 2), ("hydraulic", 10)])
def test_randomized_batch_equals_single(actuator, num_envs):
    """Each env its own drawn bogie (with hydraulics: each one's matrices in its lane of
    the batch's kernel, a full block of 8 and a short one) against single envs."""
    kw = {"randomize_params": True, "track": "random", "episode_seconds": 0.5}
    kw["actuator"] = actuator
    envs = QuarterBogieVectorEnv(num_envs=num_envs, **kw)
    envs.reset(seed=7)
    actions = np.random.default_rng(3).uniform(-1, 1, (40, num_envs, 1)).astype(np.float32)
    batch = [envs.step(a)[:2] for a in actions]
    for i in range(num_envs):
        env = gym.make("QuarterBogie-v0", **kw)
        env.reset(seed=7 + i)
        for k, a in enumerate(actions[:, i]):
            single, reward, *_ = env.step(a)
            np.testing.assert_allclose(single, batch[k][0][i], rtol=1e-6, atol=1e-6)
            assert reward == pytest.approx(batch[k][1][i], rel=1e-8)


def test_gymnasium_vector_env_reports_each_episode_s_bogie_and_track_at_its_start():
    kw = {**KW, "randomize_params": True}
    envs = QuarterBogieVectorEnv(num_envs=N, **kw)
    _, infos = envs.reset(seed=10)
    starts = [infos]
    for k in range(31):  # 30-step episodes: step 30 is the autoreset
        _, _, _, _, infos = envs.step(np.zeros((N, 2)))
        if k < 30:
            assert "params" not in infos and "scenario" not in infos
    starts.append(infos)
    for i in range(N):
        env = gym.make("QuarterBogie-v0", **kw)
        singles = [env.reset(seed=10 + i)[1]]
        for _ in range(30):
            env.step(np.zeros(2))
        singles.append(env.reset()[1])
        for batch, single in zip(starts, singles, strict=True):
            assert batch["_params"][i] and batch["_scenario"][i]
            assert {k: batch["params"][k][i] for k in single["params"]} == single["params"]
            scenario = batch["scenario"]
            assert {k: scenario[k][i] for k in single["scenario"]} == single["scenario"]
            assert all(
                scenario[f"_{k}"][i] == (k in single["scenario"]) for k in scenario if k[0] != "_"
            )
    assert len(set(starts[1]["params"]["coach_mass"])) == N  # drawn anew per episode


@pytest.mark.parametrize(
    "options",
    [
        {"track": "step", "step_amplitude": 0.06, "step_time": 2.345},  # crossing, contact
        {"track": "random", "spectrum": "fra4", "speed": 40.0},
        {"track": "bump"},
    ],
)
@pytest.mark.parametrize("actuator", ["ideal", "hydraulic"])
def test_single_env_step_equals_the_batched_step(options, actuator, monkeypatch):
    """The single env's compiled step paths (the linear map; with hydraulics the RK4
    stages) against the batch's step (N = 1), over a whole episode: track-sample
    refills, a track step and bump-stop contact included. Rounding differs (loops vs
    BLAS: the stage levels, the linear map) and stop contact amplifies it: 3e-9
    relative."""
    kw = {"placement": "both", "actuator": actuator, **options}
    name = "linear_step_one" if actuator == "ideal" else "nonlinear_step_one"
    compiled, taken = getattr(core, name), []

    def counted(*args):
        result = compiled(*args)
        taken.append(result[0])
        return result

    monkeypatch.setattr(core, name, counted)
    env = gym.make("QuarterBogie-v0", **kw).unwrapped
    envs = QuarterBogieVectorEnv(num_envs=1, **kw)
    env.reset(seed=3)
    envs.reset(seed=3)
    actions = np.random.default_rng(0).uniform(-1, 1, (env.config.max_steps, 2))
    contact = 0
    for k, a in enumerate(actions):
        obs, reward, _, trunc, info = env.step(a.astype(np.float32))
        b_obs, b_reward, _, b_trunc, b_info = envs.step(a[None].astype(np.float32))
        assert np.allclose(obs, b_obs[0], rtol=1e-6, atol=1e-6), k  # float32
        assert reward == pytest.approx(b_reward[0], rel=1e-6, abs=1e-9)
        assert trunc == b_trunc[0]
        for key in ("time", "state", "accel", "track", "force", "weighted_accel"):
            assert np.allclose(info[key], b_info[key][0], rtol=1e-6, atol=1e-9), (k, key)
        for t, v in b_info["reward_terms"].items():
            assert info["reward_terms"][t] == pytest.approx(v[0], rel=1e-6, abs=1e-9)
        contact += info["reward_terms"]["bump_stop"] > 0
    assert trunc
    # The compiled path ran the steps between refills; a step, a contact left it.
    assert sum(taken) > 0.9 * len(actions)
    if options["track"] == "step":
        assert contact > 0 and not all(taken)


@needs_sb3
def test_episode_summary_at_the_end_of_each_episode():
    """a_w over the episode, from the summed comfort terms, equals the RMS of the
    per-step weighted accelerations, and the summed terms give the episode's return."""
    weights = RewardWeights().as_array()
    single = gym.make("QuarterBogie-v0", **KW)
    single.reset(seed=50)
    venv = QuarterBogieSB3VecEnv(num_envs=N, seed=50, step_infos=False, **KW)
    venv.reset()
    gym_envs = QuarterBogieVectorEnv(num_envs=N, **KW)
    gym_envs.reset(seed=50)
    actions = actions_for(30, seed=5)
    a_w, terms, total = [], [], 0.0
    for k in range(30):
        _, reward, _, truncated, info = single.step(actions[k, 0])
        a_w.append(info["weighted_accel"])
        terms.append([info["reward_terms"][t] for t in TERMS])
        total += reward
        done_infos = venv.step(actions[k])[3]
        gym_infos = gym_envs.step(actions[k])[4]
        assert ("_episode_weighted_rms_accel" in gym_infos) == truncated
        assert truncated == (k == 29)
        assert ("episode_weighted_rms_accel" in info) == truncated
        assert ("episode_weighted_rms_accel" in done_infos[0]) == truncated
    expected = np.sqrt(np.mean(np.square(a_w)))
    assert info["episode_weighted_rms_accel"] == pytest.approx(expected, rel=1e-9)
    summed = np.sum(terms, axis=0)
    assert list(info["episode_reward_terms"].values()) == pytest.approx(summed, rel=1e-9)
    assert -summed @ weights == pytest.approx(total, rel=1e-9)
    batch = done_infos[0]
    assert batch["episode_weighted_rms_accel"] == pytest.approx(expected, rel=1e-6)
    assert list(batch["episode_reward_terms"].values()) == pytest.approx(summed, rel=1e-6)
    assert gym_infos["_episode_weighted_rms_accel"].all()
    assert gym_infos["episode_weighted_rms_accel"][0] == pytest.approx(expected, rel=1e-6)
    np.testing.assert_allclose(
        gym_infos["episode_weighted_rms_accel"],
        [i["episode_weighted_rms_accel"] for i in done_infos],
        rtol=1e-12,
    )
    gym_terms = [gym_infos["episode_reward_terms"][t][0] for t in TERMS]
    assert gym_terms == pytest.approx(summed, rel=1e-6)
    # the next episode starts from nothing
    venv.step(actions[0])
    assert venv.sim.episode_summary(0)["episode_reward_terms"]["comfort"] == pytest.approx(
        venv.sim.terms[0, 0]
    )


@needs_sb3
@pytest.mark.parametrize("actuator", ["lag", "hydraulic"])
def test_noisy_batch_equals_single_envs_across_autoreset(actuator):
    """Sensor noise: each env's own stream, the same in the batch as in a single env with
    its seed, through the noise chunks' refills and an autoreset (SB3's same-step one);
    the single env's compiled step and the batch's step add the same draws."""
    # An episode longer than a noise chunk (a refill inside it), then an autoreset.
    episode = core.NOISE_CHUNK_STEPS + 20
    kw = {**KW, "actuator": actuator, "sensor_noise": 0.05, "episode_seconds": episode * 0.01}
    steps = episode + 30
    actions = actions_for(steps, seed=4)
    venv = QuarterBogieSB3VecEnv(num_envs=N, seed=30, **kw)
    first = venv.reset()
    batch = np.array([venv.step(actions[k])[0] for k in range(steps)])
    for i in range(N):
        env = gym.make("QuarterBogie-v0", **kw)
        obs, _ = env.reset(seed=30 + i)
        np.testing.assert_allclose(first[i], obs, rtol=1e-6, atol=1e-6)
        for k in range(steps):
            obs, _, _, trunc, _ = env.step(actions[k, i].astype(np.float32))
            if trunc:
                obs, _ = env.reset()
            np.testing.assert_allclose(batch[k, i], obs, rtol=1e-6, atol=1e-6, err_msg=f"{k}")


def test_noisy_gymnasium_vector_env_equals_single_envs_across_next_step_autoreset():
    """The Gymnasium face steps an env that has finished once more before its reset: that
    step's noise comes from the old episode's stream, the new episode's from its own."""
    kw = {**KW, "sensor_noise": 0.05}
    steps, actions = 70, actions_for(70, seed=5)
    envs = QuarterBogieVectorEnv(num_envs=N, **kw)
    envs.reset(seed=40)
    batch = np.array([envs.step(actions[k])[0] for k in range(steps)])
    for i in range(N):
        env = gym.make("QuarterBogie-v0", **kw)
        env.reset(seed=40 + i)
        pending = False
        for k in range(steps):
            if pending:
                (obs, _), pending = env.reset(), False
            else:
                obs, _, _, pending, _ = env.step(actions[k, i].astype(np.float32))
            np.testing.assert_allclose(batch[k, i], obs, rtol=1e-6, atol=1e-6, err_msg=f"{k}")


def test_sensor_noise_is_white_of_the_asked_rms_on_the_measured_entries_only():
    """Against the same episode without noise: the bogie, the tracks and the rewards are
    unchanged (the noise has its own stream), and the difference in each measured entry
    is zero-mean white noise of the asked RMS (here 4096 envs x 20 steps a sample), while
    the comfort filter's states and the preview are untouched."""
    sigma, steps = 0.03, 20
    kw = {"track": "random", "preview_seconds": 0.05, "episode_seconds": 1.0}
    clean = QuarterBogieVectorEnv(num_envs=4096, **kw)
    noisy = QuarterBogieVectorEnv(num_envs=4096, sensor_noise=sigma, **kw)
    o_clean, _ = clean.reset(seed=0)
    o_noisy, _ = noisy.reset(seed=0)
    diffs = [o_noisy - o_clean]
    actions = np.random.default_rng(1).uniform(-1, 1, (steps, 4096, 1)).astype(np.float32)
    for a in actions:
        o_clean, r_clean, _, _, i_clean = clean.step(a)
        o_noisy, r_noisy, _, _, i_noisy = noisy.step(a)
        np.testing.assert_array_equal(i_noisy["state"], i_clean["state"])
        np.testing.assert_array_equal(i_noisy["track"], i_clean["track"])
        np.testing.assert_array_equal(r_noisy, r_clean)
        diffs.append(o_noisy - o_clean)
    d = np.array(diffs, dtype=np.float64)  # (steps + 1, envs, entries)
    names = noisy.unwrapped.sim.observation_layout.names
    measured = [k for k, n in enumerate(names) if not n.startswith(("comfort_", "track_ahead"))]
    assert len(measured) == 9  # strokes, their rates, velocities, accelerations, force
    samples = d[:, :, measured].reshape(-1, len(measured))
    n = samples.shape[0]
    # Each entry's RMS within 4 standard errors of sigma (the RMS's s.e. is sigma/sqrt(2n)).
    rms = np.sqrt(np.mean(samples**2, axis=0))
    assert np.all(np.abs(rms - sigma) < 4 * sigma / np.sqrt(2 * n)), rms
    assert np.all(np.abs(samples.mean(axis=0)) < 4 * sigma / np.sqrt(n))
    # White: consecutive steps and different entries uncorrelated.
    lag1 = np.mean(d[1:, :, measured] * d[:-1, :, measured]) / sigma**2
    cross = np.corrcoef(samples.T)[np.triu_indices(len(measured), 1)]
    assert abs(lag1) < 4 / np.sqrt(d[1:, :, measured].size) and np.all(np.abs(cross) < 0.02)
    others = [k for k in range(len(names)) if k not in measured]
    assert np.all(d[:, :, others] == 0.0)
    # Different envs (seeds) draw different noise; the same seed the same.
    assert not np.allclose(d[:, 0, measured], d[:, 1, measured])
    again = QuarterBogieVectorEnv(num_envs=4096, sensor_noise=sigma, **kw)
    np.testing.assert_array_equal(again.reset(seed=0)[0], noisy.reset(seed=0)[0])


def test_sensor_noise_zero_is_the_env_without_it_and_bad_values_are_refused():
    envs = [QuarterBogieVectorEnv(num_envs=2, **KW, **x) for x in ({}, {"sensor_noise": 0.0})]
    outs = [e.reset(seed=5)[0] for e in envs]
    actions = actions_for(10, seed=2)[:, :2]
    for a in actions:
        outs += [e.step(a)[0] for e in envs]
    np.testing.assert_array_equal(outs[0::2], outs[1::2])
    for bad in (-0.1, float("nan"), "0.1", True):
        with pytest.raises(ValueError, match="sensor_noise must be a finite number >= 0"):
            QuarterBogieVectorEnv(num_envs=1, sensor_noise=bad)


def test_sensor_noise_above_its_entries_typical_size_is_warned_of_once():
    """sensor_noise=5 (5 %, meant) was noise five times each entry's typical value, with
    no word; 1 (the signal's own size) and the results' 0.2 are not warned of."""
    import warnings

    from rail_env.user_warnings import UnitWarning

    for noise, match in (
        (5, r"sensor_noise=5: it is an RMS in the entry's observation scale.* 5 % would be 0\.05"),
        ({"coach_accel": 2.0}, r"sensor_noise\['coach_accel'\]=2: it is an RMS"),
    ):
        with pytest.warns(UnitWarning, match=match) as said:
            QuarterBogieVectorEnv(num_envs=1, sensor_noise=noise)
        assert len(said) == 1  # the dict's check of the other observation says nothing
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for noise in (1.0, 0.2, {"coach_accel": 1.0, "secondary_stroke": 0.2}):
            QuarterBogieVectorEnv(num_envs=1, sensor_noise=noise)


def test_sensor_noise_by_entry():
    """A dict gives each named entry its own RMS and leaves the others exact; it may only
    name measured entries of this observation."""
    asked = {"coach_accel": 0.1, "secondary_stroke": 0.02}
    kw = {"track": "random", "episode_seconds": 1.0}
    clean = QuarterBogieVectorEnv(num_envs=4096, **kw)
    noisy = QuarterBogieVectorEnv(num_envs=4096, sensor_noise=asked, **kw)
    diffs = [noisy.reset(seed=0)[0] - clean.reset(seed=0)[0]]
    for a in np.zeros((5, 4096, 1), dtype=np.float32):
        diffs.append(noisy.step(a)[0] - clean.step(a)[0])
    d = np.array(diffs, dtype=np.float64).reshape(-1, len(noisy.observation_layout.names))
    for k, name in enumerate(noisy.observation_layout.names):
        sigma = asked.get(name, 0.0)
        if sigma:  # within 4 standard errors of the RMS asked
            assert abs(np.sqrt(np.mean(d[:, k] ** 2)) - sigma) < 4 * sigma / np.sqrt(2 * len(d))
        else:
            assert np.all(d[:, k] == 0.0), name
    for bad, match in (
        ({"coach_acceleration": 0.1}, r"unknown or unmeasured entries \['coach_acceleration'\]"),
        ({"comfort_filter_0": 0.1}, r"the measured entries: \['secondary_stroke"),
        ({"coach_accel": -1.0}, r"sensor_noise\['coach_accel'\] must be a finite number >= 0"),
    ):
        with pytest.raises(ValueError, match=match):
            QuarterBogieVectorEnv(num_envs=1, sensor_noise=bad)
    # One dict for controllers on either observation: names of the other do not apply.
    full = QuarterBogieVectorEnv(num_envs=1, observation="full", sensor_noise=asked)
    assert full.sim._noisy.size == 0  # neither entry is in the full observation
    mixed = {**asked, "coach_relative_displacement": 0.05}
    assert QuarterBogieVectorEnv(num_envs=1, sensor_noise=mixed).sim._noisy.size == 2
