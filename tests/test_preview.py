"""The preview observation: the track ahead, relative to the level now."""

import json
import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
import yaml
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import evaluate
import rail_env  # noqa: F401
import train
from agents import make_controller, observation_for
from agents.ppo import PPOAgent
from rail_env.envs.sb3_vector import QuarterBogieSB3VecEnv

SCALE = 0.005  # m: the preview entries are level differences over 5 mm


def make(**kwargs):
    return gym.make("QuarterBogie-v0", **kwargs)


def expected_preview(track, t, seconds, points):
    """What the entries must be, from the track's own ``level``: the level at
    ``t + k seconds / points`` minus the level at ``t``, k = 1..points."""
    ahead = t + seconds * np.arange(1, points + 1) / points
    return (track.level(ahead) - track.level(np.array([t]))[0]) / SCALE


@pytest.mark.parametrize("points", [8, 40, 80])  # 50, 10 (one per step: a grid), 5 ms apart
@pytest.mark.parametrize("track", ["random", "step", "bump", "profile"])
def test_preview_is_the_track_ahead(tmp_path, track, points):
    if track == "profile":  # a non-uniform grid: sampled through the track's own level
        path = tmp_path / "dip.csv"
        x = np.r_[0.0, np.sort(np.random.default_rng(0).uniform(1, 299, 200)), 300.0]
        rows = "\n".join(f"{a},{0.004 * np.sin(a / 7.0)}" for a in x)
        path.write_text("distance,level\n" + rows + "\n")
        track = str(path)
    env = make(track=track, preview_seconds=0.4, preview_points=points, episode_seconds=2.0)
    obs, _ = env.reset(seed=5)
    sim = env.unwrapped.sim
    layout = env.unwrapped.observation_layout
    assert obs.shape == (sim.obs_dim + points,) == env.observation_space.shape
    assert layout.names[-points:] == tuple(f"track_ahead_{k}" for k in range(1, points + 1))
    road = sim.tracks[0]
    want = expected_preview(road, 0.0, 0.4, points)
    np.testing.assert_allclose(obs[-points:], want, atol=1e-5)
    rng = np.random.default_rng(1)
    seen = []
    truncated = False
    while not truncated:  # 200 steps: three refills of the track samples
        obs, _, _, truncated, info = env.step(rng.uniform(-1, 1, 1))
        want = expected_preview(road, info["time"], 0.4, points)
        np.testing.assert_allclose(obs[-points:], want, atol=1e-5, rtol=1e-6)
        seen.append(np.abs(want).max())
    assert max(seen) > 0.1  # the track ahead did change: the test compared something


@pytest.mark.parametrize("offset", [0.0, 0.5])
def test_preview_reads_the_random_track_on_past_the_episodes_end(offset):
    """A random track synthesised for the episode alone (German, 40 m/s: 4 s are 160 m,
    more than its 150-m longest wave) goes on where the preview reads past it, as its
    periodic profile: not a held level, which would show a level track ahead."""
    seconds, speed = 0.5, 40.0
    env = make(
        track="random",
        spectrum="german-low",
        speed=speed,
        episode_seconds=4.0,
        preview_seconds=seconds,
        preview_offset=offset,
    )
    env.reset(seed=3)
    sim = env.unwrapped.sim
    road = sim.tracks[0]
    # the synthesised profile's period: an even count of points over the 4.01 s run
    dx = road.distance[1]
    n_points = math.ceil(speed * 4.01 / dx)
    period = (n_points + n_points % 2) * dx / speed
    shift = sim.scenarios[0]["preview_offset"] / speed if offset else 0.0
    points = round(seconds / 0.01)
    truncated = False
    while not truncated:
        obs, _, _, truncated, info = env.step(np.zeros(1))
        t = info["time"] + shift
        ahead = t + seconds * np.arange(1, points + 1) / points
        wrapped = np.where(ahead > period, ahead - period, ahead)  # the run's own track
        want = (road.level(wrapped) - road.level(np.array([t]))[0]) / SCALE
        np.testing.assert_allclose(obs[-points:], want, atol=1e-5, rtol=1e-6)
    assert np.ptp(obs[-points // 2 :]) > 0.05  # past the end: the track does change


def test_preview_changes_neither_the_dynamics_nor_the_tracks():
    plain = make(track="mixed", episode_seconds=1.0)
    ahead = make(track="mixed", episode_seconds=1.0, preview_seconds=0.3)
    rng = np.random.default_rng(2)
    for seed in range(4):  # steps, bumps and random tracks
        o1, i1 = plain.reset(seed=seed)
        o2, i2 = ahead.reset(seed=seed)
        assert i1["scenario"] == i2["scenario"]
        d = o1.size
        np.testing.assert_array_equal(o1, o2[:d])
        for _ in range(100):
            a = rng.uniform(-1, 1, 1)
            o1, r1, *_ = plain.step(a)
            o2, r2, *_ = ahead.step(a)
            np.testing.assert_array_equal(o1, o2[:d])
            assert r1 == r2


@pytest.mark.parametrize("placement", ["secondary", "both"])
@pytest.mark.parametrize("actuator", ["ideal", "hydraulic"])
def test_checkers_pass_with_preview(placement, actuator):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = make(placement=placement, actuator=actuator, preview_seconds=0.2)
        gym_check_env(env.unwrapped)
        sb3_check_env(env.unwrapped, warn=True)


@pytest.mark.parametrize(
    "measured", [{}, {"preview_error": 0.002, "preview_offset": 1.0}], ids=["exact", "measured"]
)
@pytest.mark.parametrize("points", [5, None])
def test_batch_equals_single_envs_with_preview_across_resets(points, measured):
    kw = {
        "track": "mixed",
        "episode_seconds": 0.3,
        "preview_seconds": 0.25,
        "preview_points": points,
        **measured,
    }
    n, steps = 4, 65
    actions = np.random.default_rng(3).uniform(-1, 1, (steps, n, 1))
    venv = QuarterBogieSB3VecEnv(num_envs=n, seed=30, **kw)
    venv.reset()
    batch, terminal = [], []
    for k in range(steps):
        obs, _, dones, infos = venv.step(actions[k])
        batch.append(obs)
        terminal += [
            (k, i, info["terminal_observation"]) for i, info in enumerate(infos) if dones[i]
        ]
    assert len(terminal) == 2 * n  # two episodes ended in every env
    for i in range(n):
        env = make(**kw)
        env.reset(seed=30 + i)
        for k in range(steps):
            obs, _, _, truncated, _ = env.step(actions[k, i])
            if truncated:
                want = next(t for kk, ii, t in terminal if (kk, ii) == (k, i))
                np.testing.assert_allclose(want, obs, atol=1e-6)
                obs, _ = env.reset()
            np.testing.assert_allclose(batch[k][i], obs, atol=1e-6)


def test_classical_controllers_ignore_the_preview():
    kw = {"track": "random", "episode_seconds": 0.5}
    for name in ("pid", "lqg", "mpc", "lqr"):
        obs_kw = {**kw, "observation": observation_for(name)}
        plain, ahead = make(**obs_kw), make(**obs_kw, preview_seconds=0.5)
        c1, c2 = make_controller(name, plain), make_controller(name, ahead)
        o1, _ = plain.reset(seed=4)
        o2, _ = ahead.reset(seed=4)
        for _ in range(30):
            a1, _ = c1.predict(o1)
            a2, _ = c2.predict(o2)
            np.testing.assert_array_equal(a1, a2)
            o1, *_ = plain.step(a1)
            o2, *_ = ahead.step(a2)
        with pytest.raises(ValueError, match=f"expects observations of {o2.size}"):
            c2.predict(o1)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"preview_seconds": -0.1}, "preview_seconds must be a finite number of seconds >= 0"),
        ({"preview_seconds": float("nan")}, "preview_seconds must be"),
        ({"preview_seconds": "0.5"}, "preview_seconds must be"),
        ({"preview_seconds": 0.5, "preview_points": 0}, "preview_points must be an integer >= 1"),
        ({"preview_seconds": 0.5, "preview_points": True}, "preview_points must be an integer"),
        ({"preview_seconds": 0.5, "preview_points": 2.5}, "preview_points must be an integer"),
        ({"preview_seconds": 1e6}, r"preview_seconds must be at most 10 s"),
        ({"preview_seconds": 5.0, "dt": 1e-3}, r"preview of 5,000 points .* more than the 1000"),
        ({"preview_seconds": 0.5, "preview_points": 10**9}, r"preview of 1,000,000,000 points"),
        ({"preview_points": 5}, r"preview_points=5 sets the preview's points, but the env has"),
    ],
)
def test_bad_preview_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make(**kwargs)


