import re

import gymnasium as gym
import numpy as np
import pytest
from conftest import M1, M2, M3, exact_step_response, reference_matrices

import rail_env  # noqa: F401
from rail_env.integrator import RK4Integrator
from rail_env.metrics import settling_time
from rail_env.params import BogieParams, SuspensionLimits
from rail_env.system import SuspensionSystem
from rail_env.tracks import StepTrack


def simulate_step(integ, amplitude=1.0, step_time=0.0, seconds=3.0, cmd=0.0):
    track = StepTrack(amplitude, step_time)
    n = round(seconds / integ.dt)
    z = integ.system.initial_state()
    w = integ.initial_filter_state()
    u = np.full((1, integ.system.n_commands), cmd)
    out = np.zeros((n + 1, z.shape[1]))
    out[0] = z[0]
    for k in range(n):
        res = integ.step_track(z, u, k * integ.dt, track, w)
        z, w = res.state, res.filter_state
        out[k + 1] = z[0]
    return np.arange(n + 1) * integ.dt, out


def passive():
    return SuspensionSystem(placement="secondary", actuator="ideal")


def step_error(substeps, dt=0.005):
    t, x = simulate_step(RK4Integrator(passive(), dt, substeps))
    return np.max(np.abs(x[:, :3] - exact_step_response(t)[:, :3]))


def test_default_substep_matches_matrix_exponential():
    assert step_error(None) <= 1e-5


def test_plain_rk4_at_1ms_errs_as_reference_says():
    # REFERENCE: plain RK4 at a 1 ms sub-step errs by about 2.6e-4 on the unit step.
    assert step_error(5) == pytest.approx(2.6e-4, rel=0.1)


def test_fourth_order():
    ratio = step_error(5) / step_error(10)
    assert 13.0 < ratio < 19.0


