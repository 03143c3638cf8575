"""Physical parameters of the quarter ICF bogie and the limits of its suspension.

All values are SI. The defaults of :class:`BogieParams` are Table I of the paper
(quarter ICF bogie, Indian broad gauge); the defaults of :class:`SuspensionLimits`
are engineering choices, documented field by field.
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

T = TypeVar("T", bound="DataclassInstance")

GRAVITY = 9.81  # m/s²
# A spring sagging more than this, m, under the weight it carries is in kN/m or MN/m
# given as N/m, most likely: a coach's secondary springs sag tens of millimetres (the
# paper's 13 mm), soft ones 0.2-0.3 m.
LARGEST_STATIC_SAG = 1.0
# A damping ratio under this (of a damper's mass on its spring alone), of a damper
# under 1 kN s/m, is kN s/m given as N s/m, most likely: Table I's are 0.28
# (secondary) and 0.30 (primary), of 120 and 40 kN s/m.
SMALLEST_DAMPING_RATIO = 0.005
# A clearance above this, m, is mm given as m, and a force limit below this, N, kN
# given as N, most likely: bump-stop clearances are tens of millimetres (40 and 25 mm
# here), and an actuator under 100 N moves no coach.
LARGEST_CLEARANCE = 0.5
SMALLEST_FORCE_MAX = 100.0


def near_names(unknown: Iterable[str], valid: Iterable[str]) -> str:
    """`` ('placment': did you mean 'placement'?)`` for the unknown names a valid one is
    close to (difflib), for an error that lists many valid names; ``""`` for none.

    Examples
    --------
    >>> from rail_env.params import near_names
    >>> near_names(["learning_rat", "zzz"], ["learning_rate", "n_steps"])
    " ('learning_rat': did you mean 'learning_rate'?)"
    """
    valid = list(valid)
    guesses = [
        f"{name!r}: did you mean {near[0]!r}?"
        for name in unknown
        if (near := difflib.get_close_matches(name, valid, n=1))
    ]
    return f" ({', '.join(guesses)})" if guesses else ""


def _loose(name: str) -> str:
    return re.sub(r"[-_ ]", "", name.lower())


def loose_match(name: object, valid: Iterable[str]) -> str | None:
    """The one of ``valid`` that ``name`` spells another way (case, ``-``, ``_`` and
    spaces aside: ``"FRA-4"`` for ``"fra4"``, ``"wb"`` for ``"Wb"``), or None.

    Examples
    --------
    >>> from rail_env.params import loose_match
    >>> loose_match("German_High", ["fra4", "german-high"]), loose_match("x", ["fra4"])
    ('german-high', None)
    """
    if not isinstance(name, str):
        return None
    return next((v for v in valid if _loose(v) == _loose(name)), None)


def near_choice(name: object, valid: Iterable[str]) -> str:
    """`` (did you mean 'fra4'?)`` when ``name`` spells one of ``valid`` another way
    (:func:`loose_match`) or is close to one (difflib), for the error of an unknown
    choice; ``""`` otherwise.

    Examples
    --------
    >>> from rail_env.params import near_choice
    >>> near_choice("wk", ["Wk", "Wb", "Sperling"]), near_choice("secondry", ["secondary"])
    (" (did you mean 'Wk'?)", " (did you mean 'secondary'?)")
    """
    valid = list(valid)
    near = loose_match(name, valid)
    if near is None and isinstance(name, str):
        near = next(iter(difflib.get_close_matches(name, valid, n=1)), None)
    return f" (did you mean {near!r}?)" if near is not None else ""


def plain(value: Any) -> Any:
    """``value`` with NumPy's scalars made Python's ints, floats and bools, through
    dicts, lists and tuples; anything else as it is (a bool stays refused where a
    number is asked). The env's arguments go through it, so
    ``speed=np.int64(30)`` from ``np.arange`` is 30, and a ``float32`` control period
    does not make the simulation's arithmetic single precision.

    Examples
    --------
    >>> import numpy as np
    >>> from rail_env.params import plain
    >>> plain({"speed": np.int64(30), "weights": [np.float32(0.5)], "name": "fra4"})
    {'speed': 30, 'weights': [0.5], 'name': 'fra4'}
    """
    if isinstance(value, np.integer | np.floating | np.bool_):
        return value.item()
    if isinstance(value, Mapping):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, tuple) and hasattr(value, "_fields"):  # a named tuple
        return type(value)(*(plain(v) for v in value))
    if isinstance(value, list | tuple):
        return type(value)(plain(v) for v in value)
    return value


_CONTAINERS = (np.generic, dict, list, tuple)


def plain_fields(obj: DataclassInstance) -> None:
    """Set each field of the (frozen) dataclass ``obj`` to :func:`plain` of it: its
    ``__post_init__`` then checks Python numbers only."""
    for name, value in vars(obj).items():  # the fields' values (no slots here)
        if isinstance(value, _CONTAINERS):  # the rest stays as it is (checked fast: resets)
            object.__setattr__(obj, name, plain(value))


def is_number(value: object) -> bool:
    """A finite int or float, not a bool (``True`` would pass as 1): the check the
    numeric arguments of tracks, actuators, rewards, envs and controllers share.

    Examples
    --------
    >>> from rail_env.params import is_number
    >>> is_number(0.01), is_number(3), is_number(True), is_number(float("nan")), is_number("1")
    (True, True, False, False, False)
    """
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _check_fields(
    obj: DataclassInstance, positive: tuple[str, ...], non_negative: tuple[str, ...]
) -> None:
    plain_fields(obj)  # np.float32(8000.0): 8000.0
    for field in dataclasses.fields(obj):
        value = getattr(obj, field.name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise TypeError(
                f"{type(obj).__name__}.{field.name} must be a real number, got {value!r}"
            )
        if not math.isfinite(value):
            raise ValueError(f"{type(obj).__name__}.{field.name} must be finite, got {value!r}")
        if field.name in positive and value <= 0:
            raise ValueError(
                f"{type(obj).__name__}.{field.name} must be > 0 ({field.metadata['unit']}), "
                f"got {value!r}"
            )
        if field.name in non_negative and value < 0:
            raise ValueError(
                f"{type(obj).__name__}.{field.name} must be >= 0 ({field.metadata['unit']}), "
                f"got {value!r}"
            )


def _from_dict(cls: type[T], values: Mapping[str, float] | T) -> T:
    """``cls`` built from a mapping of some of its fields (as a YAML config gives them);
    an instance passes through. Unknown names raise ValueError naming the valid ones."""
    if isinstance(values, cls):
        return values
    if not isinstance(values, Mapping):
        raise TypeError(
            f"expected a {cls.__name__} or a mapping of its fields, got {type(values).__name__}"
        )
    fields = {f.name: f.metadata["unit"] for f in dataclasses.fields(cls)}
    unknown = sorted(str(k) for k in set(values) - set(fields))
    if unknown:
        valid = ", ".join(f"{name} ({unit})" for name, unit in fields.items())
        symbols = {
            f.metadata["symbol"].lower(): f.name
            for f in dataclasses.fields(cls)
            if f.metadata.get("symbol")
        }
        named = [
            f"{name!r} is the paper's {symbol}: {symbols[symbol]}"
            for name in unknown
            if (symbol := name.lower()) in symbols
        ]
        others = [name for name in unknown if name.lower() not in symbols]
        hint = (f" ({'; '.join(named)})" if named else "") + near_names(others, fields)
        raise ValueError(f"unknown {cls.__name__} field(s) {unknown}{hint}; valid fields: {valid}")
    return cls(**values)


def add_set_argument(parser: argparse.ArgumentParser) -> None:
    """A command line's ``--set NAME=VALUE`` (repeatable) for the bogie's parameters,
    read with :meth:`BogieParams.from_assignments`."""
    fields = ", ".join(f.name for f in dataclasses.fields(BogieParams))
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="a BogieParams field in SI units, e.g. coach_mass=12000 (kg) or "
        f"secondary_damping=60e3 (N s/m); repeatable (the rest: the paper's Table I). "
        f"Fields: {fields}",
    )


def params_of_set(parser: argparse.ArgumentParser, args: argparse.Namespace) -> BogieParams:
    """The bogie of :func:`add_set_argument`'s ``--set`` items; a usage error naming the
    item at fault."""
    try:
        return BogieParams.from_assignments(args.set)
    except (TypeError, ValueError) as exc:
        parser.error(f"--set: {exc}")


def _field(default: float, unit: str, symbol: str | None = None) -> Any:
    """A dataclass field (its annotation says float) of a unit and, if the paper names
    it, the paper's symbol (``m1``), which an unknown name is held against."""
    return dataclasses.field(default=default, metadata={"unit": unit, "symbol": symbol})


