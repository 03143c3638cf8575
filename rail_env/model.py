"""The quarter-bogie model: equations (1)-(3) of the paper as M u'' + C u' + K u = f.

Masses: coach ``u1``, bogie frame ``u2``, wheel-axle ``u3``; vertical displacements are
absolute (measured from the static equilibrium on a level track), in metres. The track
level ``t`` drives the wheel through the contact spring k3 only (no contact damper),
so only the level, never its rate, enters.

``python -m rail_env.model`` prints the passive bogie's modes (:meth:`QuarterBogieModel.modes`),
for Table I's values or others (``--set coach_mass=12000``).

The state is ``[u1, u2, u3, u1', u2', u3']``. The state matrix is *built* from M, C
and K; the paper's printed A matrix is wrong (REFERENCE §1) and is kept here only as
:data:`PAPER_PRINTED_A` so a test can document how it differs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rail_env.params import BogieParams, add_set_argument, near_choice, params_of_set
from rail_env.user_warnings import warnings_said_once

PLACEMENTS: tuple[str, ...] = ("secondary", "primary", "both")
STATE_NAMES: tuple[str, ...] = (
    "coach_displacement",
    "frame_displacement",
    "wheel_displacement",
    "coach_velocity",
    "frame_velocity",
    "wheel_velocity",
)
ACCELERATION_NAMES: tuple[str, ...] = (
    "coach_acceleration",
    "frame_acceleration",
    "wheel_acceleration",
)
# the actuators of each placement, in the order of its commands and forces
FORCE_NAMES: dict[str, tuple[str, ...]] = {
    "secondary": ("secondary",),
    "primary": ("primary",),
    "both": ("secondary", "primary"),
}
N_DOF = 3
N_STATE = 2 * N_DOF
MASS_NAMES: tuple[str, ...] = ("coach", "frame", "wheelset")
# A mode is named by the mass that holds most of its kinetic energy.
MODE_NAMES: dict[str, str] = {
    "coach": "coach bounce",
    "frame": "frame bounce",
    "wheelset": "wheelset on the contact spring",
}


@dataclass(frozen=True)
class Mode:
    """One mode of the passive bogie: a complex pair of eigenvalues, or a real one
    (an overdamped mode's two decays are two such modes).

    Attributes
    ----------
    name : str
        ``coach bounce``, ``frame bounce`` or ``wheelset on the contact spring``: the
        mass holding most of the mode's kinetic energy; `` (overdamped)`` is added for
        a real eigenvalue.
    eigenvalue : complex
        lambda, 1/s (the one with Im >= 0 of a pair).
    natural_frequency : float
        ``|lambda| / 2 pi``, Hz (python-control's ``damp`` gives ``|lambda|``, rad/s).
    damped_frequency : float
        ``Im lambda / 2 pi``, Hz: the frequency of the free oscillation; 0 for a real
        eigenvalue.
    damping_ratio : float
        ``-Re lambda / |lambda|``; 1 for a real eigenvalue.
    energy_shares : tuple of float
        Share of the mode shape's kinetic energy ``m_i |v_i|^2`` in the coach, frame
        and wheelset; they sum to 1.
    """

    name: str
    eigenvalue: complex
    natural_frequency: float
    damped_frequency: float
    damping_ratio: float
    energy_shares: tuple[float, float, float]

    def as_dict(self) -> dict[str, Any]:
        """The mode as plain numbers (the eigenvalue as ``[Re, Im]``), for JSON."""
        return {
            "name": self.name,
            "eigenvalue": [self.eigenvalue.real, self.eigenvalue.imag],
            "natural_frequency_hz": self.natural_frequency,
            "damped_frequency_hz": self.damped_frequency,
            "damping_ratio": self.damping_ratio,
            "energy_shares": dict(zip(MASS_NAMES, self.energy_shares, strict=True)),
        }


def check_placement(placement: str) -> str:
    """Return ``placement`` if it is one of :data:`PLACEMENTS`, else raise ValueError."""
    if placement not in PLACEMENTS:
        raise ValueError(
            f"unknown placement {placement!r}; valid placements: {list(PLACEMENTS)}"
            f"{near_choice(placement, PLACEMENTS)}"
        )
    return placement


def n_actuators(placement: str) -> int:
    """Number of actuators (and of action components) of a placement.

    Examples
    --------
    >>> from rail_env.model import n_actuators
    >>> [n_actuators(p) for p in ("secondary", "primary", "both")]
    [1, 1, 2]
    """
    return 2 if check_placement(placement) == "both" else 1


def force_distribution(placement: str) -> NDArray[np.float64]:
    """Generalised force on (coach, frame, wheel) per newton of each actuator.

    A secondary actuator pushes coach up and frame down (+F on m1, -F on m2); a primary
    actuator pushes frame up and wheel down (+F on m2, -F on m3). Shape ``(3, n)``.

    Examples
    --------
    Each column sums to zero: an actuator's force is internal to the bogie.

    >>> from rail_env.model import force_distribution
    >>> force_distribution("both").tolist()
    [[1.0, 0.0], [-1.0, 1.0], [0.0, -1.0]]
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

    def modes(self) -> list[Mode]:
        """The passive bogie's modes, by natural frequency (REFERENCE §1's table).

        Examples
        --------
        Table I's bogie: the coach bounces at 3.1 Hz with 12.7 % of critical damping,
        the frame's mode is nearly critically damped, the wheelset rings at 42 Hz:

        >>> from rail_env.model import QuarterBogieModel
        >>> for mode in QuarterBogieModel().modes():
        ...     print(f"{mode.name}: {mode.natural_frequency:.2f} Hz, "
        ...           f"damping ratio {mode.damping_ratio:.3f}")
        coach bounce: 3.13 Hz, damping ratio 0.127
        frame bounce: 22.10 Hz, damping ratio 0.910
        wheelset on the contact spring: 41.96 Hz, damping ratio 0.055

        A heavier coach bounces lower:

        >>> from rail_env.params import BogieParams
        >>> heavy = QuarterBogieModel(BogieParams(coach_mass=12000.0))
        >>> round(heavy.modes()[0].natural_frequency, 2)
        2.55
        """
        values, vectors = np.linalg.eig(self.state_matrix)
        if not (np.all(np.isfinite(values)) and np.all(values != 0)):
            raise ValueError(
                f"no modes to find: the state matrix of {self.params.changed() or 'Table I'} "
                "has eigenvalues that are zero or not finite (parameters this far apart "
                "exceed float64)"
            )
        masses = np.diag(self.mass_matrix)
        found = []
        for value, vector in zip(values, vectors.T, strict=True):
            if value.imag < 0:  # the pair's other half
                continue
            energy = masses * np.abs(vector[N_DOF:]) ** 2  # m_i |v_i'|^2: kinetic
            shares = energy / energy.sum()
            name = MODE_NAMES[MASS_NAMES[int(np.argmax(shares))]]
            size = float(abs(value))
            real = value.imag == 0.0
            found.append(
                Mode(
                    name=name + (" (overdamped)" if real else ""),
                    eigenvalue=complex(value),
                    natural_frequency=size / (2.0 * math.pi),
                    damped_frequency=float(value.imag) / (2.0 * math.pi),
                    damping_ratio=-float(value.real) / size,
                    energy_shares=(float(shares[0]), float(shares[1]), float(shares[2])),
                )
            )
        return sorted(found, key=lambda mode: mode.natural_frequency)

    def state_space(self, placement: str | None = None) -> Any:
        """The bogie as a python-control ``StateSpace``, for its frequency responses,
        Bode plots and pole analysis with that library.

        Parameters
        ----------
        placement : {"secondary", "primary", "both"}, optional
            Also take the actuator force(s) of this placement as inputs (N, ideal:
            force as commanded). None: the track level alone, the passive bogie.

        Returns
        -------
        control.StateSpace
            Inputs ``track_level`` (m), then ``secondary_force`` and/or
            ``primary_force`` (N); states :data:`STATE_NAMES`; outputs the six states
            and ``coach_acceleration``, ``frame_acceleration``, ``wheel_acceleration``
            (m/s²).

        Examples
        --------
        >>> import numpy as np
        >>> from rail_env.model import QuarterBogieModel
        >>> bogie = QuarterBogieModel().state_space()
        >>> bogie.input_labels, bogie.noutputs
        (['track_level'], 9)
        >>> coach = bogie["coach_displacement", "track_level"]
        >>> round(float(coach.dcgain()), 12)  # the coach follows a slow change of level
        1.0
        >>> round(float(abs(coach(2j * np.pi * 3.1))), 2)  # at its bounce: amplified
        4.28
        >>> round(float(abs(coach(2j * np.pi * 10.0))), 3)  # above it: isolated
        0.174
        >>> QuarterBogieModel().state_space("both").input_labels
        ['track_level', 'secondary_force', 'primary_force']
        """
        import control

        names = ["track_level"]
        inputs = self.track_matrix[:, None]
        if placement is not None:
            forces = self.force_matrix(placement)
            names += [f"{which}_force" for which in FORCE_NAMES[check_placement(placement)]]
            inputs = np.hstack([inputs, forces])
        outputs = np.vstack([np.eye(N_STATE), self.state_matrix[N_DOF:]])
        feedthrough = np.vstack([np.zeros((N_STATE, len(names))), inputs[N_DOF:]])
        return control.ss(
            self.state_matrix,
            inputs,
            outputs,
            feedthrough,
            inputs=names,
            outputs=[*STATE_NAMES, *ACCELERATION_NAMES],
            states=list(STATE_NAMES),
            name="quarter_bogie",
        )

    def undamped_frequencies(self) -> NDArray[np.float64]:
        """Natural frequencies of the bogie without its dampers (C = 0), Hz, ascending:
        ``sqrt(eig(K, M)) / 2 pi``.

        Examples
        --------
        >>> from rail_env.model import QuarterBogieModel
        >>> QuarterBogieModel().undamped_frequencies().round(2)
        array([ 3.09, 21.92, 42.79])
        """
        from scipy.linalg import eigh

        squared = eigh(self.stiffness_matrix, self.mass_matrix, eigvals_only=True)
        return np.sqrt(squared) / (2.0 * math.pi)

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


def modes_table(model: QuarterBogieModel) -> str:
    """The text ``python -m rail_env.model`` prints: the modes, the undamped
    frequencies and the largest |lambda|."""
    from rail_env.integrator import ACCURATE_RATE_STEP

    rows = [
        f"{'mode':<44}{'f_n (Hz)':>9}{'f_d (Hz)':>10}{'zeta':>7}  {'eigenvalue (1/s)':<24}"
        "kinetic energy: coach / frame / wheelset"
    ]
    for mode in model.modes():
        lam = mode.eigenvalue
        real = round(lam.real, 3) + 0.0  # no "-0.000" for an undamped mode
        value = f"{real:.3f} +/- {lam.imag:.3f}j" if lam.imag else f"{real:.3f}"
        shares = " / ".join(f"{100 * share:.1f} %" for share in mode.energy_shares)
        rows.append(
            f"{mode.name:<44}{mode.natural_frequency:>9.3f}{mode.damped_frequency:>10.3f}"
            f"{round(mode.damping_ratio, 3) + 0.0:>7.3f}  {value:<24}{shares}"
        )
    undamped = ", ".join(f"{f:.3f}" for f in model.undamped_frequencies())
    static = ", ".join(
        f"{name} {1000 * value:.2f} mm" for name, value in model.params.static_deflections.items()
    )
    fastest = float(np.max(np.abs(model.eigenvalues)))
    rows += [
        "f_n = |lambda| / 2 pi, f_d = Im lambda / 2 pi, zeta = -Re lambda / |lambda|",
        f"without the dampers (C = 0): {undamped} Hz",
        f"static deflections under the weight each spring carries: {static}; wheel load "
        f"{model.params.static_wheel_load / 1000:.1f} kN",
        f"largest |lambda|: {fastest:.1f} 1/s; an RK4 sub-step h of at most "
        f"{1000 * ACCURATE_RATE_STEP / fastest:.3g} ms keeps |lambda| h <= "
        f"{ACCURATE_RATE_STEP:g}, as the envs' default does (RK4 is unstable above "
        f"|lambda| h = 2.78: h = {1000 * 2.78 / fastest:.3g} ms)",
    ]
    return "\n".join(rows)


@warnings_said_once("python -m rail_env.model")
def main(argv: list[str] | None = None) -> list[Mode]:
    """``python -m rail_env.model``: the passive bogie's modes, for Table I's values or
    others given with ``--set``."""
    import argparse
    import dataclasses
    import json

    from rail_env.files import escape_unencodable_output

    parser = argparse.ArgumentParser(
        prog="python -m rail_env.model",
        description="The modes of the passive quarter bogie (natural and damped "
        "frequencies, damping ratios, eigenvalues, where each mode's energy lies), for "
        "the paper's Table I or parameters changed with --set.",
    )
    add_set_argument(parser)
    parser.add_argument("--json", action="store_true", help="print the modes as JSON")
    args = parser.parse_args(argv)
    params = params_of_set(parser, args)
    model = QuarterBogieModel(params)
    try:
        modes = model.modes()
    except ValueError as exc:
        parser.error(f"--set: {exc}")
    if args.json:
        print(
            json.dumps(
                {
                    "params": dataclasses.asdict(params),
                    "modes": [mode.as_dict() for mode in modes],
                    "undamped_frequencies_hz": model.undamped_frequencies().tolist(),
                    "static_deflections_m": params.static_deflections,
                },
                indent=2,
            )
        )
        return modes
    escape_unencodable_output()
    changed = params.changed_text()
    print(f"Modes of the passive quarter bogie ({changed or 'the paper: Table I'})")
    print(modes_table(model))
    return modes


if __name__ == "__main__":
    from rail_env.files import run_command

    run_command(main)
