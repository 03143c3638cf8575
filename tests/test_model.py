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
