"""The coach acceleration between the control instants, and Sperling's Wz from it."""

import gymnasium as gym
import numpy as np
import pytest

import rail_env  # noqa: F401
from agents import make_controller, observation_for
from agents.rollout import DENSE_PER_STEP, ActionReplay, run_episodes
from rail_env.comfort import mean_comfort_vertical, sperling_wz
from rail_env.system import SuspensionSystem

SEED = 1_000_000  # a held-out random track


def finer_run(name, kw, seconds, factor=10):
    """The coach acceleration of ``name`` on the same track in an env whose control step
    is ``factor`` times shorter, each command held for ``factor`` of its steps: the
    reference, a record dense enough not to alias the held force's steps."""
    coarse = gym.make("QuarterBogie-v0", episode_seconds=seconds, **kw)
    controller = make_controller(name, coarse)
    fine = gym.make("QuarterBogie-v0", episode_seconds=seconds, dt=0.01 / factor, **kw)
    obs, _ = fine.reset(seed=SEED)
    start, accel = np.array([True]), []
    for k in range(round(seconds / 0.01) * factor):
        if k % factor == 0:
            action = controller.predict(obs[None], episode_start=start)[0][0]
            start = np.array([False])
        obs, *_, info = fine.step(action)
        accel.append(info["accel"][0])
    return np.array(accel)


def pid_episode(actuator, seconds, per_step=DENSE_PER_STEP):
    kw = {"placement": "secondary", "actuator": actuator, "track": "random"}
    kw["observation"] = observation_for("pid")
    pid = make_controller("pid", gym.make("QuarterBogie-v0", **kw))
    episode_kw = {**kw, "episode_seconds": seconds}
    return kw, run_episodes(pid, episode_kw, [SEED], dense_per_step=per_step)


@pytest.mark.parametrize("actuator", ["ideal", "lag"])
def test_dense_acceleration_is_that_of_a_ten_times_finer_simulation(actuator):
    """The solution between the control instants, sampled every 1 ms, is the record of
    an env whose control step is 1 ms, each command held for 10 of its steps (Sperling's
    Wz of the two to 1e-4; 2e-8 measured)."""
    kw, ep = pid_episode(actuator, 4.0)
    reference = sperling_wz(finer_run("pid", kw, 4.0), 1000.0)
    assert sperling_wz(ep.dense_accel[:, 0], 1000.0) == pytest.approx(reference, rel=1e-4)


@pytest.mark.parametrize("actuator", ["ideal", "lag"])
def test_sperling_of_held_forces_is_that_of_a_record_without_aliasing(actuator):
    """The PID's held force steps the coach acceleration every 10 ms. Sampled, even
    densely, the steps fold back into the band: at the control instants Wz is several
    per cent too high on the ideal actuator, and the error falls only as the step
    between samples. With the steps band-limited, Wz is that of the solution sampled
    400 times a step (40 kHz: its error a fortieth of the 1-kHz record's)."""
    kw, ep = pid_episode(actuator, 4.0)
    _, brute = pid_episode(actuator, 4.0, per_step=400)
    reference = sperling_wz(brute.dense_accel[:, 0], 40_000.0)
    # to the transform the record's ends, which differ, are a step too: 5e-4 of it here
    assert ep.sperling()[0] == pytest.approx(reference, rel=1e-3)
    at_instants = sperling_wz(ep.accel[:, 0, 0], 100.0)  # the aliasing this avoids
    assert at_instants > (1.02 if actuator == "ideal" else 1.002) * reference


def test_dense_acceleration_meets_the_env_at_the_control_instants():
    """Every DENSE_PER_STEP-th sample is the instant the env records: the exact solution
    against the env's own RK4 sub-steps (with a track step inside the episode, `both`)."""
    for kw in (
        {"placement": "secondary", "track": "random"},
        {"placement": "both", "actuator": "lag", "track": "step", "step_time": 0.2055},
    ):
        kw = {**kw, "episode_seconds": 1.0, "observation": observation_for("lqg")}
        ep = run_episodes(make_controller("lqg", gym.make("QuarterBogie-v0", **kw)), kw, [SEED])
        dense = ep.dense_accel[:, 0]
        assert dense.shape == (ep.accel.shape[0] * DENSE_PER_STEP,)
        at_instants = dense[DENSE_PER_STEP - 1 :: DENSE_PER_STEP]
        scale = np.abs(ep.accel[:, 0, 0]).max()
        # the track step inside one control step is a ramp over 1 ms here
        np.testing.assert_allclose(at_instants, ep.accel[:, 0, 0], atol=2e-3 * scale)
        if kw["track"] == "random":
            np.testing.assert_allclose(at_instants, ep.accel[:, 0, 0], atol=1e-4 * scale)


def test_peak_of_the_passive_coach_after_a_step_is_the_exact_one():
    """REFERENCE §1: after a 1 m step the passive coach's acceleration peaks at
    1282 m/s², so 12.82 m/s² after 10 mm. Every 1 ms the record finds it to 0.2 %; at
    the 10-ms control instants alone it reads 1.2 % low."""
    kw = {"track": "step", "step_amplitude": 0.01, "step_time": 0.5, "episode_seconds": 2.0}
    ep = run_episodes(make_controller("passive", gym.make("QuarterBogie-v0", **kw)), kw, [0])
    assert ep.peak_accel()[0] == pytest.approx(12.82, rel=2e-3)
    assert np.abs(ep.accel[:, 0, 0]).max() < 0.99 * 12.82
    ep = run_episodes(
        make_controller("passive", gym.make("QuarterBogie-v0", **kw)), kw, [0], dense=False
    )
    assert ep.dense_accel is None and ep.peak_accel()[0] == np.abs(ep.accel[:, 0, 0]).max()


