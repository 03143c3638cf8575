"""The measured preview: a level error fixed along the track (``preview_error``) and a
position error drawn once an episode (``preview_offset``)."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import rail_env  # noqa: F401
from rail_env.envs.vector import QuarterBogieVectorEnv

SCALE = 0.005  # m: the preview entries are level differences over 5 mm
GRID = 0.25  # m: the level error is white on this grid


def make(**kwargs):
    return gym.make("QuarterBogie-v0", **kwargs)


def test_a_measured_preview_changes_only_the_preview():
    """The tracks, the bogie, the rewards, the other entries and their sensor noise are
    exactly those with an exact preview: the error has its own stream."""
    kw = {"track": "mixed", "episode_seconds": 1.0, "preview_seconds": 0.2, "sensor_noise": 0.05}
    exact = make(**kw)
    measured = make(**kw, preview_error=0.001, preview_offset=0.5)
    rng = np.random.default_rng(2)
    differed = 0.0
    for seed in range(4):  # steps, bumps and random tracks
        o1, i1 = exact.reset(seed=seed)
        o2, i2 = measured.reset(seed=seed)
        offset = i2["scenario"].pop("preview_offset")
        assert i1["scenario"] == i2["scenario"] and offset != 0.0
        d = exact.unwrapped.sim.obs_dim
        for _ in range(100):
            np.testing.assert_array_equal(o1[:d], o2[:d])
            differed = max(differed, float(np.abs(o1[d:] - o2[d:]).max()))
            a = rng.uniform(-1, 1, 1)
            o1, r1, _, _, i1 = exact.step(a)
            o2, r2, _, _, i2 = measured.step(a)
            assert r1 == r2
            np.testing.assert_array_equal(i1["state"], i2["state"])
    assert differed > 0.1  # the preview itself did change


def test_the_level_error_is_fixed_along_the_track_and_white_on_its_grid():
    """At 25 m/s and dt = 0.01 s every step and every preview point is one 0.25 m grid
    point further, so on level track entry k after step n is ``(e[n + k] - e[n]) /
    scale`` for the grid's errors ``e``.

    Fixed along the track: the reading of a point does not change from one look to the
    next, ``D[n, k] - D[n, 1] = D[n + 1, k - 1]`` (a fresh error at every look would
    break this). White of RMS sigma: ``D[0, k]`` has variance ``2 sigma²`` and
    covariance ``sigma²`` between entries, over 4096 envs within 4 standard errors.
    """
    sigma, points = 0.001, 8
    kw = {
        "track": "step",
        "step_amplitude": 0.0,
        "speed": 25.0,
        "preview_seconds": points * 0.01,
        "preview_error": sigma,
        "episode_seconds": 1.0,
    }
    n_envs = 4096
    env = QuarterBogieVectorEnv(num_envs=n_envs, **kw)
    obs, _ = env.reset(seed=0)
    looks = [obs[:, -points:].astype(np.float64) * SCALE]
    for _ in range(70):  # past a refill of the track samples (64 steps)
        obs, *_ = env.step(np.zeros((n_envs, 1), dtype=np.float32))
        looks.append(obs[:, -points:].astype(np.float64) * SCALE)
    d = np.array(looks)  # (look, env, k - 1)
    np.testing.assert_allclose(d[:-1, :, 1:] - d[:-1, :, :1], d[1:, :, :-1], atol=1e-8)
    first = d[0]
    cov = first.T @ first / n_envs
    variance, covariance = np.diag(cov), cov[np.triu_indices(points, 1)]
    se_var = 2 * sigma**2 * np.sqrt(2 / n_envs)  # of a variance 2 sigma² (normal)
    assert np.all(np.abs(variance - 2 * sigma**2) < 4 * se_var), variance / sigma**2
    se_cov = sigma**2 * np.sqrt(5 / n_envs)  # (2 sigma²)² + sigma⁴ over n
    assert np.all(np.abs(covariance - sigma**2) < 4 * se_cov), covariance / sigma**2
    assert np.all(np.abs(first.mean(axis=0)) < 4 * sigma * np.sqrt(2 / n_envs))


def test_the_position_error_shifts_where_the_preview_sees_a_step():
    """A 10 mm step at 0.5 s (15 m at 30 m/s) under a 0.1 s preview: the last entry
    first sees it at the step whose reach passes 15 m, which gives each env's position
    error to within a step (0.3 m). Against the reported offset, and its spread over
    4096 envs against the RMS asked for."""
    rms, n_envs = 0.5, 4096
    kw = {
        "track": "step",
        "step_amplitude": 0.01,
        "step_time": 0.5,
        "preview_seconds": 0.1,
        "preview_offset": rms,
        "episode_seconds": 0.6,
    }
    env = QuarterBogieVectorEnv(num_envs=n_envs, **kw)
    obs, info = env.reset(seed=1)
    offset = info["scenario"]["preview_offset"]
    first_seen = np.full(n_envs, -1)
    for n in range(1, 60):
        obs, *_ = env.step(np.zeros((n_envs, 1), dtype=np.float32))
        seen = (obs[:, -1] * SCALE > 0.005) & (first_seen < 0)
        first_seen[seen] = n
    assert np.all(first_seen > 0)
    # Seen after step n: n dt + 0.1 + offset / v >= 0.5 > (n - 1) dt + 0.1 + offset / v.
    upper = 30.0 * (0.5 - 0.1 - (first_seen - 1) * 0.01)
    lower = 30.0 * (0.5 - 0.1 - first_seen * 0.01)
    assert np.all((offset > lower - 1e-9) & (offset <= upper + 1e-9))
    estimate = (lower + upper) / 2
    assert abs(estimate.std() - rms) < 4 * rms / np.sqrt(2 * n_envs) + 0.3 / np.sqrt(12)
    assert abs(offset.std() - rms) < 4 * rms / np.sqrt(2 * n_envs)
    assert abs(offset.mean()) < 4 * rms / np.sqrt(n_envs)


def test_a_measured_preview_on_a_profile_read_through_its_own_level(tmp_path):
    """A profile on an uneven grid is sampled through its own ``level`` (no compiled
    kind): the preview is still the track plus the error at the shifted position."""
    path = tmp_path / "dip.csv"
    x = np.r_[0.0, np.sort(np.random.default_rng(0).uniform(1, 299, 200)), 300.0]
    path.write_text("distance,level\n" + "\n".join(f"{a},{0.004 * np.sin(a / 7.0)}" for a in x))
    env = make(
        track=str(path),
        preview_seconds=0.2,
        preview_error=0.0005,
        preview_offset=0.4,
        episode_seconds=1.0,
    )
    obs, info = env.reset(seed=2)
    sim = env.unwrapped.sim
    road, errors = sim.tracks[0], sim._error_tracks[0]
    shift = info["scenario"]["preview_offset"] / 30.0

    def reading(t):
        return road.level(t + shift) + errors.level(t + shift)

    ahead = sim.config.preview_offsets
    for n in range(80):
        t = n * 0.01
        want = (reading(t + ahead) - reading(np.array([t]))[0]) / SCALE
        np.testing.assert_allclose(obs[-ahead.size :], want, atol=1e-5, rtol=1e-6)
        obs, *_ = env.step(np.zeros(1))
    # The error track is white draws of the RMS asked for on the 0.25 m grid.
    assert np.allclose(np.diff(errors.distance), GRID)
    assert 0.8 < errors.levels.std() / 0.0005 < 1.2


@pytest.mark.parametrize("actuator", ["ideal", "hydraulic"])
def test_checkers_pass_with_a_measured_preview(actuator):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = make(actuator=actuator, preview_seconds=0.2, preview_error=0.001, preview_offset=0.3)
        gym_check_env(env.unwrapped)
        sb3_check_env(env.unwrapped, warn=True)


def test_no_error_is_the_exact_preview():
    envs = [make(preview_seconds=0.2, **x) for x in ({}, {"preview_error": 0.0})]
    outs = [e.reset(seed=4)[0] for e in envs]
    np.testing.assert_array_equal(*outs)
    for _ in range(70):
        outs = [e.step(np.full(1, 0.3))[0] for e in envs]
        np.testing.assert_array_equal(*outs)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"preview_seconds": 0.1, "preview_error": -0.001}, "preview_error must be a finite RMS"),
        ({"preview_seconds": 0.1, "preview_error": float("nan")}, "preview_error must be"),
        ({"preview_seconds": 0.1, "preview_offset": True}, "preview_offset must be"),
        ({"preview_seconds": 0.1, "preview_offset": "1"}, "preview_offset must be"),
        ({"preview_error": 0.001}, "error of the preview, but the env has none"),
        ({"preview_offset": 0.5}, "give preview_seconds > 0"),
    ],
)
def test_bad_preview_error_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make(**kwargs)


def test_train_and_evaluate_take_the_preview_errors(tmp_path, monkeypatch):
    """`train.py --preview-error/--preview-offset` train in that env, keep it in
    config.yaml and name it in the run folder; `evaluate.py` evaluates the run with its
    own errors or with the ones it is given, every controller on the same draws, and
    says so; both refuse the errors without a preview."""
    import json
    from pathlib import Path

    import yaml

    import evaluate
    import train
    from agents.ppo import PPOAgent

    monkeypatch.chdir(tmp_path)
    config = tmp_path / "tiny.yml"
    tiny = {"n_steps": 32, "batch_size": 32, "n_epochs": 1, "policy_kwargs": {"net_arch": [8]}}
    config.write_text(yaml.safe_dump({"default": {**tiny, "env": {"episode_seconds": 0.5}}}))
    common = ["--config", str(config), "--timesteps", "64", "--n-envs", "2", "--no-progress"]
    common += ["--eval-episodes", "1", "--evaluations", "1"]
    run = train.main(
        [
            *("--placement", "secondary", "--preview", "0.1", *common),
            *("--preview-error", "0.0005", "--preview-offset", "0.5"),
        ]
    )
    assert run == Path("runs") / "ppo-secondary-ideal-preview0.1-err0.0005-off0.5-s0"
    env = yaml.safe_load((run / "config.yaml").read_text())["env"]
    assert (env["preview_error"], env["preview_offset"]) == (0.0005, 0.5)
    assert PPOAgent.load(run).config.preview_error == 0.0005
    reports = {}
    for errors in ([], ["--preview-error", "0.002", "--preview-offset", "0"]):
        out = evaluate.main(
            [
                *("--placement", "secondary", "--model", str(run), "--episodes", "1", *errors),
                *("--controllers", "passive,pid,preview_mpc,ppo", "--no-progress"),
                *("--out", str(tmp_path / f"eval{len(errors)}")),
            ]
        )
        reports[len(errors)] = (out / "report.md").read_text()
        rows = json.loads((out / "metrics.json").read_text())["rows"]
        assert {r["controller"] for r in rows} == {"passive", "pid", "preview_mpc", "ppo"}
    assert "level error RMS 0.0005 m" in reports[0] and "position error RMS 0.5 m" in reports[0]
    assert "level error RMS 0.002 m" in reports[4] and "position error RMS 0 m" in reports[4]
    assert "PPO trained with preview_error=0.0005, preview_offset=0.5" in reports[4]
    for argv in (
        ["--placement", "secondary", "--preview-error", "0.001", *common],
        ["--resume", str(run), "--preview-offset", "1"],
    ):
        with pytest.raises(SystemExit) as stop:
            train.main(argv)
        assert stop.value.code == 2
    for argv in (
        ["--placement", "secondary", "--controllers", "pid", "--preview-error", "0.001"],
        ["--placement", "secondary", "--model", str(run), "--preview-offset", "-1"],
    ):
        with pytest.raises(SystemExit) as stop:
            evaluate.main(argv)
        assert stop.value.code == 2


def test_the_error_covariance_is_the_envs():
    """`spline_error_covariance` (the preview MPC's model of the error) against the
    env's own draws: 4096 envs x 40 steps on level track, within 8 % (the draws are
    correlated along the track, fewer than their number)."""
    from agents.mpc import spline_error_covariance

    sigma, n = 0.001, 4096
    kw = {"track": "step", "step_amplitude": 0.0, "preview_seconds": 0.1, "episode_seconds": 1.0}
    env = QuarterBogieVectorEnv(num_envs=n, preview_error=sigma, **kw)
    env.reset(seed=0)
    reads = []
    for _ in range(40):
        obs, *_ = env.step(np.zeros((n, 1), dtype=np.float32))
        reads.append(obs[:, -10:].astype(np.float64) * SCALE)  # the track is level: all error
    d = np.concatenate(reads)
    want = spline_error_covariance(np.arange(1, 11) * 0.01, sigma, GRID, 30.0)
    assert np.abs(d.T @ d / len(d) - want).max() < 0.08 * want.max()


def test_the_preview_smoother_leaves_an_error_orthogonal_to_what_it_saw():
    """The orthogonality principle, on the track model simulated: the smoothed preview's
    error is uncorrelated with the measured preview and with the track state it was
    given (so no linear estimator does better), and its error is smaller than the
    measured preview's."""
    from agents.mpc import PreviewMPCController, preview_smoother, spline_error_covariance

    env = make(track="random", preview_seconds=0.1)
    config = env.unwrapped.config
    track = PreviewMPCController.from_env(env).model.track
    times = config.preview_offsets
    error_cov = spline_error_covariance(times, 0.0005, GRID, 30.0)
    wy, wx = preview_smoother(track, times, config.dt, error_cov)
    rng = np.random.default_rng(0)
    n, steps = 200_000, times.size
    j = track.level_change.shape[0] - 1
    noise = rng.multivariate_normal(
        np.zeros(track.noise_cov.shape[0] - j), track.noise_cov[j:, j:], (steps, n)
    )
    xi0 = rng.multivariate_normal(np.zeros(track.transition.shape[0]), track.stationary_cov, n)
    xi, level, levels = xi0.copy(), np.zeros(n), []
    for s in range(steps):  # one preview point per step
        level = level + xi @ track.level_change[-1] + noise[s, :, 0]
        levels.append(level)
        xi = xi @ track.transition.T + noise[s, :, 1:]
    truth = np.array(levels).T
    seen = truth + rng.multivariate_normal(np.zeros(steps), error_cov, n)
    error = seen @ wy + xi0 @ wx - truth
    for data in (seen, xi0):
        corr = (error - error.mean(0)).T @ (data - data.mean(0)) / n
        corr /= np.outer(error.std(0), data.std(0))
        assert np.abs(corr).max() < 4.5 / np.sqrt(n), np.abs(corr).max()
    assert np.all(error.var(0) < np.diag(error_cov))


