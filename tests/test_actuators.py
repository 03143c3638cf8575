import math

import numpy as np
import pytest
from conftest import Servo, assert_within, bogie_rates, open_loop_ride, solved_ride

from rail_env.actuators import HydraulicActuator, IdealActuator, LagActuator, make_actuator
from rail_env.integrator import RK4Integrator
from rail_env.system import SuspensionSystem


def run(system, cmd, seconds, dt=0.001, track=None, rng=None):
    integ = RK4Integrator(system, dt=dt)
    z = system.initial_state()
    forces, states = [], []
    for k in range(round(seconds / dt)):
        u = cmd(k) if callable(cmd) else np.full((1, system.n_commands), cmd)
        levels = (
            np.zeros((1, integ.n_levels))
            if track is None
            else track(k * dt + integ.stage_offsets)[None]
        )
        z = integ.step(z, u, levels).state
        forces.append(system.forces(z, u)[0])
        states.append(z[0].copy())
    return np.array(forces), np.array(states)


def test_ideal_saturates():
    act = IdealActuator("secondary", force_max=12e3)
    np.testing.assert_allclose(
        act.force(np.zeros((5, 0)), np.array([-3.0, -1.0, 0.25, 1.0, 7.0])),
        [-12e3, -12e3, 3e3, 12e3, 12e3],
    )


def test_ideal_zero_command_is_passive():
    system = SuspensionSystem(actuator="ideal")
    np.testing.assert_array_equal(system.state_matrix, system.model.state_matrix)


def test_lag_reaches_63_percent_in_one_time_constant():
    tau = 1.0 / 60.0
    system = SuspensionSystem(actuator="lag", actuator_options={"time_constant": tau})
    dt = tau / 20
    forces, _ = run(system, 1.0, seconds=tau, dt=dt)
    assert forces[-1, 0] / 12e3 == pytest.approx(1.0 - math.exp(-1.0), rel=1e-6)


def test_hydraulic_force_bounded_by_supply(rng):
    system = SuspensionSystem(placement="both", actuator="hydraulic")
    act = system.actuators[0]
    bound = act.supply_pressure * act.area
    assert bound == pytest.approx(12e3)
    cmds = rng.choice([-1.0, 1.0], size=(400, 1, 2))
    forces, _ = run(
        system, lambda k: cmds[k], seconds=0.4, track=lambda t: 0.02 * np.sign(np.sin(40 * t))
    )
    assert np.all(np.abs(forces) <= bound * (1 + 1e-12))
    assert np.max(np.abs(forces)) > 0.9 * bound  # it does reach the supply limit


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_hydraulic_valve_step_sign_and_initial_pressure_rise(sign):
    system = SuspensionSystem(actuator="hydraulic")
    act = system.actuators[0]
    dt = 1e-4
    forces, states = run(system, sign, seconds=0.003, dt=dt)
    assert np.all(sign * forces[5:, 0] > 0)
    # Before the masses move, P_L' = gamma x_v sqrt(P_s) with x_v = x_max (1 - e^{-t/tau}):
    # P_L(t) = gamma sqrt(P_s) x_max (t - tau (1 - e^{-t/tau})).
    t = 0.001
    tau = act.spool_time_constant
    expected = (
        act.flow_gain_gamma
        * math.sqrt(act.supply_pressure)
        * act.spool_max
        * (t - tau * (1 - math.exp(-t / tau)))
    )
    assert sign * states[round(t / dt) - 1, 7] == pytest.approx(expected, rel=0.02)
    # The force lifts the coach (positive command pushes coach and frame apart).
    _, long_states = run(system, sign, seconds=0.2, dt=0.001)
    assert sign * long_states[-1, 0] > 0


def test_hydraulic_scaling_documented_values():
    act = HydraulicActuator("secondary", force_max=12e3)
    assert act.scale == pytest.approx(12e3 / (10.3425e6 * 3.35e-4))
    assert act.alpha * act.scale == pytest.approx(4.515e13)
    # no-load velocity at full spool opening and zero load pressure
    v = (
        act.flow_gain_gamma
        * act.spool_max
        * math.sqrt(act.supply_pressure)
        / (act.alpha * act.area)
    )
    assert v == pytest.approx(act.no_load_velocity)


def test_bad_actuator_inputs():
    with pytest.raises(
        ValueError, match=r"unknown actuator 'pneumatic'.*'ideal', 'lag', 'hydraulic'"
    ):
        make_actuator("pneumatic", "secondary", 1e3)
    with pytest.raises(ValueError, match="force_max must be"):
        IdealActuator("secondary", force_max=-1.0)
    with pytest.raises(ValueError, match="time_constant must be"):
        LagActuator("secondary", 1e3, time_constant=0.0)
    with pytest.raises(ValueError, match="acts across one suspension"):
        IdealActuator("both", 1e3)
    with pytest.raises(
        ValueError,
        match=r"\['spool_lag'\] for the 'hydraulic' actuator.*"
        r"'supply_pressure', 'spool_time_constant'",
    ):
        make_actuator("hydraulic", "secondary", 1e3, spool_lag=0.01)
    with pytest.raises(TypeError, match="actuator_options must be a mapping"):
        SuspensionSystem(actuator="lag", actuator_options=[("time_constant", 0.01)])
    with pytest.raises(ValueError, match="unknown placement"):
        SuspensionSystem(placement="roof")


