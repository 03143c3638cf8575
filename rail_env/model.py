"""The quarter-bogie model: equations (1)-(3) of the paper as M u'' + C u' + K u = f.

Masses: coach ``u1``, bogie frame ``u2``, wheel-axle ``u3``; vertical displacements are
absolute (measured from the static equilibrium on a level track), in metres. The track
level ``t`` drives the wheel through the contact spring k3 only (no contact damper),
so only the level, never its rate, enters.

The state is ``[u1, u2, u3, u1', u2', u3']``. The state matrix is *built* from M, C
and K; the paper's printed A matrix is wrong (REFERENCE §1) and is kept here only as
:data:`PAPER_PRINTED_A` so a test can document how it differs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rail_env.params import BogieParams

PLACEMENTS: tuple[str, ...] = ("secondary", "primary", "both")
STATE_NAMES: tuple[str, ...] = (
    "coach_displacement",
    "frame_displacement",
    "wheel_displacement",
    "coach_velocity",
    "frame_velocity",
    "wheel_velocity",
)
N_DOF = 3
N_STATE = 2 * N_DOF


def check_placement(placement: str) -> str:
    """Return ``placement`` if it is one of :data:`PLACEMENTS`, else raise ValueError."""
    if placement not in PLACEMENTS:
        raise ValueError(f"unknown placement {placement!r}; valid placements: {list(PLACEMENTS)}")
    return placement


def n_actuators(placement: str) -> int:
    """Number of actuators (and of action components) of a placement."""
    return 2 if check_placement(placement) == "both" else 1


def force_distribution(placement: str) -> NDArray[np.float64]:
    """Generalised force on (coach, frame, wheel) per newton of each actuator.

    A secondary actuator pushes coach up and frame down (+F on m1, -F on m2); a primary
    actuator pushes frame up and wheel down (+F on m2, -F on m3). Shape ``(3, n)``.
    """
    secondary = np.array([1.0, -1.0, 0.0])
    primary = np.array([0.0, 1.0, -1.0])
    columns = {
        "secondary": [secondary],
        "primary": [primary],
        "both": [secondary, primary],
    }[check_placement(placement)]
    return np.stack(columns, axis=1)


def paper_printed_a(p: BogieParams) -> NDArray[np.float64]:
    """The state matrix as printed in the paper, typo included (for documentation only).

    It is laid out for ``[u1, u2, u3, u1', u2', u3']`` and divides the frame's damping
    ``(c1 + c2)`` by ``m1`` instead of ``m2``.
    """
    m1, m2, m3 = p.coach_mass, p.frame_mass, p.wheelset_mass
    k1, k2, k3 = p.secondary_stiffness, p.primary_stiffness, p.contact_stiffness
    c1, c2 = p.secondary_damping, p.primary_damping
    return np.array(
        [
            [0, 0, 0, 1, 0, 0],
            [0, 0, 0, 0, 1, 0],
            [0, 0, 0, 0, 0, 1],
            [-k1 / m1, k1 / m1, 0, -c1 / m1, c1 / m1, 0],
            [k1 / m2, -(k1 + k2) / m2, k2 / m2, c1 / m2, -(c1 + c2) / m1, c2 / m2],
            [0, k2 / m3, -(k2 + k3) / m3, 0, c2 / m3, -c2 / m3],
        ],
        dtype=float,
    )


@dataclass(frozen=True)
class QuarterBogieModel:
    """Linear 3-DOF quarter-bogie model (paper, equations 1-3).

    Parameters
    ----------
    params : BogieParams
        Masses, springs and dampers.

    Examples
    --------
    >>> import numpy as np
    >>> from rail_env.model import QuarterBogieModel
    >>> model = QuarterBogieModel()
    >>> model.state_matrix.shape
    (6, 6)
    >>> # at rest on a level track nothing accelerates
    >>> model.accelerations(np.zeros(6), np.zeros(1), 0.0, "secondary")
    array([0., 0., 0.])
    >>> # 1 mm of track lifts the wheel's acceleration by k3/m3 * 1 mm
    >>> round(float(model.accelerations(np.zeros(6), np.zeros(1), 1e-3, "secondary")[2]), 3)
    66.667
    """

    params: BogieParams = field(default_factory=BogieParams)

    def __post_init__(self) -> None:
        if not isinstance(self.params, BogieParams):  # a dict, say: it fails far from here
            raise TypeError(
                f"params must be a BogieParams (BogieParams.from_dict makes one of a "
                f"mapping), got {type(self.params).__name__}"
            )

    @cached_property
    def mass_matrix(self) -> NDArray[np.float64]:
        """M = diag(m1, m2, m3), kg."""
        p = self.params
        return np.diag([p.coach_mass, p.frame_mass, p.wheelset_mass])

    @cached_property
    def stiffness_matrix(self) -> NDArray[np.float64]:
        """K of equations (1)-(3), N/m."""
        p = self.params
        k1, k2, k3 = p.secondary_stiffness, p.primary_stiffness, p.contact_stiffness
        return np.array([[k1, -k1, 0.0], [-k1, k1 + k2, -k2], [0.0, -k2, k2 + k3]])

    @cached_property
    def damping_matrix(self) -> NDArray[np.float64]:
        """C of equations (1)-(3), N s/m."""
        p = self.params
        c1, c2 = p.secondary_damping, p.primary_damping
        return np.array([[c1, -c1, 0.0], [-c1, c1 + c2, -c2], [0.0, -c2, c2]])

    @cached_property
    def track_input(self) -> NDArray[np.float64]:
        """Generalised force per metre of track level, ``[0, 0, k3]``, N/m."""
        return np.array([0.0, 0.0, self.params.contact_stiffness])

    @cached_property
    def state_matrix(self) -> NDArray[np.float64]:
        """A of x' = A x + B_t t + B_F F for x = [u1, u2, u3, u1', u2', u3']."""
        m_inv = np.linalg.inv(self.mass_matrix)
        a = np.zeros((N_STATE, N_STATE))
        a[:N_DOF, N_DOF:] = np.eye(N_DOF)
        a[N_DOF:, :N_DOF] = -m_inv @ self.stiffness_matrix
        a[N_DOF:, N_DOF:] = -m_inv @ self.damping_matrix
        return a

    @cached_property
    def track_matrix(self) -> NDArray[np.float64]:
        """B_t, shape (6,): state rate per metre of track level."""
        b = np.zeros(N_STATE)
        b[N_DOF:] = np.linalg.solve(self.mass_matrix, self.track_input)
        return b

    def force_matrix(self, placement: str) -> NDArray[np.float64]:
        """B_F, shape (6, n): state rate per newton of each actuator of ``placement``."""
        b = np.zeros((N_STATE, n_actuators(placement)))
        b[N_DOF:] = np.linalg.solve(self.mass_matrix, force_distribution(placement))
        return b

    @cached_property
    def eigenvalues(self) -> NDArray[np.complex128]:
        """Eigenvalues of the passive system, 1/s."""
        return np.linalg.eigvals(self.state_matrix).astype(np.complex128)

    def accelerations(
        self,
        state: ArrayLike,
        forces: ArrayLike,
        track_level: ArrayLike,
        placement: str,
    ) -> NDArray[np.float64]:
        """Accelerations ``[u1'', u2'', u3'']`` in m/s².

        Parameters
        ----------
        state : array_like, shape (..., 6)
            ``[u1, u2, u3, u1', u2', u3']``, m and m/s.
        forces : array_like, shape (..., n)
            Actuator forces, N (n = 1, or 2 for ``both``: secondary then primary).
        track_level : array_like, shape (...)
            Track level under the wheel, m.
        placement : str
            ``secondary``, ``primary`` or ``both``.
        """
        state = np.asarray(state, dtype=float)
        forces = np.asarray(forces, dtype=float)
        if state.shape[-1] != N_STATE:
            raise ValueError(f"state must have {N_STATE} components, got shape {state.shape}")
        n = n_actuators(placement)
        if forces.shape[-1] != n:
            raise ValueError(
                f"placement {placement!r} takes {n} force(s), got forces of shape {forces.shape}"
            )
        a = self.state_matrix[N_DOF:]
        b_f = self.force_matrix(placement)[N_DOF:]
        return (
            state @ a.T
            + forces @ b_f.T
            + np.asarray(track_level, dtype=float)[..., None] * self.track_matrix[N_DOF:]
        )

    def wheel_rail_force(self, state: ArrayLike, track_level: ArrayLike) -> NDArray[np.float64]:
        """Dynamic wheel-rail contact force ``k3 (t - u3)``, N (positive = extra load)."""
        state = np.asarray(state, dtype=float)
        return self.params.contact_stiffness * (np.asarray(track_level) - state[..., 2])