def test_the_preview_mpc_weighs_a_measured_preview():
    """With a 1 mm level error the preview MPC that knows it beats the blind MPC, and the
    one that takes the preview as exact does worse than either (its cost several
    times the blind MPC's)."""
    import dataclasses

    from agents.mpc import MPCController, PreviewMPCController
    from agents.rollout import run_episodes

    kw = {"track": "random", "preview_seconds": 0.1, "preview_error": 0.001, "episode_seconds": 3.0}
    env = make(**kw)
    config, layout = env.unwrapped.config, env.unwrapped.observation_layout
    naive = PreviewMPCController(dataclasses.replace(config, preview_error=0.0), layout)
    cost = {
        name: -run_episodes(policy, kw, [300, 301, 302, 303]).returns.mean()
        for name, policy in (
            ("aware", PreviewMPCController(config, layout)),
            ("blind", MPCController.from_env(env)),
            ("naive", naive),
        )
    }
    assert cost["aware"] < 0.95 * cost["blind"] and cost["naive"] > 2 * cost["blind"], cost


def test_the_preview_mpc_weighs_a_position_error():
    """On the primary placement a 1 m position error cost the preview MPC that ignores it
    a third more than the one that weighs it (8 tracks: 99.8 against 76.6)."""
    import dataclasses

    from agents.mpc import PreviewMPCController
    from agents.rollout import run_episodes

    kw = {"placement": "primary", "track": "random", "preview_seconds": 0.1}
    kw |= {"preview_offset": 1.0, "episode_seconds": 3.0}
    env = make(**kw)
    config, layout = env.unwrapped.config, env.unwrapped.observation_layout
    ignoring = PreviewMPCController(dataclasses.replace(config, preview_offset=0.0), layout)
    cost = [
        -run_episodes(policy, kw, [300, 301, 302, 303]).returns.mean()
        for policy in (PreviewMPCController(config, layout), ignoring)
    ]
    assert cost[0] < 0.9 * cost[1], cost