def test_an_actuator_value_in_another_unit_is_said():
    """A lag of 16.7 (ms) ran a 16.7-s actuator, and a supply pressure of 103 (bar) a
    103-Pa servo (refused then on its RK4 sub-steps, with no word of the unit): a
    UnitWarning says which. The defaults are not warned."""
    import re
    import warnings

    from rail_env.actuators import HydraulicActuator, LagActuator
    from rail_env.user_warnings import UnitWarning

    with pytest.warns(UnitWarning, match=re.escape("time_constant 16.7 s: it is in s")):
        LagActuator("secondary", force_max=12e3, time_constant=16.7)
    with pytest.warns(UnitWarning, match=re.escape("supply_pressure 103 Pa: pressures are in")):
        HydraulicActuator("secondary", force_max=12e3, supply_pressure=103.0)
    with pytest.warns(UnitWarning, match="spool_time_constant 30 s"):
        HydraulicActuator("secondary", force_max=12e3, spool_time_constant=30.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        LagActuator("secondary", force_max=12e3)
        HydraulicActuator("primary", force_max=12e3)


@pytest.mark.parametrize("own", [False, True])
@pytest.mark.parametrize("actuator", ["ideal", "lag"])
def test_ideal_and_lag_bogies_match_an_independent_solution_of_their_equations(actuator, own):
    """Both actuators commanded open-loop over a track step against SciPy on equations
    (1)-(3) and REFERENCE §4 (F = F_max u held over the control step; F' = (F_max u -
    F) / tau, tau = 1/60 s): the env's RK4 came within 8e-7 of each state's range
    (tested to 3e-6), the lag's force within 2e-10. ``own``: force limits, a time
    constant and a control period (20 ms) of the user's, which the env must use."""
    f_max, tau = (np.array([8e3, 15e3]), 0.03) if own else (np.full(2, 12e3), 1 / 60)
    env_kwargs, dt = {}, 0.02 if own else 0.01
    if own:
        env_kwargs["limits"] = {"secondary_force_max": f_max[0], "primary_force_max": f_max[1]}
        if actuator == "lag":
            env_kwargs["actuator_options"] = {"time_constant": tau}
    commands = np.random.default_rng(8).uniform(-1, 1, (60, 2)).astype(np.float32)
    amplitude, step_time = 0.002, 0.0123

    def rates(t, y, command, level):
        if actuator == "ideal":
            return bogie_rates(y, *(f_max * command), level)
        forces = y[6:]
        return [*bogie_rates(y[:6], *forces, level), *((f_max * command - forces) / tau)]

    n_states = 6 if actuator == "ideal" else 8
    atol = [1e-13] * 3 + [1e-11] * 3 + [1e-6] * (n_states - 6)
    expected = solved_ride(rates, n_states, commands, amplitude, step_time, atol, dt)
    state, force = open_loop_ride(actuator, commands, amplitude, step_time, dt, **env_kwargs)
    assert_within(state, expected[:, :6], 3e-6)
    if actuator == "ideal":
        np.testing.assert_array_equal(force, f_max * commands.astype(float))
    else:
        assert_within(force, expected[:, 6:], 1e-8)
        assert np.all(np.abs(expected[:, 6:]).max(axis=0) > 0.25 * f_max)  # the lag in play


@pytest.mark.parametrize("own", [False, True])
def test_hydraulic_bogie_matches_an_independent_solution_of_its_equations(own):
    """Both servos driven open-loop over a track step, in the nonlinear range (load
    pressures to 0.9 of the supply), against SciPy's DOP853 at 1e-12 on equations
    (1)-(3) and REFERENCE §4's servo written out here from Lin & Kanellakopoulos's car
    values scaled to 12 kN (piston area and oil volume ×s, s = F_max / (P_s A_car)).
    The env's RK4 came within 2e-6 of each state's range (tested to 2e-5); 5 % on the
    leakage beta alone moves the solution by 8e-4, a flipped sign under the orifice's
    root by 0.4. ``own``: a supply pressure, spool lag, valve speed and force limit of
    the user's, which the env must use (and scale with)."""
    servo, env_kwargs = Servo(), {}
    if own:
        servo = Servo(ps=14e6, tau=0.02, no_load_velocity=0.25, f_max=15e3)
        env_kwargs["actuator_options"] = {
            "supply_pressure": servo.ps, "spool_time_constant": servo.tau,
            "no_load_velocity": servo.no_load_velocity,
        }  # fmt: skip
        env_kwargs["limits"] = {"secondary_force_max": 15e3, "primary_force_max": 15e3}
    area, f_max = servo.area, servo.f_max
    amplitude, step_time = 3e-4, 0.0123

    def rates(t, y, command, level):
        v1, v2, v3, spool_s, p_s, spool_p, p_p = y[3:]
        return [*bogie_rates(y[:6], area * p_s, area * p_p, level),
                *servo.rates(spool_s, p_s, command[0], v1 - v2),
                *servo.rates(spool_p, p_p, command[1], v2 - v3)]  # fmt: skip

    commands = np.random.default_rng(7).uniform(-0.4, 0.4, (60, 2)).astype(np.float32)
    atol = [1e-13] * 3 + [1e-11] * 3 + [1e-16, 1e-4] * 2
    expected = solved_ride(rates, 10, commands, amplitude, step_time, atol)
    expected_force = area * expected[:, [7, 9]]
    assert 0.7 < np.abs(expected_force).max() / f_max < 1  # the root's load term in play
    state, force = open_loop_ride("hydraulic", commands, amplitude, step_time, **env_kwargs)
    assert_within(state, expected[:, :6], 2e-5)
    assert_within(force, expected_force, 2e-5)
