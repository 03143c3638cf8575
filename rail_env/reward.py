"""The env's reward: minus a weighted sum of normalised, squared cost terms per control step.

Each term is a squared ratio to a reference scale, chosen so that the *passive* bogie on
a typical track (FRA class 4 at 30 m/s) scores about 1 on the terms it excites:

===================  ==================================================  ==================
term                 value at the end of each control step              reference scale
===================  ==================================================  ==================
``comfort``          (a_w / a_ref)², a_w the Wk- (or Wb-) weighted       a_ref = 0.3 m/s²
                     coach acceleration
``secondary_stroke`` (s1 / (clearance_s / 50))², s1 = u1 - u2           0.8 mm of 40 mm
``primary_stroke``   (s2 / (clearance_p / 50))², s2 = u2 - u3           0.5 mm of 25 mm
``effort``           mean over actuators of (F / (F_max / 4))²         3 kN of 12 kN
``wheel_load``       (dQ / (0.05 Q_static))², dQ = k3 (t - u3)          5 % of static load
``bump_stop``        sum of (penetration / 1 mm)² beyond the clearances 1 mm
===================  ==================================================  ==================

``reward = -sum_k weight_k * term_k``. The default weights put comfort first: a stroke of
ten times its passive value costs as much as the passive bogie's discomfort when its
weight is 0.01; the bump-stop term is large so that contact is never worth it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rail_env.params import SuspensionLimits, is_number, near_names, plain_fields

TERMS: tuple[str, ...] = (
    "comfort",
    "secondary_stroke",
    "primary_stroke",
    "effort",
    "wheel_load",
    "bump_stop",
)

COMFORT_REF = 0.3  # m/s²
STROKE_REF_FRACTION = 1.0 / 50.0  # of the clearance
EFFORT_REF_FRACTION = 0.25  # of F_max
WHEEL_LOAD_REF_FRACTION = 0.05  # of the static wheel load
PENETRATION_REF = 1e-3  # m


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the cost terms (see the module docstring for each term).

    Examples
    --------
    >>> from rail_env.reward import RewardWeights
    >>> RewardWeights(effort=0.0).effort
    0.0
    >>> RewardWeights.from_dict({"comfort": 2.0}).comfort
    2.0
    """

    comfort: float = 1.0
    secondary_stroke: float = 0.01
    primary_stroke: float = 0.01
    effort: float = 0.02
    wheel_load: float = 0.05
    bump_stop: float = 10.0

    def __post_init__(self) -> None:
        plain_fields(self)  # NumPy scalars: their numbers
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not (is_number(value) and value >= 0):
                raise ValueError(
                    f"reward weight {f.name} must be a finite number >= 0, got {value!r}"
                )

    @classmethod
    def from_dict(cls, weights: dict[str, float] | RewardWeights | None) -> RewardWeights:
        """Build from a dict of some of the weights; unknown names raise ValueError."""
        if weights is None:
            return cls()
        if isinstance(weights, RewardWeights):
            return weights
        unknown = sorted(str(k) for k in set(weights) - set(TERMS))
        if unknown:
            raise ValueError(
                f"unknown reward term(s) {unknown}{near_names(unknown, TERMS)}; valid terms: "
                f"{list(TERMS)}"
            )
        return cls(**weights)

    def as_array(self) -> NDArray[np.float64]:
        return np.array([getattr(self, t) for t in TERMS])


def normalisers(
    limits: SuspensionLimits, force_max: NDArray[np.float64], static_load: float
) -> NDArray[np.float64]:
    """Reference scales of the linear quantities behind the quadratic terms.

    Order: weighted coach acceleration (m/s²), secondary stroke (m), primary stroke (m),
    each actuator force (N), dynamic wheel load (N). Dividing each quantity by its scale
    gives the normalised vector ``q``; ``(q * q) @ term_matrix(m)`` gives the terms.
    """
    return np.array(
        [
            COMFORT_REF,
            STROKE_REF_FRACTION * limits.secondary_clearance,
            STROKE_REF_FRACTION * limits.primary_clearance,
            *(EFFORT_REF_FRACTION * np.asarray(force_max)),
            WHEEL_LOAD_REF_FRACTION * static_load,
        ]
    )


def term_matrix(n_actuators: int) -> NDArray[np.float64]:
    """Matrix T with ``terms = (q * q) @ T`` for all but the bump-stop term."""
    t = np.zeros((4 + n_actuators, len(TERMS)))
    t[0, 0] = t[1, 1] = t[2, 2] = 1.0
    t[3 : 3 + n_actuators, 3] = 1.0 / n_actuators
    t[3 + n_actuators, 4] = 1.0
    return t