def test_ppo_with_preview_trains_reloads_and_refuses_an_env_without(tmp_path):
    config = tmp_path / "tiny.yml"
    tiny = {"n_steps": 32, "batch_size": 32, "n_epochs": 1, "policy_kwargs": {"net_arch": [8]}}
    config.write_text(yaml.safe_dump({"default": {**tiny, "env": {"episode_seconds": 0.5}}}))
    run = train.main(
        [
            *("--placement", "secondary", "--preview", "0.3", "--out", str(tmp_path / "run")),
            *("--config", str(config), "--timesteps", "128", "--n-envs", "2"),
            *("--eval-episodes", "1", "--evaluations", "1", "--no-progress"),
        ]
    )
    env = make(preview_seconds=0.3)
    agent = PPOAgent.load(run, env=env)
    obs, _ = env.reset(seed=0)
    action, _ = agent.predict(obs)
    assert action.shape == (1,)
    with pytest.raises(ValueError, match="trained for preview_seconds=0.3.*0.0"):
        PPOAgent.load(run, env=make())
    PPOAgent.load(run, env=make(preview_seconds=0.3, preview_points=30))  # the default's
    with pytest.raises(ValueError, match="trained with 30 preview points, the env has 10"):
        PPOAgent.load(run, env=make(preview_seconds=0.3, preview_points=10))
    # evaluate.py: the preview MPC joins the baselines, on the same (preview) env
    out = evaluate.main(
        [
            *("--placement", "secondary", "--model", str(run), "--episodes", "1"),
            *("--controllers", "pid,mpc,preview_mpc,ppo", "--out", str(tmp_path / "eval")),
            "--no-progress",
        ]
    )
    rows = json.loads((out / "metrics.json").read_text())["rows"]
    cost = {
        r["controller"]: -r["mean"]
        for r in rows
        if r["scenario"] == "random" and r["metric"] == "return"
    }
    assert set(cost) == {"pid", "mpc", "preview_mpc", "ppo"}
    assert cost["preview_mpc"] < 0.8 * cost["mpc"], cost


def test_evaluate_refuses_the_preview_mpc_without_a_preview(tmp_path):
    with pytest.raises(SystemExit) as exc:
        evaluate.main(["--placement", "secondary", "--controllers", "preview_mpc"])
    assert exc.value.code == 2


def test_default_preview_has_a_point_per_control_step():
    env = make(preview_seconds=0.5, dt=0.02)
    np.testing.assert_allclose(env.unwrapped.config.preview_offsets, 0.02 * np.arange(1, 26))
    assert env.observation_space.shape == (env.unwrapped.sim.obs_dim + 25,)
    assert make(preview_seconds=0.004).unwrapped.config.preview_offsets.tolist() == [0.004]
