"""The whole suspension as one ODE: bogie masses plus actuator states.

:class:`SuspensionSystem` wires a :class:`~rail_env.model.QuarterBogieModel` and one
actuator per suspension that a placement equips into::

    z  = [u1, u2, u3, u1', u2', u3', actuator states ...]
    z' = A z + b_t t + B_u u + g(z)

with ``t`` the track level (m), ``u`` the normalised commands in [-1, 1] and ``g`` the
nonlinear part (the hydraulic orifice flow; zero otherwise). Forces and accelerations
are linear outputs of ``(z, u, t)``.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rail_env.actuators import Actuator, check_actuator_options, make_actuator
from rail_env.model import N_STATE, STATE_NAMES, QuarterBogieModel, check_placement
from rail_env.params import BogieParams, SuspensionLimits, is_number

COACH_ACCEL_ROW = 3  # index of u1'' among the state rates


class SuspensionSystem:
    """Bogie plus actuators as one (mostly) linear ODE.

    Parameters
    ----------
    params : BogieParams
    placement : {"secondary", "primary", "both"}
    actuator : {"ideal", "lag", "hydraulic"}
        Kind of every actuator of the placement.
    limits : SuspensionLimits
        Gives each actuator's force limit.
    actuator_options : dict, optional
        Extra keyword arguments of the actuator class (e.g. ``time_constant``).
    bump_stops : bool
        Model the bump stops: once a suspension's stroke exceeds its clearance
        (``limits``), a spring of ``limits.bump_stop_stiffness`` pushes back. This is
        the only nonlinearity of the mechanics; the integrator's fast linear path is
        exact while no stop is touched and falls back to stage-by-stage RK4 when one is.

    Examples
    --------
    >>> from rail_env.system import SuspensionSystem
    >>> sys = SuspensionSystem(placement="both", actuator="lag")
    >>> sys.n_states, sys.n_commands
    (8, 2)
    """

    def __init__(
        self,
        params: BogieParams | None = None,
        placement: str = "secondary",
        actuator: str = "ideal",
        limits: SuspensionLimits | None = None,
        actuator_options: dict[str, float] | None = None,
        bump_stops: bool = False,
    ) -> None:
        self.params = params if params is not None else BogieParams()
        self.limits = limits if limits is not None else SuspensionLimits()
        for name, value, kind in (
            ("params", self.params, BogieParams),
            ("limits", self.limits, SuspensionLimits),
        ):
            if not isinstance(value, kind):
                raise TypeError(f"{name} must be a {kind.__name__}, got {type(value).__name__}")
        if not isinstance(bump_stops, bool):
            raise ValueError(f"bump_stops must be True or False, got {bump_stops!r}")
        self.placement = check_placement(placement)
        self.actuator_kind = actuator
        self.model = QuarterBogieModel(self.params)
        options = check_actuator_options(
            actuator, {} if actuator_options is None else actuator_options
        )
        across = ("secondary", "primary") if placement == "both" else (placement,)
        self.actuators: tuple[Actuator, ...] = tuple(
            make_actuator(actuator, a, f, **options)
            for a, f in zip(across, self.limits.force_max(placement), strict=True)
        )
        # Where each actuator's states sit in z.
        self.actuator_slices: list[slice] = []
        start = N_STATE
        for act in self.actuators:
            self.actuator_slices.append(slice(start, start + act.n_states))
            start += act.n_states
        self.n_states = start
        self.n_commands = len(self.actuators)
        self.bump_stops = bool(bump_stops)
        # (upper mass, lower mass, clearance) of the secondary and the primary suspension.
        self.stop_geometry = (
            (0, 1, self.limits.secondary_clearance),
            (1, 2, self.limits.primary_clearance),
        )
        masses = (self.params.coach_mass, self.params.frame_mass, self.params.wheelset_mass)
        self._inv_mass = tuple(1.0 / m for m in masses)
        self._nonlinear = [
            (act, sl)
            for act, sl in zip(self.actuators, self.actuator_slices, strict=True)
            if not act.is_linear
        ]
        self._masses = np.array(masses)
        self._stop_distribution = np.array([[1.0, 0.0], [-1.0, 1.0], [0.0, -1.0]])
        self._build()

    def _build(self) -> None:
        n, m = self.n_states, self.n_commands
        b_force = self.model.force_matrix(self.placement)  # (6, m)
        a = np.zeros((n, n))
        b_u = np.zeros((n, m))
        a[:N_STATE, :N_STATE] = self.model.state_matrix
        self.force_state = np.zeros((m, n))  # F = force_state @ z + force_cmd * u
        self.force_cmd = np.zeros(m)
        for i, (act, sl) in enumerate(zip(self.actuators, self.actuator_slices, strict=True)):
            a_act, a_mech, b_cmd, c, d = act.matrices()
            a[sl, sl] = a_act
            a[sl, :N_STATE] = a_mech
            b_u[sl, i] = b_cmd
            self.force_state[i, sl] = c
            self.force_cmd[i] = d
        # The forces act on the masses.
        a[:N_STATE] += b_force @ self.force_state
        b_u[:N_STATE] += b_force * self.force_cmd
        b_t = np.zeros(n)
        b_t[:N_STATE] = self.model.track_matrix
        self.state_matrix, self.command_matrix, self.track_vector = a, b_u, b_t

    @property
    def state_names(self) -> tuple[str, ...]:
        names = list(STATE_NAMES)
        for act in self.actuators:
            names += [f"{act.across}_{s}" for s in act.state_names]
        return tuple(names)

    @cached_property
    def is_linear(self) -> bool:
        return all(act.is_linear for act in self.actuators)

    @cached_property
    def fastest_rate(self) -> float:
        """Largest eigenvalue magnitude of the linear part, 1/s."""
        return float(np.max(np.abs(np.linalg.eigvals(self.state_matrix))))

    @cached_property
    def contact_rate(self) -> float:
        """Largest eigenvalue magnitude of the linear part with one or both bump stops in
        contact (their spring across the suspension), 1/s; :attr:`fastest_rate` without
        the stops."""
        if not self.bump_stops:
            return self.fastest_rate
        rates = []
        for engaged in ((0,), (1,), (0, 1)):
            a = self.state_matrix.copy()
            for k in engaged:
                upper, lower, _ = self.stop_geometry[k]
                for mass, sign in ((upper, -1.0), (lower, 1.0)):
                    pull = sign * self.limits.bump_stop_stiffness * self._inv_mass[mass]
                    a[3 + mass, upper] += pull
                    a[3 + mass, lower] -= pull
            rates.append(np.max(np.abs(np.linalg.eigvals(a))))
        return float(max(rates))

    def rates(self, z: NDArray, track_level: NDArray, cmd: NDArray) -> NDArray[np.float64]:
        """z' for states ``(N, n)``, track levels ``(N,)`` and clipped commands ``(N, m)``."""
        dz = z @ self.state_matrix.T + track_level[:, None] * self.track_vector
        dz += cmd @ self.command_matrix.T
        return self.add_nonlinear(dz, z, self.bump_stops)

    def add_nonlinear(self, dz: NDArray, z: NDArray, stops: bool = True) -> NDArray:
        """Add g(z) to the linear rates ``dz`` (in place); the bump stops only if ``stops``."""
        for act, sl in self._nonlinear:
            act.add_nonlinear_rate(dz[:, sl], z[:, sl])
        if stops and self.bump_stops:
            forces = self.stop_forces(z)
            for k, (upper, lower, _) in enumerate(self.stop_geometry):
                dz[:, 3 + upper] += forces[:, k] * self._inv_mass[upper]
                dz[:, 3 + lower] -= forces[:, k] * self._inv_mass[lower]
        return dz

    def strokes(self, z: ArrayLike) -> NDArray[np.float64]:
        """Secondary (coach - frame) and primary (frame - wheel) strokes, m, ``(..., 2)``."""
        z = np.asarray(z)
        return np.stack([z[..., 0] - z[..., 1], z[..., 1] - z[..., 2]], axis=-1)

    def stop_penetration(self, z: ArrayLike) -> NDArray[np.float64]:
        """Signed depth beyond each suspension's clearance, m, ``(..., 2)`` (0 if clear)."""
        s = self.strokes(z)
        clearance = np.array([g[2] for g in self.stop_geometry])
        return np.sign(s) * np.maximum(np.abs(s) - clearance, 0.0)

    def stop_forces(self, z: ArrayLike) -> NDArray[np.float64]:
        """Bump-stop force across each suspension, N (+ pushes the masses apart)."""
        if not self.bump_stops:
            return np.zeros((*np.shape(z)[:-1], 2))
        return -self.limits.bump_stop_stiffness * self.stop_penetration(z)

    def clip_state(self, z: NDArray) -> NDArray:
        """Project actuator states into their physical range (in place)."""
        for act, sl in self._nonlinear:
            act.clip_state(z[:, sl])
        return z

    def forces(self, z: ArrayLike, cmd: ArrayLike) -> NDArray[np.float64]:
        """Actuator forces, N, shape ``(..., m)``, for states and commands (clipped)."""
        return np.asarray(z) @ self.force_state.T + self.force_cmd * np.clip(cmd, -1.0, 1.0)

    def accelerations(self, z: ArrayLike, cmd: ArrayLike, track_level: ArrayLike) -> NDArray:
        """``[u1'', u2'', u3'']``, m/s², shape ``(..., 3)``."""
        z = np.asarray(z, dtype=float)
        acc = self.model.accelerations(
            z[..., :N_STATE], self.forces(z, cmd), track_level, self.placement
        )
        return acc + self.stop_accelerations(z) if self.bump_stops else acc

    def stop_accelerations(self, z: ArrayLike) -> NDArray[np.float64]:
        """Part of ``[u1'', u2'', u3'']`` due to the bump stops, m/s², ``(..., 3)``."""
        return self.stop_forces(z) @ (self._stop_distribution / self._masses[:, None]).T

    def initial_state(self, batch: int = 1) -> NDArray[np.float64]:
        """Static equilibrium on a level track (all zeros), shape ``(batch, n)``."""
        return np.zeros((batch, self.n_states))

    def held_command_accelerations(
        self,
        states: ArrayLike,
        commands: ArrayLike,
        levels: ArrayLike,
        dt: float,
    ) -> NDArray[np.float64]:
        """``[u1'', u2'', u3'']`` between the control instants of a linear system, m/s².

        Control step ``k`` starts from ``states[k]`` (``(K, n)``) and holds
        ``commands[k]`` (``(K, m)``, clipped to [-1, 1]); ``levels[k]`` (``(K, R + 1)``)
        are the track's levels at ``R + 1`` even instants from its start to its end, the
        track taken as linear between them. The result, ``(K, R, 3)``, holds the
        accelerations at the ``R`` instants after its start, the last at its end: the
        exact solution (matrix exponentials of the system with its inputs as states).
        A record at the control instants folds back what a command stepping each ``dt``
        puts above ``1 / (2 dt)``; this one, ``R`` times denser, only what lies above
        ``R / (2 dt)``.

        Raises
        ------
        ValueError
            If the system is not linear (the hydraulic servo), or the shapes disagree.

        Examples
        --------
        A held force of 12 kN between the 8 t coach at rest and its frame: the coach's
        acceleration jumps to 12 kN / 8 t = 1.5 m/s², then falls within the step as the
        light frame moves away and the secondary damper answers (every 0.1 ms):

        >>> import numpy as np
        >>> from rail_env.system import SuspensionSystem
        >>> sys = SuspensionSystem(placement="secondary", actuator="ideal")
        >>> at_rest, level = np.zeros((1, 6)), np.zeros((1, 101))
        >>> acc = sys.held_command_accelerations(at_rest, [[1.0]], level, 0.01)
        >>> acc.shape, round(float(acc[0, 0, 0]), 2), round(float(acc[0, -1, 0]), 2)
        ((1, 100, 3), 1.47, 0.35)
        """
        from scipy.linalg import expm

        if not self.is_linear:
            raise ValueError(
                "held_command_accelerations needs a linear system (ideal or lag actuators); "
                f"this one's {self.actuator_kind!r} actuator is not"
            )
        if not (is_number(dt) and dt > 0):
            raise ValueError(f"dt must be a control period > 0 s, got {dt!r}")
        z = np.asarray(states, dtype=float)
        u = np.clip(np.asarray(commands, dtype=float), -1.0, 1.0)
        t = np.asarray(levels, dtype=float)
        n, m = self.n_states, self.n_commands
        if z.ndim != 2 or z.shape[1] != n or u.shape != (len(z), m) or t.ndim != 2:
            raise ValueError(
                f"states must be (K, {n}), commands (K, {m}) and levels (K, R + 1); got "
                f"{z.shape}, {u.shape} and {t.shape}"
            )
        if t.shape[0] != len(z) or t.shape[1] < 2:
            raise ValueError(
                f"levels must be (K, R + 1) with K = {len(z)} and R >= 1, got {t.shape}"
            )
        per_step = t.shape[1] - 1
        h = float(dt) / per_step
        # Augmented state [z, u, t, t']: u and t' held, t rising at t' over each sub-step.
        size = n + m + 2
        aug = np.zeros((size, size))
        aug[:n, :n], aug[:n, n : n + m], aug[:n, n + m] = (
            self.state_matrix,
            self.command_matrix,
            self.track_vector,
        )
        aug[n + m, n + m + 1] = 1.0
        step = expm(aug * h)
        rows = slice(COACH_ACCEL_ROW, COACH_ACCEL_ROW + 3)
        out = np.empty((len(z), per_step, 3))
        x = z.copy()
        for j in range(per_step):
            slope = (t[:, j + 1] - t[:, j]) / h
            full = np.concatenate([x, u, t[:, j : j + 1], slope[:, None]], axis=1)
            x = (full @ step.T)[:, :n]
            out[:, j] = (
                x @ self.state_matrix[rows].T
                + u @ self.command_matrix[rows].T
                + t[:, j + 1 : j + 2] * self.track_vector[rows]
            )
        return out
