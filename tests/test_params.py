import dataclasses
import math
import re

import pytest

from rail_env.params import BogieParams, SuspensionLimits


def test_defaults_are_table_one():
    p = BogieParams()
    assert (p.coach_mass, p.frame_mass, p.wheelset_mass) == (8000.0, 653.75, 1500.0)
    assert (p.secondary_stiffness, p.secondary_damping) == (5.8e6, 120e3)
    assert (p.primary_stiffness, p.primary_damping, p.contact_stiffness) == (7e6, 40e3, 100e6)


def test_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        BogieParams().coach_mass = 1.0  # type: ignore[misc]


@pytest.mark.parametrize(
    "field",
    [
        "coach_mass",
        "frame_mass",
        "wheelset_mass",
        "secondary_stiffness",
        "primary_stiffness",
        "contact_stiffness",
    ],
)
@pytest.mark.parametrize("value", [0.0, -1.0])
def test_non_positive_mass_or_stiffness_names_field(field, value):
    with pytest.raises(ValueError, match=rf"{field} must be > 0 .*got {value}"):
        BogieParams(**{field: value})


@pytest.mark.parametrize("field", ["secondary_damping", "primary_damping"])
def test_negative_damping_rejected_zero_allowed(field):
    with pytest.raises(ValueError, match=rf"{field} must be >= 0"):
        BogieParams(**{field: -5.0})
    assert getattr(BogieParams(**{field: 0.0}), field) == 0.0


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_rejected(value):
    with pytest.raises(ValueError, match="coach_mass must be finite"):
        BogieParams(coach_mass=value)


def test_non_number_rejected():
    with pytest.raises(TypeError, match="frame_mass must be a real number"):
        BogieParams(frame_mass="653")  # type: ignore[arg-type]


def test_numpy_numbers_are_taken_as_python_numbers():
    """A mass from a NumPy array (np.float32) was a TypeError "must be a real number"."""
    import numpy as np

    p = BogieParams(coach_mass=np.float32(9000.0), primary_damping=np.int64(40000))
    assert p == BogieParams(coach_mass=9000.0, primary_damping=40000)
    assert type(p.coach_mass) is float and type(p.primary_damping) is int
    assert SuspensionLimits(secondary_clearance=np.float64(0.05)).secondary_clearance == 0.05
    with pytest.raises(TypeError, match="must be a real number, got True"):
        BogieParams(coach_mass=np.bool_(True))
    # the env's other settings, built directly (the env's arguments convert them too)
    from rail_env.envs.core import EnvConfig
    from rail_env.reward import RewardWeights
    from rail_env.scenarios import TrackOptions

    assert TrackOptions(speed=np.int64(25)) == TrackOptions(speed=25)
    assert type(RewardWeights(effort=np.float32(0.5)).effort) is float
    assert EnvConfig(dt=np.float32(0.005)).dt == float(np.float32(0.005))


def test_replace_validates():
    assert BogieParams().replace(coach_mass=10000.0).coach_mass == 10000.0
    with pytest.raises(ValueError, match="coach_mass"):
        BogieParams().replace(coach_mass=-1.0)


def test_limits_defaults_plausible_and_validated():
    lim = SuspensionLimits()
    p = BogieParams()
    # clearance exceeds the static deflection of each suspension
    assert lim.secondary_clearance > p.coach_mass * 9.81 / p.secondary_stiffness
    assert lim.primary_clearance > (p.coach_mass + p.frame_mass) * 9.81 / p.primary_stiffness
    assert lim.force_max("both") == (lim.secondary_force_max, lim.primary_force_max)
    with pytest.raises(ValueError, match="secondary_clearance must be > 0"):
        SuspensionLimits(secondary_clearance=0.0)
    with pytest.raises(ValueError, match="unknown placement 'roof'"):
        lim.force_max("roof")


def test_static_deflections_are_the_weight_each_spring_carries_over_its_stiffness():
    """Table I: the coach's 8000 kg on 5.8 MN/m (13.5 mm, as SuspensionLimits' docstring
    says), coach and frame on the primary's 7 MN/m, all three on the 100 MN/m contact."""
    g = 9.81
    deflections = BogieParams(coach_mass=12000.0).static_deflections
    assert deflections == pytest.approx(
        {
            "secondary": 12000.0 * g / 5.8e6,
            "primary": (12000.0 + 653.75) * g / 7.0e6,
            "contact": (12000.0 + 653.75 + 1500.0) * g / 1e8,
        },
        rel=1e-12,
    )
    assert BogieParams().static_deflections["secondary"] == pytest.approx(0.0135, abs=5e-5)


