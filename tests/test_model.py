import numpy as np
import pytest
from conftest import C1, C2, K1, K2, K3, M1, M2, M3, reference_matrices

from rail_env.model import (
    QuarterBogieModel,
    force_distribution,
    n_actuators,
    paper_printed_a,
)
from rail_env.params import BogieParams


def test_state_matrix_matches_equations_term_by_term():
    a_ref, b_ref = reference_matrices()
    model = QuarterBogieModel()
    np.testing.assert_allclose(model.state_matrix, a_ref, rtol=1e-14, atol=0)
    np.testing.assert_allclose(model.track_matrix, b_ref, rtol=1e-14, atol=0)


def test_accelerations_match_equations(rng):
    model = QuarterBogieModel()
    for _ in range(20):
        x = rng.normal(size=6) * [1e-2, 1e-2, 1e-2, 0.1, 0.1, 0.1]
        t = rng.normal() * 1e-2
        u1, u2, u3, v1, v2, v3 = x
        expected = [
            (-C1 * (v1 - v2) - K1 * (u1 - u2)) / M1,
            (-C1 * (v2 - v1) - C2 * (v2 - v3) - K1 * (u2 - u1) - K2 * (u2 - u3)) / M2,
            (-C2 * (v3 - v2) - K2 * (u3 - u2) - K3 * (u3 - t)) / M3,
        ]
        got = model.accelerations(x, np.zeros(1), t, "secondary")
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)


def test_paper_printed_a_is_wrong_in_the_frame_damping():
    p = BogieParams()
    printed, built = paper_printed_a(p), QuarterBogieModel(p).state_matrix
    diff = np.argwhere(~np.isclose(printed, built, rtol=1e-12, atol=0))
    assert diff.tolist() == [[4, 4]]  # only the (5,5) entry of the paper, 1-based
    assert printed[4, 4] == pytest.approx(-(C1 + C2) / M1)
    assert built[4, 4] == pytest.approx(-(C1 + C2) / M2)

    # With the typo the coach mode's damping ratio drops from 0.127 to about 0.02.
    def coach_damping_ratio(a):
        lam = np.linalg.eigvals(a)
        lam = lam[np.argmin(np.abs(np.abs(lam.imag) - 19.5))]
        return -lam.real / abs(lam)

    assert coach_damping_ratio(built) == pytest.approx(0.127, abs=0.002)
    assert coach_damping_ratio(printed) < 0.03


def test_modes_match_reference():
    lam = np.linalg.eigvals(QuarterBogieModel().state_matrix)
    lam = sorted(lam[lam.imag > 0], key=lambda z: abs(z))
    expected = [-2.488 + 19.493j, -126.32 + 57.63j, -14.39 + 263.26j]
    for got, want in zip(lam, expected, strict=True):
        assert abs(got - want) < 0.02 * abs(want)
    assert np.max(np.abs(np.linalg.eigvals(QuarterBogieModel().state_matrix))) == pytest.approx(
        263.7, abs=0.1
    )


def test_dc_gain_is_one():
    model = QuarterBogieModel()
    x_ss = -np.linalg.solve(model.state_matrix, model.track_matrix)
    np.testing.assert_allclose(x_ss[:3], 1.0, rtol=1e-12)


@pytest.mark.parametrize(
    ("placement", "columns"),
    [
        ("secondary", [[1, -1, 0]]),
        ("primary", [[0, 1, -1]]),
        ("both", [[1, -1, 0], [0, 1, -1]]),
    ],
)
def test_force_placement(placement, columns):
    np.testing.assert_array_equal(force_distribution(placement), np.array(columns, float).T)
    model = QuarterBogieModel()
    f = np.full(n_actuators(placement), 1000.0)
    acc = model.accelerations(np.zeros(6), f, 0.0, placement)
    masses = np.array([M1, M2, M3])
    # internal forces: momentum balance sums to zero
    assert np.sum(masses * acc) == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(
        masses * acc, np.array(columns, float).sum(axis=0) * 1000.0, atol=1e-9
    )