@pytest.mark.parametrize("compiled_map", [False, True])
def test_control_step_map_equals_textbook_rk4(compiled_map):
    """The precomputed control-step map (NumPy-built, or built by the compiled step as
    for drawn bogies) against RK4 written out here, step by step."""
    a, b = reference_matrices()
    dt, substeps = 0.005, 7
    h = dt / substeps
    integ = RK4Integrator(passive(), dt, substeps, compiled_map=compiled_map)

    def level(t):  # a smooth track, evaluated at the stage times
        return 0.01 * np.sin(2 * np.pi * 3.0 * t) + 0.004 * np.cos(2 * np.pi * 17.0 * t)

    x_ref = np.zeros(6)
    z = np.zeros((1, 6))
    for k in range(40):
        t0 = k * dt
        for j in range(substeps):
            t = t0 + j * h
            f = lambda x, tt: a @ x + b * level(tt)  # noqa: E731
            k1 = f(x_ref, t)
            k2 = f(x_ref + h / 2 * k1, t + h / 2)
            k3 = f(x_ref + h / 2 * k2, t + h / 2)
            k4 = f(x_ref + h * k3, t + h)
            x_ref = x_ref + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        z = integ.step(z, np.zeros((1, 1)), level(t0 + integ.stage_offsets)[None]).state
        np.testing.assert_allclose(z[0], x_ref, rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("placement", ["secondary", "primary", "both"])
@pytest.mark.parametrize("actuator", ["ideal", "lag"])
def test_compiled_map_equals_the_numpy_map(placement, actuator):
    """With the weighting filter and the stroke checks of the bump stops, every entry."""
    system = SuspensionSystem(placement=placement, actuator=actuator, bump_stops=True)
    numpy_map = RK4Integrator(system, 0.01).map
    compiled = RK4Integrator(system, 0.01, compiled_map=True).map
    assert numpy_map.shape == compiled.shape and numpy_map.shape[0] > 6 + 8 + 1  # ratios in
    np.testing.assert_allclose(compiled, numpy_map, rtol=0, atol=1e-12 * np.abs(numpy_map).max())


def test_reference_peaks_and_settling_times():
    # REFERENCE §1, exact figures for a unit step.
    integ = RK4Integrator(passive(), dt=0.0005)
    t, x = simulate_step(integ, seconds=3.0)
    expected = {  # mass: (peak, time of peak, 2 % settling, 5 % settling)
        0: (1.726, 0.147, 1.481, 1.152),
        1: (1.397, 0.137, 1.291, 0.829),
        2: (1.783, 0.012, 0.334, 0.205),
    }
    for mass, (peak, t_peak, ts2, ts5) in expected.items():
        u = x[:, mass]
        assert u.max() == pytest.approx(peak, abs=1.5e-3)
        assert t[np.argmax(u)] == pytest.approx(t_peak, abs=1.5e-3)
        for band, ts in ((0.02, ts2), (0.05, ts5)):
            outside = np.nonzero(np.abs(u - 1.0) > band)[0]
            assert t[outside[-1] + 1] == pytest.approx(ts, abs=2e-3)
            assert settling_time(t, u, 1.0, band) == pytest.approx(ts, abs=6e-4)  # interpolated


@pytest.mark.parametrize("step_time", [0.01234, 0.0125, 0.015])
def test_step_inside_or_on_a_substep_is_integrated_accurately(step_time):
    integ = RK4Integrator(passive(), dt=0.005)
    t, x = simulate_step(integ, step_time=step_time, seconds=1.0)
    exact = exact_step_response(t, delay=step_time)
    assert np.max(np.abs(x[:, :3] - exact[:, :3])) <= 1e-5


def test_linearity(rng):
    system = SuspensionSystem(placement="both", actuator="lag")
    integ = RK4Integrator(system, dt=0.005)
    levels = rng.normal(size=(50, integ.n_levels)) * 1e-3
    cmds = rng.uniform(-0.4, 0.4, size=(50, 2))

    def run(scale):
        z = system.initial_state()
        for lv, u in zip(levels, cmds, strict=True):
            z = integ.step(z, scale * u[None], scale * lv[None]).state
        return z

    np.testing.assert_allclose(run(2.0), 2.0 * run(1.0), rtol=1e-10, atol=1e-18)


def test_undamped_unforced_system_conserves_energy():
    params = BogieParams(secondary_damping=0.0, primary_damping=0.0)
    system = SuspensionSystem(params=params)
    integ = RK4Integrator(system, dt=0.005)
    m = np.diag([params.coach_mass, params.frame_mass, params.wheelset_mass])
    k = system.model.stiffness_matrix

    def energy(z):
        u, v = z[0, :3], z[0, 3:6]
        return 0.5 * v @ m @ v + 0.5 * u @ k @ u

    z = np.array([[0.01, -0.005, 0.002, 0.0, 0.1, -0.2]])
    e0 = energy(z)
    levels = np.zeros((1, integ.n_levels))
    for _ in range(round(10.0 / integ.dt)):
        z = integ.step(z, np.zeros((1, 1)), levels).state
    # RK4 dissipates O((omega h)^6) per step: tiny at the default sub-step.
    assert abs(energy(z) - e0) / e0 < 1e-4


def test_batch_equals_single(rng):
    system = SuspensionSystem(placement="secondary", actuator="hydraulic")
    integ = RK4Integrator(system, dt=0.005)
    n = 4
    levels = rng.normal(size=(20, n, integ.n_levels)) * 1e-3
    cmds = rng.uniform(-1, 1, size=(20, n, 1))
    z_batch = system.initial_state(n)
    w_batch = integ.initial_filter_state(n)
    for lv, u in zip(levels, cmds, strict=True):
        res = integ.step(z_batch, u, lv, w_batch)
        z_batch, w_batch = res.state, res.filter_state
    for i in range(n):
        z, w = system.initial_state(), integ.initial_filter_state()
        for lv, u in zip(levels, cmds, strict=True):
            res = integ.step(z, u[i : i + 1], lv[i : i + 1], w)
            z, w = res.state, res.filter_state
        np.testing.assert_allclose(z, z_batch[i : i + 1], rtol=1e-12, atol=1e-12)


def test_default_substep_is_derived_from_fastest_eigenvalue():
    system = passive()
    integ = RK4Integrator(system, dt=0.01)
    lam = np.max(np.abs(np.linalg.eigvals(reference_matrices()[0])))
    assert lam * integ.h <= 0.07
    assert lam * (integ.dt / (integ.substeps - 1)) > 0.07  # and not needlessly small


@pytest.mark.parametrize("substeps", [1, 2])
def test_inaccurate_substep_rejected(substeps):
    with pytest.raises(ValueError, match=r"too long for the fastest eigenvalue.*substeps >= \d+"):
        RK4Integrator(passive(), dt=0.01, substeps=substeps)


def test_contact_rate_is_the_fastest_mode_with_the_stops_engaged():
    """Equations (1)-(3) with a bump stop's spring (58 MN/m) across each suspension."""
    a, _ = reference_matrices()
    stop = 58e6
    for upper, lower, upper_mass, lower_mass in ((0, 1, M1, M2), (1, 2, M2, M3)):
        a[3 + upper, [upper, lower]] += [-stop / upper_mass, stop / upper_mass]
        a[3 + lower, [upper, lower]] += [stop / lower_mass, -stop / lower_mass]
    expected = np.max(np.abs(np.linalg.eigvals(a)))
    assert SuspensionSystem(bump_stops=True).contact_rate == pytest.approx(expected, rel=1e-9)
    assert expected == pytest.approx(477.0, abs=0.5)  # 264 1/s out of contact


def test_a_stop_too_stiff_for_the_substep_is_refused_with_the_substeps_it_needs():
    """A 1e11 N/m stop at the default sub-step would make RK4 blow up at the first
    contact; it is refused, and runs with the sub-steps the message names."""
    stiff = SuspensionLimits(bump_stop_stiffness=1e11)
    refused = r"bump_stop_stiffness 1e\+11 N/m.*past RK4's stability.*substeps >= \d+"
    with pytest.raises(ValueError, match=refused) as error:
        RK4Integrator(SuspensionSystem(limits=stiff, bump_stops=True), dt=0.01)
    needed = int(re.search(r"substeps >= (\d+)", str(error.value)).group(1))
    RK4Integrator(SuspensionSystem(limits=stiff), dt=0.01)  # no stops: nothing to refuse
    env = gym.make(
        "QuarterBogie-v0",
        track="step",
        step_amplitude=0.1,  # the wheel thrown up into the primary stop
        step_time=0.0,
        limits=stiff,
        substeps=needed,
    )
    env.reset(seed=0)
    contact = 0.0
    for _ in range(300):
        *_, info = env.step(np.zeros(1))
        contact += info["reward_terms"]["bump_stop"]
    assert contact > 0
    assert np.all(np.isfinite(info["state"])) and info["state"][0] == pytest.approx(0.1, abs=1e-3)


@pytest.mark.parametrize("dt", [0.0, -0.01, float("nan"), float("inf")])
def test_bad_dt(dt):
    with pytest.raises(ValueError, match="dt must be"):
        RK4Integrator(passive(), dt=dt)


@pytest.mark.parametrize(
    ("dt", "substeps", "why"),
    [(5.0, None, r"for the fastest eigenvalue \|lambda\| = 264 1/s"), (0.01, 10**5, "asked for")],
)
def test_a_map_too_big_for_memory_is_refused(dt, substeps, why):
    # 5 s at the accurate sub-step would be ~19,000 of them: a map of ~38,000 columns
    with pytest.raises(ValueError, match=rf"sub-steps per control step .*{why}.* than the 1000"):
        RK4Integrator(passive(), dt=dt, substeps=substeps)


@pytest.mark.parametrize("substeps", [0, -3, 2.5, True])
def test_bad_substeps(substeps):
    with pytest.raises(ValueError, match="substeps must be an integer"):
        RK4Integrator(passive(), dt=0.005, substeps=substeps)


def test_one_batched_call_splits_each_systems_own_track_step():
    """Systems with different step times (and one without a step) in one call, each
    against its own matrix-exponential solution."""
    integ = RK4Integrator(passive(), dt=0.005)
    step_times = np.array([0.01234, 0.0125, 0.015, 0.0171, 10.0])
    amplitudes = np.array([1.0, -0.5, 2.0, 1.0, 1.0])
    tracks = [StepTrack(a, s) for a, s in zip(amplitudes, step_times, strict=True)]
    n = 200
    z = np.zeros((len(tracks), 6))
    w = integ.initial_filter_state(len(tracks))
    u = np.zeros((len(tracks), 1))
    # Each system runs on its own clock: system i starts i control steps later.
    offsets = np.arange(len(tracks)) * integ.dt
    worst = 0.0
    for k in range(n):
        res = integ.step_track(z, u, k * integ.dt + offsets, tracks, w)
        z, w = res.state, res.filter_state
        t_end = (k + 1) * integ.dt + offsets
        for i, track in enumerate(tracks):
            exact = exact_step_response(t_end[i : i + 1], track.amplitude, track.step_time)
            worst = max(worst, np.max(np.abs(z[i, :3] - exact[0, :3])) / abs(track.amplitude))
    assert worst <= 1e-5
    assert np.all(z[-1] == 0.0)  # the step at 10 s is never reached


def test_track_count_must_match_systems():
    integ = RK4Integrator(passive(), dt=0.005)
    with pytest.raises(ValueError, match="2 tracks for 3 systems"):
        integ.step_track(np.zeros((3, 6)), np.zeros((3, 1)), 0.0, [StepTrack()] * 2)


def nonlinear_case(rng, actuator, placement, rows=12):
    """States with strokes up to ~2 clearances and saturated pressures, filter states,
    commands past the range."""
    system = SuspensionSystem(placement=placement, actuator=actuator, bump_stops=True)
    integ = RK4Integrator(system, dt=0.01)
    z = np.zeros((rows, system.n_states))
    z[:, :3] = rng.normal(scale=0.02, size=(rows, 3))
    z[:, 3:6] = rng.normal(scale=0.2, size=(rows, 3))
    for act, sl in zip(system.actuators, system.actuator_slices, strict=True):
        if act.state_names == ("spool_position", "load_pressure"):
            z[:, sl.start] = rng.uniform(-1, 1, rows) * act.spool_max
            z[:, sl.start + 1] = rng.uniform(-1.2, 1.2, rows) * act.supply_pressure
    w = rng.normal(size=(rows, integ.n_filter))
    cmd = np.clip(rng.uniform(-1.5, 1.5, (rows, system.n_commands)), -1, 1)
    return integ, z, w, cmd


def assert_same_step(got, ref):
    scale = np.abs(ref.state).max(axis=0) + 1e-12
    assert np.allclose(got.state / scale, ref.state / scale, rtol=0, atol=1e-12)
    assert np.allclose(got.filter_state, ref.filter_state, rtol=1e-12, atol=1e-12)
    assert np.allclose(got.weighted_accel, ref.weighted_accel, rtol=1e-12, atol=1e-12)
    assert np.allclose(got.stroke_ratios, ref.stroke_ratios, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("actuator", ["hydraulic", "lag", "ideal"])
@pytest.mark.parametrize("placement", ["secondary", "both"])
def test_compiled_nonlinear_step_equals_the_numpy_scheme(rng, actuator, placement):
    """The compiled RK4 step against the NumPy reference, with hydraulics, stops in
    contact, saturated pressures and the weighting filter."""
    integ, z, w, cmd = nonlinear_case(rng, actuator, placement)
    levels = rng.normal(scale=0.01, size=(z.shape[0], integ.n_levels))
    for stops in (False, True):
        ref = integ._run(z, w, cmd, integ._regular_pieces(levels), stops, record_strokes=True)
        assert_same_step(integ._run_compiled(z, w, cmd, levels, stops), ref)
    assert (np.abs(ref.stroke_ratios) > 1).any()  # the stops were in play


@pytest.mark.parametrize("actuator", ["hydraulic", "ideal"])
def test_compiled_split_substeps_equal_the_numpy_scheme(rng, actuator):
    """Sub-steps split into pieces of per-system lengths (some zero), as a track step
    makes them: the compiled step against the NumPy reference."""
    integ, z, w, cmd = nonlinear_case(rng, actuator, "both")
    rows, substeps, n_pieces = z.shape[0], integ.substeps, 3
    cuts = np.sort(rng.uniform(0, integ.h, (rows, substeps, n_pieces - 1)), axis=2)
    cuts[rng.random(cuts.shape) < 0.3] = integ.h  # zero-length pieces at the end
    cuts = np.sort(cuts, axis=2)
    edges = np.concatenate(
        [np.zeros((rows, substeps, 1)), cuts, np.full((rows, substeps, 1), integ.h)], axis=2
    )
    lengths = np.diff(edges, axis=2)
    l0, lm, l1 = (rng.normal(scale=0.01, size=lengths.shape) for _ in range(3))
    listed = [
        [(lengths[:, j, p, None], l0[:, j, p], lm[:, j, p], l1[:, j, p]) for p in range(n_pieces)]
        for j in range(substeps)
    ]
    assert np.allclose(lengths.sum(axis=2), integ.h) and (lengths == 0).any()
    for stops in (False, True):
        ref = integ._run(z, w, cmd, listed, stops, record_strokes=True)
        got = integ._run_compiled_pieces(z, w, cmd, (lengths, l0, lm, l1), stops)
        assert_same_step(got, ref)


def servo_ride(seconds, seeds, rng_seed, **kw):
    """Two hydraulic envs driven by random commands, the second's valves shut: each env's
    servo energy over every step, from its recorded states and commands, with the states
    ``(steps + 1, n)`` and the env. Returns ``[(states, (end, work, drawn)), ...], envs``."""
    from rail_env.envs import QuarterBogieVectorEnv

    envs = QuarterBogieVectorEnv(num_envs=2, episode_seconds=seconds, actuator="hydraulic", **kw)
    envs.reset(seed=seeds)
    steps, m = envs.config.max_steps, envs.sim.n_commands
    commands = np.random.default_rng(rng_seed).uniform(-1, 1, (steps, 2, m)).astype(np.float32)
    commands[:, 1] = 0.0  # the second env's valves stay shut
    states, held = [envs.sim.state.copy()], []
    for command in commands:
        envs.step(command)
        states.append(envs.sim.state.copy())
        held.append(envs.sim.command.copy())
    rides = []
    for i in range(2):
        z, cmd = np.array([s[i] for s in states]), np.array([c[i] for c in held])
        t0 = np.arange(steps) * envs.config.dt
        rides.append((z, envs.sim.integrators[i].servo_energy(z[:-1], cmd, t0, envs.sim.tracks[i])))
    return rides, envs


@pytest.mark.parametrize(
    "track",
    [{"track": "random"}, {"track": "step", "step_time": 0.0123, "randomize_params": True}],
)
def test_the_servo_s_energy_is_integrated_on_the_env_s_own_ride(track):
    """Integrated again step by step from the recorded states, the ride is the env's own
    (the track fed as its samples, as the env feeds them; a sub-step cut where the
    track's step falls; each env's own bogie): each step ends where the env's did, to
    rounding, and with the valve shut nothing is drawn."""
    rides, _ = servo_ride(0.5, [5, 6], 2, placement="secondary", **track)
    for i, (z, (end, _, drawn)) in enumerate(rides):
        size = np.maximum(np.abs(z).max(axis=0), 1e-300)  # each state's largest value
        assert np.abs(end - z[1:]).max(axis=0) / size == pytest.approx(0, abs=1e-12)  # 1e-14
        # shut, nothing; open, something, but nothing where the load pressure has used up
        # the supply's head (the orifice's root at zero)
        assert (drawn == 0).all() if i == 1 else (drawn >= 0).all() and (drawn > 0).mean() > 0.8


def test_servo_energy_needs_a_servo_and_its_states():
    """The ideal bogie has no valve, and the servo's states are 8 a row: clear errors,
    not zeros or a read past the array's end."""
    track = StepTrack(0.01, 0.0)
    integ = RK4Integrator(SuspensionSystem(actuator="ideal"), dt=0.01)
    with pytest.raises(ValueError, match="hydraulic actuators; this system has none"):
        integ.servo_energy(np.zeros((1, 6)), np.zeros((1, 1)), 0.0, track)
    integ = RK4Integrator(SuspensionSystem(actuator="hydraulic"), dt=0.01)
    with pytest.raises(ValueError, match=r"states \(N, 8\) and commands \(N, 1\).*"
                       r"secondary_load_pressure\), got \(1, 6\) and \(1, 1\)"):  # fmt: skip
        integ.servo_energy(np.zeros((1, 6)), np.zeros((1, 1)), 0.0, track)
    with pytest.raises(ValueError, match=r"got \(2, 8\) and \(1, 1\)"):
        integ.servo_energy(np.zeros((2, 8)), np.zeros((1, 1)), 0.0, track)


def test_servo_energy_takes_one_track_per_row():
    """A track per row (two rows' steps crossing the track's step, two not) gives what
    one track for all gives: the rows' samples are each row's own."""
    integ = RK4Integrator(SuspensionSystem(actuator="hydraulic", placement="both"), dt=0.01)
    rng = np.random.default_rng(0)
    z = rng.normal(size=(4, 10)) * np.array([1e-3] * 3 + [1e-2] * 3 + [1e-4, 1e6] * 2)
    cmd, t0 = rng.uniform(-1, 1, (4, 2)), np.array([0.0, 0.02, 0.03, 0.015])
    track = StepTrack(0.01, 0.0234)  # inside the second and fourth rows' steps
    shared = integ.servo_energy(z, cmd, t0, track)
    own = integ.servo_energy(z, cmd, t0, [track, StepTrack(0.01, 0.0234), track, track])
    for a, b in zip(shared, own, strict=True):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(
        shared[0][1], integ.servo_energy(z, cmd, t0, StepTrack(0.01, 1.0))[0][1]
    )


def test_the_servo_s_supply_pays_for_its_work_and_its_oil_s_stored_energy():
    """Energy balance of the servo, from its equations: P_s |Q| = F v + (beta / alpha)
    P_L² + d/dt (P_L² / (2 alpha)) + the valve's throttling, (P_s - sgn(Q) P_L) |Q| >= 0.
    So each step's draw covers its work on the bogie and the rise of the energy its oil
    stores, ``P_L² / (2 alpha)``, computed here from the recorded pressures: open valves
    have throttled and leaked 0.08 J a step at least; a shut one draws nothing, and its
    oil gives back no more than it stored (its leakage takes the rest, 3 J over 2 s;
    the margin there is 1e-5 J a step, so a work 3 % off fails it, as a draw 10 % low
    fails the open valves')."""
    from rail_env.actuators import HydraulicActuator

    rides, envs = servo_ride(2.0, [3, 4], 0, placement="both", track="random")
    system = envs.sim.systems[0]
    servos = [
        (act, sl)
        for act, sl in zip(system.actuators, system.actuator_slices, strict=True)
        if isinstance(act, HydraulicActuator)
    ]
    for i, (z, (_, work, drawn)) in enumerate(rides):
        for k, (act, sl) in enumerate(servos):
            stored = np.diff(z[:, sl.start + 1] ** 2 / (2 * act.alpha))  # J, per step
            losses = drawn[:, k] - work[:, k] - stored  # throttling and leakage
            assert losses.min() >= -1e-6 * np.abs(work[:, k]).max()
            if i == 0:
                assert losses.min() > 0.01  # the valve throttles whenever it passes oil
            else:
                assert (drawn[:, k] == 0).all() and work[:, k].sum() < 0
