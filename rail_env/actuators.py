"""Actuator models: ideal force source, first-order lag, electro-hydraulic servo.

Each actuator acts across one suspension (secondary: coach-frame, primary:
frame-wheel) and is described to the integrator as a small linear system with
optional nonlinear part:

    z_act' = A_act z_act + A_mech x + B_cmd u + g(z_act)      (rates)
    F      = C z_act + D u                                    (force, N)

where ``x = [u1, u2, u3, u1', u2', u3']`` and ``u`` in [-1, 1] is the normalised command.
``A_mech`` couples the actuator to the mechanics (the hydraulic cylinder sees the
suspension's stroke rate). Only the hydraulic orifice flow is nonlinear.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rail_env.model import N_STATE, check_placement
from rail_env.params import is_number, near_choice, near_names

ACTUATORS: tuple[str, ...] = ("ideal", "lag", "hydraulic")

# Index pairs (upper mass, lower mass) of the suspension each placement acts across.
_ACROSS = {"secondary": (0, 1), "primary": (1, 2)}


def check_actuator(kind: str) -> str:
    """Return ``kind`` if it is one of :data:`ACTUATORS`, else raise ValueError."""
    if kind not in ACTUATORS:
        raise ValueError(
            f"unknown actuator {kind!r}; valid actuators: {list(ACTUATORS)}"
            f"{near_choice(kind, ACTUATORS)}"
        )
    return kind


# A time constant above this, s, is ms given as s, most likely: a lag of a second acts
# on none of the bogie's modes (the coach's is 3.1 Hz); a supply pressure below this,
# Pa, is bar or MPa given as Pa (hydraulic servos run at 100-300 bar).
SLOWEST_TIME_CONSTANT = 1.0
SMALLEST_SUPPLY_PRESSURE = 1e5


def _warn_if_slow(name: str, seconds: float) -> None:
    if seconds > SLOWEST_TIME_CONSTANT:
        from rail_env.user_warnings import UnitWarning, warn_user

        warn_user(
            f"{name} {seconds:g} s: it is in s, and {seconds:g} ms would be "
            f"{seconds / 1000:g} (a lag of seconds acts on none of the bogie's modes)",
            UnitWarning,
        )


def _positive(name: str, value: float) -> None:
    if not (is_number(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


@dataclass
class Actuator:
    """Common part: where the actuator acts and how much force it may give.

    Parameters
    ----------
    across : {"secondary", "primary"}
        The suspension it acts across (+F on the upper mass, -F on the lower one).
    force_max : float
        Largest force magnitude, N. The command ``u = 1`` asks for it.
    """

    across: str
    force_max: float
    state_names: tuple[str, ...] = field(default=(), init=False)

    def __post_init__(self) -> None:
        if check_placement(self.across) == "both":
            raise ValueError("an actuator acts across one suspension: 'secondary' or 'primary'")
        _positive("force_max", self.force_max)

    @property
    def n_states(self) -> int:
        return len(self.state_names)

    def stroke_rate_row(self) -> NDArray[np.float64]:
        """Row r with r @ x = upper-mass velocity minus lower-mass velocity, m/s."""
        upper, lower = _ACROSS[self.across]
        row = np.zeros(N_STATE)
        row[3 + upper], row[3 + lower] = 1.0, -1.0
        return row

    # Linear description, overridden by each actuator.
    def matrices(self) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray]:
        """``(A_act, A_mech, B_cmd, C, D)``; shapes (k,k), (k,6), (k,), (k,), scalar array."""
        raise NotImplementedError

    def force(self, z_act: NDArray[np.float64], cmd: NDArray | float) -> NDArray[np.float64]:
        """Force, N, for actuator state ``z_act`` (..., k) and command ``cmd`` (clipped)."""
        _, _, _, c, d = self.matrices()
        return np.asarray(z_act) @ c + d * np.clip(cmd, -1.0, 1.0)

    def add_nonlinear_rate(self, rate: NDArray[np.float64], z_act: NDArray[np.float64]) -> None:
        """Add the nonlinear part g(z_act) to ``rate`` in place; both ``(N, k)``."""

    @property
    def is_linear(self) -> bool:
        return True

    def clip_state(self, z_act: NDArray[np.float64]) -> NDArray[np.float64]:
        """Project the actuator state back into its physical range (in place)."""
        return z_act


@dataclass
class IdealActuator(Actuator):
    """Ideal force source: ``F = force_max * clip(u, -1, 1)``, no dynamics.

    Examples
    --------
    >>> from rail_env.actuators import IdealActuator
    >>> act = IdealActuator("secondary", force_max=12e3)
    >>> float(act.force(np.zeros(0), 2.0))  # saturates
    12000.0
    """

    def matrices(self) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray]:
        return (
            np.zeros((0, 0)),
            np.zeros((0, N_STATE)),
            np.zeros(0),
            np.zeros(0),
            np.array(self.force_max),
        )


@dataclass
class LagActuator(Actuator):
    """First-order lag: ``F' = (force_max u - F) / time_constant``.

    Parameters
    ----------
    time_constant : float
        s. Default 1/60 s (bandwidth 60 rad/s = 9.5 Hz), the value of MATLAB's
        "Robust control of an active suspension" example; fast enough for the coach
        bounce (3.1 Hz), too slow to act on the wheel hop (42 Hz).

    Examples
    --------
    Its force follows a held command as ``1 - exp(-t / time_constant)``: 63 % of the
    way after one time constant.

    >>> import numpy as np
    >>> from scipy.linalg import expm
    >>> from rail_env.actuators import LagActuator
    >>> lag = LagActuator("secondary", force_max=12000.0, time_constant=0.02)
    >>> a, _, b, _, _ = lag.matrices()  # F' = a F + b u
    >>> force = (expm(a * 0.02) - np.eye(1)) @ np.linalg.solve(a, b * 1.0)
    >>> round(float(force[0]) / 12000.0, 4)  # 1 - 1/e
    0.6321
    """

    time_constant: float = 1.0 / 60.0

    def __post_init__(self) -> None:
        super().__post_init__()
        _positive("time_constant", self.time_constant)
        _warn_if_slow("time_constant", self.time_constant)
        self.state_names = ("force",)

    def matrices(self) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray]:
        tau = self.time_constant
        return (
            np.array([[-1.0 / tau]]),
            np.zeros((1, N_STATE)),
            np.array([self.force_max / tau]),
            np.array([1.0]),
            np.array(0.0),
        )


@dataclass
class HydraulicActuator(Actuator):
    """Electro-hydraulic servo actuator (Lin & Kanellakopoulos, 1997), rail-scaled.

    States: spool position ``x_v`` (m) and load pressure ``P_L`` (Pa)::

        x_v' = (u x_v,max - x_v) / tau
        P_L' = -beta P_L - alpha A (x_upper' - x_lower') + gamma x_v sqrt(P_s - sgn(x_v) P_L)
        F    = A P_L

    ``alpha = 4 beta_e / V_t`` (oil bulk modulus over volume), ``beta = alpha C_tp``
    (leakage), ``gamma = alpha C_d w / sqrt(rho)`` (valve flow gain).

    **Scaling from the car actuator.** Lin & Kanellakopoulos's car-scale values are
    alpha = 4.515e13 N/m^5, beta = 1 1/s, gamma = 1.545e9, tau = 1/30 s,
    P_s = 10.3425 MPa and A = 3.35e-4 m² (F_max = P_s A = 3.5 kN). For a rail
    actuator of force ``force_max`` at the same supply pressure the piston area grows by
    ``s = force_max / (P_s A_car)`` (3.46 for 12 kN). A geometrically similar cylinder
    of the same stroke has ``s`` times the oil volume, and a valve sized for ``s`` times
    the flow has ``s`` times the orifice width: so alpha becomes alpha/s while beta and
    gamma stay. The hydraulic stiffness alpha A² grows by ``s``; the spool lag and
    the leakage time constant are unchanged.

    Parameters
    ----------
    supply_pressure : float
        P_s, Pa.
    spool_time_constant : float
        tau, s.
    no_load_velocity : float
        Piston velocity, m/s, at full spool opening and zero load pressure; sets the
        spool travel ``x_v,max = alpha A v / (gamma sqrt(P_s))``. 0.3 m/s: several
        times the suspension stroke rates on a rough track.

    Examples
    --------
    The 12 kN secondary servo: its piston 3.46 times the car's, its force at most the
    supply pressure on it.

    >>> from rail_env.actuators import HydraulicActuator
    >>> servo = HydraulicActuator("secondary", force_max=12e3)
    >>> round(servo.scale, 2), round(servo.area * 1e4, 2)  # area in cm²
    (3.46, 11.6)
    >>> round(servo.supply_pressure * servo.area)  # N
    12000
    """

    supply_pressure: float = 10.3425e6
    spool_time_constant: float = 1.0 / 30.0
    no_load_velocity: float = 0.3
    car_alpha: float = 4.515e13
    leakage_beta: float = 1.0
    flow_gain_gamma: float = 1.545e9
    car_area: float = 3.35e-4

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in (
            "supply_pressure",
            "spool_time_constant",
            "no_load_velocity",
            "car_alpha",
            "leakage_beta",
            "flow_gain_gamma",
            "car_area",
        ):
            _positive(name, getattr(self, name))
        _warn_if_slow("spool_time_constant", self.spool_time_constant)
        if self.supply_pressure < SMALLEST_SUPPLY_PRESSURE:  # 103 (bar) given for Pa, say
            from rail_env.user_warnings import UnitWarning, warn_user

            p = self.supply_pressure
            warn_user(
                f"supply_pressure {p:g} Pa: pressures are in Pa, and {p:g} bar would be "
                f"{1e5 * p:g}, {p:g} MPa {1e6 * p:g}",
                UnitWarning,
            )
        self.state_names = ("spool_position", "load_pressure")

    @property
    def scale(self) -> float:
        """Area ratio s of this actuator to the car-scale one."""
        return self.force_max / (self.supply_pressure * self.car_area)

    @property
    def area(self) -> float:
        """Piston area A, m²."""
        return self.car_area * self.scale

    @property
    def alpha(self) -> float:
        """4 beta_e / V_t of the scaled cylinder, N/m^5."""
        return self.car_alpha / self.scale

    @property
    def spool_max(self) -> float:
        """Spool travel at full command, m."""
        return (
            self.alpha
            * self.area
            * self.no_load_velocity
            / (self.flow_gain_gamma * math.sqrt(self.supply_pressure))
        )

    def matrices(self) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray]:
        tau = self.spool_time_constant
        a_act = np.array([[-1.0 / tau, 0.0], [0.0, -self.leakage_beta]])
        a_mech = np.zeros((2, N_STATE))
        a_mech[1] = -self.alpha * self.area * self.stroke_rate_row()
        b_cmd = np.array([self.spool_max / tau, 0.0])
        return a_act, a_mech, b_cmd, np.array([0.0, self.area]), np.array(0.0)

    @property
    def is_linear(self) -> bool:
        return False

    def add_nonlinear_rate(self, rate: NDArray[np.float64], z_act: NDArray[np.float64]) -> None:
        # Orifice flow gamma x_v sqrt(P_s - sgn(x_v) P_L); in place, it runs at every stage.
        spool = z_act[:, 0]
        head = np.sign(spool)
        head *= z_act[:, 1]
        np.subtract(self.supply_pressure, head, out=head)
        np.maximum(head, 0.0, out=head)
        np.sqrt(head, out=head)
        head *= spool
        head *= self.flow_gain_gamma
        rate[:, 1] += head

    def clip_state(self, z_act: NDArray[np.float64]) -> NDArray[np.float64]:
        # The load pressure cannot exceed the supply pressure either way.
        np.clip(z_act[..., 1], -self.supply_pressure, self.supply_pressure, out=z_act[..., 1])
        return z_act


def make_actuator(kind: str, across: str, force_max: float, **options: float) -> Actuator:
    """Build an actuator by name (``ideal``, ``lag`` or ``hydraulic``).

    Examples
    --------
    >>> from rail_env.actuators import make_actuator
    >>> make_actuator("lag", "secondary", 12e3).time_constant
    0.016666666666666666
    """
    check_actuator_options(kind, options)
    return _CLASSES[kind](across, force_max, **options)


def actuator_option_names(kind: str) -> tuple[str, ...]:
    """The options (keyword arguments beyond ``across`` and ``force_max``) of an actuator.

    Examples
    --------
    >>> from rail_env.actuators import actuator_option_names
    >>> actuator_option_names("lag")
    ('time_constant',)
    >>> actuator_option_names("ideal")
    ()
    """
    cls = _CLASSES[check_actuator(kind)]
    common = {f.name for f in dataclasses.fields(Actuator)}
    return tuple(f.name for f in dataclasses.fields(cls) if f.init and f.name not in common)


def check_actuator_options(kind: str, options: Any) -> Mapping[str, Any]:
    """Return ``options`` if they are options of the ``kind`` actuator, else raise.

    The values are checked by the actuator itself when it is built.
    """
    if not isinstance(options, Mapping):
        raise TypeError(
            f"actuator_options must be a mapping of option names to values, "
            f"got {type(options).__name__}"
        )
    valid = actuator_option_names(kind)
    unknown = sorted(set(options) - set(valid))
    if unknown:
        takes = f"valid options: {list(valid)}" if valid else "it takes none"
        raise ValueError(
            f"unknown option(s) {unknown}{near_names(map(str, unknown), valid)} for the "
            f"{kind!r} actuator; {takes}"
        )
    return options


_CLASSES: dict[str, type[Actuator]] = {
    "ideal": IdealActuator,
    "lag": LagActuator,
    "hydraulic": HydraulicActuator,
}