@pytest.mark.parametrize(
    ("actuator", "track"),
    [
        ("ideal", {"track": "random"}),
        ("hydraulic", {"track": "random"}),
        # 0.1 m up over 3 m: the strokes reach the bump stops
        ("ideal", {"track": "bump", "bump_height": 0.1, "bump_length": 3.0, "speed": 30.0}),
    ],
    ids=["ideal", "hydraulic", "on-the-stops"],
)
def test_the_wheel_rail_force_is_the_only_external_force_on_a_ride(actuator, track):
    """Actuators and bump stops push between the masses, so along any ride the masses'
    momentum changes only by the contact force k3 (t - u3): at each step sum of m u'' is
    that force, and the momentum's change is its impulse (trapezoidal at 1-ms steps)."""
    import gymnasium as gym

    import rail_env  # noqa: F401

    dt = 0.001
    env = gym.make(
        "QuarterBogie-v0", placement="both", actuator=actuator, dt=dt, episode_seconds=1.0,
        **track,
    )  # fmt: skip
    _, start = env.reset(seed=3)
    env.action_space.seed(3)
    model = QuarterBogieModel()
    masses = np.array([M1, M2, M3])
    momentum, force = [masses @ start["state"][3:]], [0.0]  # at rest in equilibrium
    on_stops = 0
    for _ in range(1000):
        _, _, _, _, info = env.step(env.action_space.sample())
        momentum.append(masses @ info["state"][3:])
        force.append(model.wheel_rail_force(info["state"], info["track"]))
        assert np.sum(masses * info["accel"]) == pytest.approx(force[-1], rel=1e-9, abs=1e-6)
        on_stops += info["reward_terms"]["bump_stop"] > 0
    change = np.array(momentum) - momentum[0]
    impulse = np.r_[0.0, np.cumsum(0.5 * dt * (np.add(force[1:], force[:-1])))]
    # measured: 0.06-0.24 % off with the trapezoid's error; a stop force 10 % weaker on
    # one side than the other is 13 % off
    np.testing.assert_allclose(change, impulse, atol=0.01 * np.abs(change).max())
    assert np.abs(change).max() > 100.0  # N s: the track moves the bogie
    assert (on_stops > 0) == (track["track"] == "bump")


def test_bad_inputs():
    model = QuarterBogieModel()
    with pytest.raises(ValueError, match=r"unknown placement 'roof'.*secondary"):
        model.force_matrix("roof")
    with pytest.raises(ValueError, match="takes 2 force"):
        model.accelerations(np.zeros(6), np.zeros(1), 0.0, "both")
    with pytest.raises(ValueError, match="6 components"):
        model.accelerations(np.zeros(5), np.zeros(1), 0.0, "secondary")
    # a mapping or a name for the parameters: AttributeErrors far from the call, before
    with pytest.raises(TypeError, match=r"params must be a BogieParams \(BogieParams.from_dict"):
        QuarterBogieModel({"coach_mass": 1e4})
    from rail_env.system import SuspensionSystem

    with pytest.raises(TypeError, match="params must be a BogieParams, got str"):
        SuspensionSystem(params="paper")
    with pytest.raises(TypeError, match="limits must be a SuspensionLimits, got dict"):
        SuspensionSystem(limits={"secondary_clearance": 0.04})
    with pytest.raises(ValueError, match="bump_stops must be True or False"):
        SuspensionSystem(bump_stops="yes")  # was taken as True


def test_modes_are_reference_s_table():
    """REFERENCE §1's modes: its "damped frequency" column is |lambda| / 2 pi (3.13 Hz for
    -2.488 ± 19.493j), its "undamped" one the frequencies without the dampers."""
    modes = QuarterBogieModel().modes()
    assert [m.name for m in modes] == [
        "coach bounce",
        "frame bounce",
        "wheelset on the contact spring",
    ]
    table = [(3.13, 0.127, -2.488 + 19.493j), (22.10, 0.910, -126.32 + 57.63j)]
    table.append((41.96, 0.055, -14.39 + 263.26j))
    for mode, (frequency, ratio, eigenvalue) in zip(modes, table, strict=True):
        assert mode.natural_frequency == pytest.approx(frequency, abs=0.005)
        assert mode.damping_ratio == pytest.approx(ratio, abs=0.0005)
        assert abs(mode.eigenvalue - eigenvalue) < 0.006
        assert mode.damped_frequency == pytest.approx(eigenvalue.imag / (2 * np.pi), rel=1e-3)
        assert sum(mode.energy_shares) == pytest.approx(1.0, abs=1e-12)
        assert max(mode.energy_shares) > 0.9  # each mode is one mass's, here
    undamped = QuarterBogieModel().undamped_frequencies()
    np.testing.assert_allclose(undamped, [3.09, 21.9, 42.8], atol=0.05)


@pytest.mark.parametrize(
    "changes",
    [{}, {"coach_mass": 12000.0}, {"secondary_damping": 600e3}, {"primary_damping": 5e3}],
)
def test_modes_agree_with_python_control_s_damp(changes):
    """python-control's damp() gives each eigenvalue's |lambda| and -Re / |lambda|; a
    damper heavy enough splits a mode into two real decays (damping ratio 1)."""
    import control

    model = QuarterBogieModel(BogieParams(**changes))
    a = model.state_matrix
    wn, zeta, poles = control.damp(control.ss(a, np.zeros((6, 1)), np.eye(6), 0), doprint=False)
    expected = sorted(
        (w / (2 * np.pi), z, p) for w, z, p in zip(wn, zeta, poles, strict=True) if p.imag >= 0
    )
    modes = model.modes()
    assert len(modes) == len(expected)
    for mode, (frequency, ratio, pole) in zip(modes, expected, strict=True):
        assert mode.natural_frequency == pytest.approx(frequency, rel=1e-9)
        assert mode.damping_ratio == pytest.approx(ratio, rel=1e-9)
        assert abs(mode.eigenvalue - pole) < 1e-9 * abs(pole)
        assert mode.name.endswith("(overdamped)") == (pole.imag == 0)
    if changes == {"secondary_damping": 600e3}:
        real = [m for m in modes if m.eigenvalue.imag == 0]
        assert len(real) == 2
        assert all(m.damped_frequency == 0 and m.damping_ratio == 1 for m in real)