def test_mean_comfort_of_a_five_minute_run_does_not_depend_on_the_sampling():
    """EN 12299's vertical term of a 5-min run (its dense record solved in three chunks)
    under random held forces, the hardest staircase: from the band-limited record, the
    same at 1 and 2 kHz; sampled plainly, it moves by several per cent."""
    steps = 30_000
    actions = np.random.default_rng(5).uniform(-1, 1, (steps, 1, 1))
    kw = {"track": "random", "episode_seconds": 300.0}
    figures = {}
    for per_step in (10, 20):
        ep = run_episodes(ActionReplay(actions), kw, [SEED], dense_per_step=per_step)
        at_instants = ep.dense_accel[per_step - 1 :: per_step, 0]
        scale = np.abs(ep.accel[:, 0, 0]).max()
        np.testing.assert_allclose(at_instants, ep.accel[:, 0, 0], atol=1e-4 * scale)
        plain = mean_comfort_vertical(ep.dense_accel[:, 0], per_step * 100.0)
        figures[per_step] = (ep.n_mv_vertical()[0], plain["n_mv_vertical"])
    assert figures[10][0] == pytest.approx(figures[20][0], rel=1e-3)
    assert abs(figures[10][1] / figures[20][1] - 1) > 5e-3
    short = run_episodes(ActionReplay(actions[:1000]), {**kw, "episode_seconds": 10.0}, [SEED])
    assert np.isnan(short.n_mv_vertical()).all()


def test_no_dense_record_where_the_solution_is_not_linear():
    """The hydraulic servo is not linear, nor is a bump stop's contact: Wz then comes
    from the record at the control instants."""
    kw = {"placement": "secondary", "actuator": "hydraulic", "track": "random"}
    kw = {**kw, "episode_seconds": 1.0, "observation": observation_for("pid")}
    ep = run_episodes(make_controller("pid", gym.make("QuarterBogie-v0", **kw)), kw, [SEED])
    assert np.isnan(ep.dense_accel).all()
    assert ep.sperling()[0] == sperling_wz(ep.accel[:, 0, 0], 100.0)
    # a big step drives the passive bogie onto its stops
    kw = {"track": "step", "step_amplitude": 0.08, "step_time": 0.1, "episode_seconds": 1.0}
    ep = run_episodes(make_controller("passive", gym.make("QuarterBogie-v0", **kw)), kw, [0])
    assert ep.terms["bump_stop"].max() > 0 and np.isnan(ep.dense_accel).all()


def test_held_command_accelerations_bad_input():
    with pytest.raises(ValueError, match="needs a linear system"):
        SuspensionSystem(actuator="hydraulic").held_command_accelerations(
            np.zeros((1, 8)), [[0.0]], np.zeros((1, 3)), 0.01
        )
    system = SuspensionSystem()
    for states, commands, levels in (
        (np.zeros((2, 5)), np.zeros((2, 1)), np.zeros((2, 3))),
        (np.zeros((2, 6)), np.zeros((3, 1)), np.zeros((2, 3))),
        (np.zeros((2, 6)), np.zeros((2, 1)), np.zeros((2, 1))),
    ):
        with pytest.raises(ValueError, match="must be"):
            system.held_command_accelerations(states, commands, levels, 0.01)
    for dt in (0.0, -0.01, float("nan")):
        with pytest.raises(ValueError, match="dt must be a control period > 0 s"):
            system.held_command_accelerations(np.zeros((1, 6)), [[0.0]], np.zeros((1, 3)), dt)


def test_band_limited_staircase_keeps_each_frequency_below_half_its_rate():
    """Held samples of a cosine at f: the staircase's Fourier series holds it sinc(f dt)
    as large, half a step late, and its images at 100 Hz +- f; below half the rate each
    line is kept as it is, and the mean is the held values' mean."""
    from rail_env.metrics import band_limited_staircase

    dt, k = 0.01, np.arange(200)
    per_step = 8
    t = np.arange(1, k.size * per_step + 1) * dt / per_step
    for f in (5.0, 20.0, 45.0):
        fine = band_limited_staircase(np.cos(2 * np.pi * f * k * dt), dt, per_step)
        late = 2 * np.pi * f * (t - dt / 2)
        assert 2 * np.mean(fine * np.cos(late)) == pytest.approx(np.sinc(f * dt), abs=1e-9)
        assert 2 * np.mean(fine * np.sin(late)) == pytest.approx(0.0, abs=1e-9)
        image = 100.0 - f  # below the 400 Hz half-rate: kept, sinc((100 - f) dt) as large
        ratio = 2 * np.mean(fine * np.cos(2 * np.pi * image * (t - dt / 2)))
        assert abs(ratio) == pytest.approx(abs(np.sinc(image * dt)), abs=1e-9)
    values = np.random.default_rng(0).normal(size=k.size)
    assert np.mean(band_limited_staircase(values, dt, per_step)) == pytest.approx(values.mean())
    for bad in ((np.zeros((2, 2)), dt, 4), (values, 0.0, 4), (values, dt, 0)):
        with pytest.raises(ValueError, match="must be"):
            band_limited_staircase(*bad)