@dataclass(frozen=True)
class BogieParams:
    """Masses, springs and dampers of the quarter bogie (paper, Table I).

    Parameters
    ----------
    coach_mass : float
        m1, the quarter share of the coach body, kg.
    frame_mass : float
        m2, the quarter share of the bogie frame, kg.
    wheelset_mass : float
        m3, the wheel-axle share, kg.
    secondary_stiffness : float
        k1, coach-to-frame spring, N/m.
    secondary_damping : float
        c1, coach-to-frame damper, N s/m.
    primary_stiffness : float
        k2, frame-to-wheel spring (effective), N/m.
    primary_damping : float
        c2, frame-to-wheel damper (effective), N s/m.
    contact_stiffness : float
        k3, wheel-rail contact stiffness (no damper), N/m.

    Raises
    ------
    ValueError
        If a mass or stiffness is not positive, a damping is negative, or any value
        is not finite. The message names the field and the value.

    Examples
    --------
    >>> from rail_env.params import BogieParams
    >>> p = BogieParams()
    >>> p.coach_mass, p.secondary_stiffness
    (8000.0, 5800000.0)
    >>> BogieParams(coach_mass=-1.0)
    Traceback (most recent call last):
    ...
    ValueError: BogieParams.coach_mass must be > 0 (kg), got -1.0
    """

    coach_mass: float = _field(8000.0, "kg", "m1")
    frame_mass: float = _field(653.75, "kg", "m2")
    wheelset_mass: float = _field(1500.0, "kg", "m3")
    secondary_stiffness: float = _field(5.8e6, "N/m", "k1")
    secondary_damping: float = _field(120e3, "N s/m", "c1")
    primary_stiffness: float = _field(7e6, "N/m", "k2")
    primary_damping: float = _field(40e3, "N s/m", "c2")
    contact_stiffness: float = _field(100e6, "N/m", "k3")

    def __post_init__(self) -> None:
        _check_fields(
            self,
            positive=(
                "coach_mass",
                "frame_mass",
                "wheelset_mass",
                "secondary_stiffness",
                "primary_stiffness",
                "contact_stiffness",
            ),
            non_negative=("secondary_damping", "primary_damping"),
        )
        self._warn_of_units()

    def _warn_of_units(self) -> None:
        """A UnitWarning for a value likely in another unit: a mass in tonnes (8 for
        8000 kg), a stiffness in kN/m or MN/m (5.8 for 5.8e6 N/m), which sags the spring
        metres under the weight it carries (the paper's: 13, 12 and 1 mm)."""
        from rail_env.user_warnings import UnitWarning, warn_user

        in_grams = set()
        for name, least, most in (
            ("coach_mass", 100.0, 1e6),
            ("frame_mass", 10.0, 1e5),
            ("wheelset_mass", 10.0, 1e5),
        ):
            mass = getattr(self, name)
            if mass < least:
                warn_user(
                    f"BogieParams.{name} {mass:g} kg: masses are in kg, and {mass:g} t would "
                    f"be {1000 * mass:g} (ignore this for a model rig)",
                    UnitWarning,
                )
            elif mass > most:  # grams given for kg: the springs' sag follows from it
                in_grams.add(name)
                warn_user(
                    f"BogieParams.{name} {mass:g} kg, over {most:g} kg (Table I's is "
                    f"{getattr(BogieParams, name):g}): masses are in kg, and {mass:g} g would "
                    f"be {mass / 1000:g}",
                    UnitWarning,
                )
        masses = ("coach_mass", "frame_mass", "wheelset_mass")
        carried = {  # the weight each spring carries, N, and the masses that make it
            "secondary_stiffness": masses[:1],
            "primary_stiffness": masses[:2],
            "contact_stiffness": masses,
        }
        for name, k, m in (
            ("secondary_damping", self.secondary_stiffness, self.coach_mass),
            ("primary_damping", self.primary_stiffness, self.frame_mass),
        ):
            c = getattr(self, name)
            ratio = c / (2 * math.sqrt(k * m))  # of the mass on the spring alone
            # 120 (kN s/m) given for N s/m, say; not a stiff spring's ratio (1e13 N/m)
            if 0 < ratio < SMALLEST_DAMPING_RATIO and c < 1e3:
                warn_user(
                    f"BogieParams.{name} {c:g} N s/m damps its spring at a ratio of "
                    f"{ratio:.2g}: dampings are in N s/m, and {c:g} kN s/m would be "
                    f"{1e3 * c:g} (0 for none is not warned)",
                    UnitWarning,
                )
        for name, on in carried.items():
            k = getattr(self, name)
            weight = GRAVITY * sum(getattr(self, mass) for mass in on)
            if weight / k > LARGEST_STATIC_SAG and not in_grams.intersection(on):
                warn_user(
                    f"BogieParams.{name} {k:g} N/m sags {weight / k:.3g} m under the "
                    f"weight it carries: stiffnesses are in N/m, and {k:g} kN/m would be "
                    f"{1e3 * k:g}, {k:g} MN/m {1e6 * k:g}",
                    UnitWarning,
                )

    @classmethod
    def from_dict(cls, values: Mapping[str, float] | BogieParams) -> BogieParams:
        """Build from a mapping of some of the fields, the rest as in Table I.

        Examples
        --------
        >>> from rail_env.params import BogieParams
        >>> BogieParams.from_dict({"coach_mass": 10_000.0}).coach_mass
        10000.0
        """
        return _from_dict(cls, values)

    @classmethod
    def from_assignments(cls, items: Iterable[str]) -> BogieParams:
        """Build from ``NAME=VALUE`` strings (a command line's repeated ``--set``), SI
        units, the rest as in Table I; ValueError naming the item at fault.

        Examples
        --------
        >>> from rail_env.params import BogieParams
        >>> BogieParams.from_assignments(["coach_mass=12000"]).coach_mass
        12000.0
        >>> BogieParams.from_assignments(["coach_mass"])
        Traceback (most recent call last):
        ...
        ValueError: 'coach_mass': expected NAME=VALUE, e.g. coach_mass=12000
        >>> BogieParams.from_assignments(["coach_mass=12000", "coach_mass=13000"])
        Traceback (most recent call last):
        ...
        ValueError: coach_mass is set twice; give each field once
        """
        values: dict[str, float] = {}
        for item in items:
            name, sep, text = item.partition("=")
            if not sep:
                raise ValueError(f"{item!r}: expected NAME=VALUE, e.g. coach_mass=12000")
            if name.strip() in values:  # the later would win unsaid
                raise ValueError(f"{name.strip()} is set twice; give each field once")
            try:
                values[name.strip()] = float(text)
            except ValueError:
                raise ValueError(
                    f"{item!r}: {text!r} is not a number (SI units, e.g. 12000)"
                ) from None
        return cls.from_dict(values)

    def replace(self, **changes: float) -> BogieParams:
        """Return a copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def changed(self) -> dict[str, float]:
        """The fields that differ from Table I's values.

        Examples
        --------
        >>> from rail_env.params import BogieParams
        >>> BogieParams(coach_mass=12000.0).changed()
        {'coach_mass': 12000.0}
        >>> BogieParams(coach_mass=12000.0).changed_text()
        'coach_mass=12000'
        """
        table = BogieParams()
        return {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)
            if getattr(self, f.name) != getattr(table, f.name)
        }

    def changed_text(self) -> str:
        """:meth:`changed` as ``NAME=VALUE`` items, as ``--set`` takes them; "" for Table I."""
        return ", ".join(f"{k}={v:g}" for k, v in self.changed().items())

    @property
    def static_wheel_load(self) -> float:
        """Static wheel-rail load of the quarter vehicle, N."""
        return (self.coach_mass + self.frame_mass + self.wheelset_mass) * GRAVITY

    @property
    def static_deflections(self) -> dict[str, float]:
        """How far each spring is compressed by the weight it carries, m: the secondary
        by the coach, the primary by coach and frame, the contact by all three. The
        model's displacements are measured from this equilibrium.

        Examples
        --------
        >>> from rail_env.params import BogieParams
        >>> {k: round(1000 * v, 2) for k, v in BogieParams().static_deflections.items()}
        {'secondary': 13.53, 'primary': 12.13, 'contact': 1.0}
        """
        carried = (
            self.coach_mass,
            self.coach_mass + self.frame_mass,
            self.coach_mass + self.frame_mass + self.wheelset_mass,
        )
        springs = (self.secondary_stiffness, self.primary_stiffness, self.contact_stiffness)
        names = ("secondary", "primary", "contact")
        return {n: m * GRAVITY / k for n, m, k in zip(names, carried, springs, strict=True)}


@dataclass(frozen=True)
class SuspensionLimits:
    """Clearances to the bump stops and actuator force limits.

    Parameters
    ----------
    secondary_clearance : float
        Secondary stroke (coach minus frame) to the bump stop, either way, m.
        40 mm: about three times the secondary static deflection (8000 kg g / 5.8 MN/m
        = 13.5 mm), typical of coil-sprung passenger bogies.
    primary_clearance : float
        Primary stroke (frame minus wheel) to the bump stop, either way, m. 25 mm:
        about twice the primary static deflection (12 mm).
    secondary_force_max : float
        Largest secondary actuator force, N. 12 kN is about 15 % of the quarter
        coach's weight (78 kN), the order of published active secondary actuators.
    primary_force_max : float
        Largest primary actuator force, N (12 kN, the same hardware).
    bump_stop_stiffness : float
        Stiffness of a bump stop once its clearance is used up, N/m (10x the
        secondary spring). The env models contact as this spring and penalises it.

    Examples
    --------
    >>> from rail_env.params import SuspensionLimits
    >>> SuspensionLimits().force_max("both")  # N: secondary, then primary
    (12000.0, 12000.0)
    >>> SuspensionLimits.from_dict({"secondary_force_max": 6000.0}).force_max("secondary")
    (6000.0,)
    """

    secondary_clearance: float = _field(0.040, "m")
    primary_clearance: float = _field(0.025, "m")
    secondary_force_max: float = _field(12e3, "N")
    primary_force_max: float = _field(12e3, "N")
    bump_stop_stiffness: float = _field(58e6, "N/m")

    def __post_init__(self) -> None:
        _check_fields(
            self,
            positive=tuple(f.name for f in dataclasses.fields(self)),
            non_negative=(),
        )
        from rail_env.user_warnings import UnitWarning, warn_user

        for name in ("secondary_clearance", "primary_clearance"):
            value = getattr(self, name)
            if value > LARGEST_CLEARANCE:  # 40 (mm) given for m, most likely
                warn_user(
                    f"SuspensionLimits.{name} {value:g} m: clearances are in m, and "
                    f"{value:g} mm would be {value / 1000:g}",
                    UnitWarning,
                )
        for name in ("secondary_force_max", "primary_force_max"):
            value = getattr(self, name)
            if value < SMALLEST_FORCE_MAX:  # 12 (kN) given for N, most likely
                warn_user(
                    f"SuspensionLimits.{name} {value:g} N: forces are in N, and {value:g} kN "
                    f"would be {1000 * value:g}",
                    UnitWarning,
                )

    @classmethod
    def from_dict(cls, values: Mapping[str, float] | SuspensionLimits) -> SuspensionLimits:
        """Build from a mapping of some of the fields, the rest at their defaults."""
        return _from_dict(cls, values)

    def force_max(self, placement: str) -> tuple[float, ...]:
        """Force limit of each actuator of a placement, N."""
        from rail_env.model import check_placement

        placement = check_placement(placement)
        return {
            "secondary": (self.secondary_force_max,),
            "primary": (self.primary_force_max,),
            "both": (self.secondary_force_max, self.primary_force_max),
        }[placement]