def test_undamped_coach_frequency_on_rigid_primary_and_contact_is_sqrt_k1_over_m1():
    """With the primary spring and the contact rigid, the coach is a mass on k1 alone."""
    rigid = BogieParams(primary_stiffness=1e13, contact_stiffness=1e14)
    coach = QuarterBogieModel(rigid).undamped_frequencies()[0]
    assert coach == pytest.approx(np.sqrt(K1 / M1) / (2 * np.pi), rel=1e-6)
    mode = QuarterBogieModel(rigid).modes()[0]
    # and the damped coach mode is the 1-DOF one: zeta = c1 / (2 sqrt(k1 m1))
    assert mode.damping_ratio == pytest.approx(C1 / (2 * np.sqrt(K1 * M1)), rel=1e-5)
    assert mode.name == "coach bounce" and mode.energy_shares[0] > 0.999


def test_model_cli_prints_the_modes_and_refuses_bad_parameters(capsys):
    import json

    from rail_env.model import main

    modes = main([])
    out = capsys.readouterr().out
    assert "Table I" in out and "coach bounce" in out and "3.128" in out and "0.127" in out
    assert "without the dampers (C = 0): 3.091, 21.925, 42.790 Hz" in out
    assert "secondary 13.53 mm, primary 12.13 mm, contact 1.00 mm; wheel load 99.6 kN" in out
    assert "largest |lambda|: 263.7 1/s" in out and modes[0].name == "coach bounce"
    main(["--set", "coach_mass=12000", "--json"])
    record = json.loads(capsys.readouterr().out)
    assert record["params"]["coach_mass"] == 12000.0 and record["params"]["frame_mass"] == M2
    heavy = QuarterBogieModel(BogieParams(coach_mass=12000.0)).modes()[0]
    main(["--set", "secondary_damping=0", "--set", "primary_damping=0"])
    undamped = capsys.readouterr().out
    assert "-0.000" not in undamped and "0.000 +/- 19.424j" in undamped  # 3.091 Hz, as C = 0
    assert record["modes"][0]["natural_frequency_hz"] == heavy.natural_frequency
    for argv, message in (
        (["--set", "coach_mas=1"], "did you mean 'coach_mass'"),
        (["--set", "coach_mass=-1"], "coach_mass must be > 0 (kg)"),
        (["--set", "coach_mass"], "expected NAME=VALUE"),
        (["--set", "coach_mass=abc"], "'abc' is not a number"),
        (["--set", "coach_mass=1e-300"], "no modes to find"),  # beyond float64
    ):
        with pytest.raises(SystemExit) as stop:
            main(argv)
        assert stop.value.code == 2 and message in capsys.readouterr().err


@pytest.mark.parametrize("placement", [None, "secondary", "primary", "both"])
def test_state_space_is_the_frequency_response_of_equations_1_to_3(placement):
    """python-control's view of the bogie: at s = j w every input's response is
    (K - w² M + j w C)^-1 f (f: k3 on the wheel for the track, ±1 N across the
    actuator's masses), its accelerations -w² times that."""
    mass = np.diag([M1, M2, M3])
    stiffness = np.array([[K1, -K1, 0], [-K1, K1 + K2, -K2], [0, -K2, K2 + K3]])
    damping = np.array([[C1, -C1, 0], [-C1, C1 + C2, -C2], [0, -C2, C2]])
    loads = {"track_level": [0, 0, K3], "secondary_force": [1, -1, 0], "primary_force": [0, 1, -1]}
    inputs = {None: ["track_level"], "secondary": ["track_level", "secondary_force"]}
    inputs |= {"primary": ["track_level", "primary_force"]}
    inputs["both"] = ["track_level", "secondary_force", "primary_force"]
    bogie = QuarterBogieModel().state_space(placement)
    assert bogie.input_labels == inputs[placement]
    assert bogie.output_labels[:3] == [
        "coach_displacement",
        "frame_displacement",
        "wheel_displacement",
    ]
    for frequency in (0.5, 3.1, 8.0, 42.0):
        w = 2 * np.pi * frequency
        response = np.asarray(bogie(1j * w)).reshape(9, -1)
        for k, name in enumerate(inputs[placement]):
            u = np.linalg.solve(stiffness - w**2 * mass + 1j * w * damping, loads[name])
            expected = np.concatenate([u, 1j * w * u, -(w**2) * u])
            np.testing.assert_allclose(response[:, k], expected, rtol=1e-9, atol=1e-15)