@pytest.mark.parametrize(
    ("changes", "said"),
    [
        ({"coach_mass": 8.0}, "coach_mass 8 kg: masses are in kg, and 8 t would be 8000"),
        ({"wheelset_mass": 1.5}, "wheelset_mass 1.5 kg"),
        (  # grams: the springs' sag (20 m) followed from the mass, which is named instead
            {"coach_mass": 8e6},
            "coach_mass 8e+06 kg, over 1e+06 kg (Table I's is 8000): masses are in kg, and "
            "8e+06 g would be 8000",
        ),
        ({"frame_mass": 653_750.0}, "frame_mass 653750 kg, over 100000 kg"),
        (
            {"secondary_stiffness": 5.8},  # MN/m meant
            "secondary_stiffness 5.8 N/m sags 1.35e+04 m under the weight it carries",
        ),
        ({"primary_stiffness": 7000.0}, "primary_stiffness 7000 N/m sags 12.1 m"),  # kN/m
        (  # kN s/m: Table I's 120 kN s/m damps the coach at 0.28 of critical
            {"secondary_damping": 120.0},
            "secondary_damping 120 N s/m damps its spring at a ratio of 0.00028",
        ),
    ],
)
def test_a_value_in_another_unit_is_said(changes, said):
    """A mass in tonnes or a stiffness in kN/m or MN/m, given in SI's units, ran a bogie
    of kilogram masses or springs sagging kilometres, silently (or stopped on a count of
    RK4 sub-steps): now a UnitWarning says which. The sags are m g / k: the coach's
    8000 kg on 5.8 N/m sags 8000 x 9.81 / 5.8 = 13,531 m."""
    import re
    import warnings

    from rail_env.user_warnings import UnitWarning

    with pytest.warns(UnitWarning, match=re.escape(said)) as caught:
        BogieParams(**changes)
    if "over" in said:  # not also "stiffnesses are in N/m" for the springs the mass sags
        assert len(caught) == 1, [str(w.message) for w in caught]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        BogieParams()  # Table I: sags of 13.5, 12.1 and 1.0 mm
        BogieParams(coach_mass=20_000.0, secondary_stiffness=0.6e6)  # laden, on soft springs
        BogieParams(coach_mass=60_000.0, secondary_stiffness=2e7)  # a heavy freight share
        BogieParams(secondary_damping=0.0, primary_damping=0.0)  # undamped, as meant
        BogieParams(primary_stiffness=1e13)  # a rigid primary: a small ratio, not a unit


@pytest.mark.parametrize(
    ("changes", "said"),
    [
        ({"secondary_clearance": 40.0}, "secondary_clearance 40 m: clearances are in m"),
        ({"primary_force_max": 12.0}, "primary_force_max 12 N: forces are in N, and 12 kN"),
    ],
)
def test_a_limit_in_another_unit_is_said(changes, said):
    """A clearance of 40 (mm) ran bump stops 40 m away, a force limit of 12 (kN) an
    actuator of 12 N, silently; the defaults are not warned."""
    import re
    import warnings

    from rail_env.params import SuspensionLimits
    from rail_env.user_warnings import UnitWarning

    with pytest.warns(UnitWarning, match=re.escape(said)):
        SuspensionLimits(**changes)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        SuspensionLimits()
        SuspensionLimits(secondary_clearance=0.1, secondary_force_max=2000.0)


# The paper's Table I by its symbols (REFERENCE.md §1), typed here, not read from the code.
PAPER_TABLE = {
    "m1": 8000.0,
    "m2": 653.75,
    "m3": 1500.0,
    "k1": 5.8e6,
    "c1": 120e3,
    "k2": 7e6,
    "c2": 40e3,
    "k3": 100e6,
}


@pytest.mark.parametrize("symbol", PAPER_TABLE)
def test_a_paper_symbol_given_for_a_field_names_the_field(symbol):
    """``params={"m1": 9000}`` (the paper's name) was told only the valid field names;
    now the field it means, whose default is the paper's value for that symbol."""
    for given in (symbol, symbol.upper()):
        with pytest.raises(ValueError, match=rf"'{given}' is the paper's {symbol}: (\w+)\)") as e:
            BogieParams.from_assignments([f"{given}=1"])
        field = re.search(r"is the paper's \w+: (\w+)\)", str(e.value))[1]
        assert getattr(BogieParams(), field) == PAPER_TABLE[symbol]
    with pytest.raises(ValueError, match=r"\('m1' is the paper's m1: coach_mass\) \('coach_mas"):
        BogieParams.from_assignments(["m1=9000", "coach_mas=9000"])
