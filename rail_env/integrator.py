"""Fixed-step classical RK4 over the whole suspension, batched over N systems.

One *control step* of length ``dt`` holds the commands and is split into ``substeps``
RK4 sub-steps of length ``h = dt / substeps``. The track level is evaluated at every
RK4 stage time: at ``t0 + j h / 2`` for ``j = 0 .. 2 substeps``.

Speed. For a linear system (ideal or lag actuators) one control step of RK4 is a
linear map of (state, filter state, the ``2 substeps + 1`` track levels, commands).
:class:`RK4Integrator` builds that map once, by running the very same sub-step code on
unit vectors, and then advances N systems with one matrix product: the result is
RK4's to rounding, whatever the number of sub-steps. The hydraulic actuator and
bump-stop contact are nonlinear: those steps, and the split sub-steps of a track step
(below), run the same scheme stage by stage, as a compiled loop
(:mod:`rail_env.compiled_rk4`).

Sub-step. By default ``substeps`` is derived from the fastest eigenvalue so that
``|lambda| h <= 0.07`` (error about 1e-6 of a unit step for the bogie); a user value
with ``|lambda| h > 0.3`` is rejected (RK4 is stable up to 2.78 but no longer accurate).
In bump-stop contact the stop's spring makes the system faster (477 1/s against 264
for the default 58 MN/m stops): a stop so stiff that RK4 would be unstable there is
rejected with the sub-steps it needs.

Track samples. The envs feed the track as its level at ``track_samples + 1`` instants
per control step (every ``dt / track_samples``, 1 ms or less), linear in between:
:attr:`RK4Integrator.sample_map` is the control-step map in those inputs (11 instead
of the 77 stage levels at the default 10 ms control step). A random profile is itself
linear between points 1-4 ms apart at rail speeds; its shortest wave (1.5 m) at
40 m/s loses 0.2 % to the 1 ms interpolation.

Track discontinuities (a step) inside a control step are integrated by splitting the
sub-step at the discontinuity, with the level's left limit at the end of the piece.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from rail_env.comfort import WeightingFilter
from rail_env.compiled_rk4 import (
    NonlinearTerms,
    regular_pieces,
    run_pieces,
    run_regular,
    run_servo_energy,
    system_args,
)
from rail_env.system import COACH_ACCEL_ROW, SuspensionSystem

ACCURATE_RATE_STEP = 0.07  # |lambda| h of the default sub-step
MAX_RATE_STEP = 0.3  # largest |lambda| h accepted
STABLE_RATE_STEP = 2.78  # RK4 is stable to |lambda| h = 2.78 (2.83 on the imaginary axis)
CONTACT_RATE_STEP = 2.0  # what the sub-steps asked for in contact come to, with margin
# The linear control step's map has a column per track level at the 2 x substeps + 1
# stage times, built from that many unit vectors: 1000 sub-steps are a 2,000-square
# identity (32 MB) run through them all. dt = 0.1 s takes about 400 by default.
MAX_SUBSTEPS = 1000
# Bump-stop contact is checked on the strokes at sub-step ends this far apart at most:
# a contact lasts at least half a period of the stop mode (~10 ms), so none is missed.
STROKE_CHECK_SPACING = 1e-3  # s
TRACK_SAMPLE_SPACING = 1e-3  # s, longest spacing of the track samples the envs feed


class TrackLike(Protocol):
    """What the integrator needs of a track."""

    @property
    def breakpoints(self) -> tuple[float, ...]: ...

    def level(self, t: NDArray[np.float64], left: bool = False) -> NDArray[np.float64]: ...


@dataclass
class StepResult:
    """Outcome of one control step for a batch."""

    state: NDArray[np.float64]  # (N, n)
    filter_state: NDArray[np.float64]  # (N, n_filter)
    weighted_accel: NDArray[np.float64]  # (N,) weighted coach accel at the end, m/s²
    # (N, 2 x checks) when recorded: secondary and primary stroke over their clearance
    stroke_ratios: NDArray[np.float64] | None = None


def _interpolation_matrix(knots: NDArray, at: NDArray) -> NDArray[np.float64]:
    """``P`` with ``P @ f(knots)`` the piecewise-linear interpolant of ``f`` at ``at``."""
    eye = np.eye(knots.size)
    return np.stack([np.interp(at, knots, eye[k]) for k in range(knots.size)], axis=1)


def default_substeps(dt: float, fastest_rate: float) -> int:
    """Sub-steps per control step so that ``|lambda| h <= 0.07``."""
    return max(1, math.ceil(dt * fastest_rate / ACCURATE_RATE_STEP - 1e-9))


class RK4Integrator:
    """Advance a :class:`SuspensionSystem` by control steps of ``dt`` seconds.

    Parameters
    ----------
    system : SuspensionSystem
    dt : float
        Control period, s (commands are held over it).
    substeps : int, optional
        RK4 sub-steps per control period. Default: derived from the fastest eigenvalue.
    weighting : {"Wk", "Wb", "Sperling"} or None
        If given, the coach acceleration is sampled at every sub-step end and passed
        through a streaming :class:`~rail_env.comfort.WeightingFilter` at ``1/h`` Hz.
    compiled_map : bool
        Build the linear control-step :attr:`map` with the compiled RK4 step instead of
        the NumPy one: equal to rounding (1e-12), about 1.3 ms faster (0.75 against
        1.8-2.4 ms for the default bogie, here). The envs use it for each
        episode's drawn bogie (``randomize_params``); the nominal bogie keeps the NumPy
        map, so its runs repeat bit for bit.

    Examples
    --------
    >>> import numpy as np
    >>> from rail_env.system import SuspensionSystem
    >>> from rail_env.integrator import RK4Integrator
    >>> integ = RK4Integrator(SuspensionSystem(), dt=0.005)
    >>> integ.substeps
    19
    >>> z = np.zeros((1, 6))
    >>> levels = np.full((1, integ.n_levels), 0.01)  # 10 mm of track from t = 0
    >>> res = integ.step(z, np.zeros((1, 1)), levels)
    >>> bool(res.state[0, 2] > 0)  # the wheel rises
    True
    """

    def __init__(
        self,
        system: SuspensionSystem,
        dt: float,
        substeps: int | None = None,
        weighting: str | None = "Wk",
        compiled_map: bool = False,
    ) -> None:
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a finite control period > 0 s, got {dt!r}")
        rate = system.fastest_rate
        given = substeps is not None
        if substeps is None:
            substeps = default_substeps(dt, rate)
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
        if substeps > MAX_SUBSTEPS:
            count = f"{substeps:,}" if substeps < 10**12 else f"{float(substeps):.3g}"
            why = (
                "asked for"
                if given
                else f"for the fastest eigenvalue |lambda| = {rate:.3g} 1/s at |lambda| h <= "
                f"{ACCURATE_RATE_STEP} (a fast actuator or a stiff spring sets it)"
            )
            raise ValueError(
                f"{count} sub-steps per control step (dt = {dt:g} s, h = "
                f"{dt / substeps * 1e3:.3g} ms), {why}, are more than the {MAX_SUBSTEPS} "
                "allowed: the control step's map would not fit in memory; use a shorter dt"
                + (" or fewer sub-steps" if given else " or a slower system")
            )
        h = dt / substeps
        if rate * h > MAX_RATE_STEP:
            raise ValueError(
                f"sub-step h = {h * 1e3:.3g} ms is too long for the fastest eigenvalue "
                f"|lambda| = {rate:.1f} 1/s: |lambda| h = {rate * h:.2f} > {MAX_RATE_STEP} "
                f"(RK4 inaccurate; unstable above 2.78). Use substeps >= "
                f"{math.ceil(dt * rate / MAX_RATE_STEP)} (default {default_substeps(dt, rate)})"
            )
        contact = system.contact_rate
        if contact * h > STABLE_RATE_STEP:  # brief and penalised: stable is enough there
            needed = math.ceil(dt * contact / CONTACT_RATE_STEP)
            raise ValueError(
                f"bump_stop_stiffness {system.limits.bump_stop_stiffness:g} N/m: with a stop "
                f"in contact the fastest mode is |lambda| = {contact:.0f} 1/s, and at the "
                f"sub-step h = {h * 1e3:.3g} ms |lambda| h = {contact * h:.2f} is past RK4's "
                f"stability ({STABLE_RATE_STEP}): the state would blow up at the first "
                f"contact. Use substeps >= {needed} (dt = {dt:g} s), a softer stop, or "
                "bump_stops=False"
            )
        self.system = system
        self.dt = float(dt)
        self.substeps = substeps
        self.h = h
        self.n_levels = 2 * substeps + 1
        self.stage_offsets = np.arange(self.n_levels) * (h / 2.0)
        self.filter_matrices: tuple[NDArray, NDArray, NDArray, float]
        if weighting is not None:
            self.filter_matrices = WeightingFilter(weighting, fs=1.0 / h).state_space()
        else:
            self.filter_matrices = (np.zeros((0, 0)), np.zeros(0), np.zeros(0), 0.0)
        self.weighting = weighting
        self.n_filter = self.filter_matrices[0].shape[0]
        self._clearance = np.array([g[2] for g in system.stop_geometry])
        # Checked after these sub-steps (and at the start): evenly spread, <= 1 ms apart.
        n_gaps = math.ceil(self.dt / STROKE_CHECK_SPACING - 1e-9)
        self.stroke_checks = frozenset(
            int(j) for j in np.unique(np.round(np.linspace(0, substeps, n_gaps + 1)))[1:]
        )
        n_checks = 1 + len(self.stroke_checks)
        self.n_stroke_ratios = 2 * n_checks  # recorded per control step with the stops
        # what the compiled step needs of the system, the filter and the stroke checks
        check_flags = [int(j + 1 in self.stroke_checks) for j in range(substeps)]
        terms = NonlinearTerms.of(system)
        self._kernel_args = system_args(terms, self.filter_matrices, np.array(check_flags))
        self._servos = terms.servos  # the hydraulic actuators' rows, for servo_energy
        self._map = None if not system.is_linear else self._build_map(compiled_map)
        self.track_samples = max(1, math.ceil(self.dt / TRACK_SAMPLE_SPACING - 1e-9))
        self.sample_offsets = np.linspace(0.0, self.dt, self.track_samples + 1)
        self.sample_to_stage = _interpolation_matrix(self.sample_offsets, self.stage_offsets)
        self._sample_map = None
        if self._map is not None:
            lv = slice(self.system.n_states + self.n_filter, -self.system.n_commands)
            self._sample_map = np.hstack(
                [
                    self._map[:, : lv.start],
                    self._map[:, lv] @ self.sample_to_stage,
                    self._map[:, lv.stop :],
                ]
            )

    # -- the one sub-step routine -------------------------------------------------
    def _substep(
        self,
        z: NDArray,
        h: float,
        l0: NDArray,
        lm: NDArray,
        l1: NDArray,
        cmd: NDArray,
        drive: NDArray,
        stops: bool,
    ) -> NDArray:
        """One classical RK4 step of length ``h``; ``drive = cmd @ B_u.T`` precomputed.

        The actuators' nonlinearity is always applied; the bump stops only if ``stops``.
        """
        system = self.system
        a_t = system.state_matrix.T
        b_t = system.track_vector
        nonlinear = not system.is_linear or stops

        def f(x: NDArray, level: NDArray) -> NDArray:
            dx = x @ a_t + level[:, None] * b_t + drive
            return system.add_nonlinear(dx, x, stops) if nonlinear else dx

        k1 = f(z, l0)
        k2 = f(z + (0.5 * h) * k1, lm)
        k3 = f(z + (0.5 * h) * k2, lm)
        k4 = f(z + h * k3, l1)
        z = z + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return system.clip_state(z) if nonlinear else z

    def _sample_filter(
        self, w: NDArray, z: NDArray, level: NDArray, drive: NDArray, stops: bool
    ) -> tuple[NDArray, NDArray]:
        """Feed the coach acceleration at this instant to the weighting filter."""
        fa, fb, fc, fd = self.filter_matrices
        s = self.system
        accel = z @ s.state_matrix[COACH_ACCEL_ROW] + level * s.track_vector[COACH_ACCEL_ROW]
        accel = accel + drive[:, COACH_ACCEL_ROW]
        if stops:
            accel = accel + s.stop_forces(z)[:, 0] / s.params.coach_mass
        y = w @ fc + fd * accel
        return w @ fa.T + accel[:, None] * fb, y

    def _run(
        self,
        z: NDArray,
        w: NDArray,
        cmd: NDArray,
        pieces: list[list[tuple[float, NDArray, NDArray, NDArray]]],
        stops: bool,
        record_strokes: bool = False,
    ) -> StepResult:
        """Integrate sub-step by sub-step; each sub-step is a list of (h, l0, lm, l1) pieces.

        ``stops``: apply the bump-stop forces. ``record_strokes``: keep the strokes over
        their clearances at the start and after the :attr:`stroke_checks` sub-steps, for
        contact detection.
        """
        drive = cmd @ self.system.command_matrix.T
        y = np.zeros(z.shape[0])
        inverse = 1.0 / self._clearance
        strokes = [self.system.strokes(z) * inverse] if record_strokes else []
        for j, sub in enumerate(pieces):
            for h, l0, lm, l1 in sub:
                z = self._substep(z, h, l0, lm, l1, cmd, drive, stops)
            if self.n_filter:
                w, y = self._sample_filter(w, z, sub[-1][3], drive, stops)
            if record_strokes and (j + 1) in self.stroke_checks:
                strokes.append(self.system.strokes(z) * inverse)
        result = StepResult(z, w, y)
        if record_strokes:
            result.stroke_ratios = np.concatenate(strokes, axis=1)
        return result

    def _regular_pieces(
        self, levels: NDArray
    ) -> list[list[tuple[float, NDArray, NDArray, NDArray]]]:
        return [
            [(self.h, levels[:, 2 * j], levels[:, 2 * j + 1], levels[:, 2 * j + 2])]
            for j in range(self.substeps)
        ]

    def _build_map(self, compiled: bool = False) -> NDArray[np.float64]:
        """The control-step map of a linear system, from unit vectors through ``_run``
        (or, if ``compiled``, its compiled twin: equal to rounding, 2-3 times as fast)."""
        n, nf, nl, m = self.system.n_states, self.n_filter, self.n_levels, self.system.n_commands
        basis = np.eye(n + nf + nl + m)
        z, w = basis[:, :n], basis[:, n : n + nf]
        levels, cmd = basis[:, n + nf : n + nf + nl], basis[:, n + nf + nl :]
        stops = self.system.bump_stops
        if compiled:
            res = StepResult(*run_regular(self._kernel_args, self.h, z, w, cmd, levels, False))
        else:
            res = self._run(z, w, cmd, self._regular_pieces(levels), False, record_strokes=stops)
        # Columns: inputs; rows: [z_next, w_next, y, stroke ratios (start, checks) if stops].
        outputs = [res.state, res.filter_state, res.weighted_accel[:, None]]
        if stops:
            assert res.stroke_ratios is not None  # recorded: record_strokes=stops
            outputs.append(res.stroke_ratios)
        return np.hstack(outputs).T.copy()

    # -- public API ----------------------------------------------------------------
    def initial_filter_state(self, batch: int = 1) -> NDArray[np.float64]:
        return np.zeros((batch, self.n_filter))

    def step(
        self,
        z: NDArray,
        cmd: NDArray,
        levels: NDArray,
        w: NDArray | None = None,
    ) -> StepResult:
        """Advance N systems by one control step.

        Parameters
        ----------
        z : ndarray, shape (N, n)
            States.
        cmd : ndarray, shape (N, m)
            Normalised commands (clipped to [-1, 1] here).
        levels : ndarray, shape (N, 2 substeps + 1)
            Track level at ``t0 + stage_offsets``, m. A discontinuity strictly inside
            the step is *not* resolved here: use :meth:`step_track` for that.
        w : ndarray, shape (N, n_filter), optional
            Weighting filter states (zeros if omitted).
        """
        cmd = np.clip(cmd, -1.0, 1.0)
        if w is None:
            w = self.initial_filter_state(z.shape[0])
        if self._map is None:
            # Hydraulics: stage by stage (compiled), without the stops unless a stroke reaches one.
            result = self._run_compiled(z, w, cmd, levels, False)
            assert result.stroke_ratios is not None  # the compiled step always records them
            checks = result.stroke_ratios
        else:
            out = np.hstack([z, w, levels, cmd]) @ self._map.T
            n, nf = self.system.n_states, self.n_filter
            result = StepResult(out[:, :n], out[:, n : n + nf], out[:, n + nf])
            checks = out[:, n + nf + 1 :]
        if self.system.bump_stops:
            # Exact while no stop is touched; rows that touch one are redone with the stops.
            rows = self.touched_rows(checks)
            if rows.size:
                redo = self.step_nonlinear(z[rows], cmd[rows], levels[rows], w[rows])
                result.state[rows] = redo.state
                result.filter_state[rows] = redo.filter_state
                result.weighted_accel[rows] = redo.weighted_accel
        return result

    @property
    def map(self) -> NDArray[np.float64] | None:
        """Control-step map of a linear system: ``[z, w, levels, cmd] -> [z', w', y, ratios]``.

        ``y`` is the weighted coach acceleration at the end of the step; ``ratios`` are
        the two strokes over their clearances at the start and after each of the
        :attr:`stroke_checks` sub-steps (bump stops only).
        None for a nonlinear system.
        """
        return self._map

    @property
    def kernel_args(self) -> tuple[Any, ...]:
        """What :mod:`rail_env.compiled_rk4`'s RK4 kernels take after ``use_stops``
        (:func:`~rail_env.compiled_rk4.system_args`)."""
        return self._kernel_args

    @property
    def sample_map(self) -> NDArray[np.float64] | None:
        """:attr:`map` with the track given at ``t0 + sample_offsets`` instead of the stages."""
        return self._sample_map

    def stage_levels(self, samples: NDArray) -> NDArray[np.float64]:
        """Levels at the stage times, ``(N, n_levels)``, from the track samples, linear between."""
        return samples @ self.sample_to_stage.T

    def touched_rows(self, stroke_ratios: NDArray) -> NDArray[np.intp]:
        """Rows whose stroke ratios (the first :attr:`n_stroke_ratios` columns) pass 1 in
        size, or are NaN."""
        ratio = np.abs(stroke_ratios[:, : self.n_stroke_ratios])
        if ratio.max() <= 1.0:  # the common case: no contact anywhere, one reduction
            return np.zeros(0, dtype=np.intp)
        return np.nonzero(~(ratio.max(axis=1) <= 1.0))[0]

    def step_nonlinear(self, z: NDArray, cmd: NDArray, levels: NDArray, w: NDArray) -> StepResult:
        """Stage-by-stage RK4 with every nonlinearity (hydraulics, bump stops)."""
        return self._run_compiled(z, w, np.clip(cmd, -1.0, 1.0), levels, self.system.bump_stops)

    def _run_compiled(
        self, z: NDArray, w: NDArray, cmd: NDArray, levels: NDArray, stops: bool
    ) -> StepResult:
        """:meth:`_run` over regular sub-steps, compiled (rail_env.compiled_rk4)."""
        stops = stops and self.system.bump_stops
        args = (self._kernel_args, self.h, z, w, cmd, levels, stops)
        return StepResult(*run_regular(*args, lanes=z.shape[0] > 1))

    def _run_compiled_pieces(
        self,
        z: NDArray,
        w: NDArray,
        cmd: NDArray,
        pieces: tuple[NDArray, NDArray, NDArray, NDArray],
        stops: bool,
    ) -> StepResult:
        """:meth:`_run`, compiled, over ``pieces = (lengths, l0, lm, l1)``, each
        ``(N, substeps, pieces)`` (see :func:`rail_env.compiled_rk4.rk4_control_step`)."""
        stops = stops and self.system.bump_stops
        return StepResult(*run_pieces(self._kernel_args, z, w, cmd, pieces, stops))

    def step_track(
        self,
        z: NDArray,
        cmd: NDArray,
        t0: float | NDArray,
        track: TrackLike | Sequence[TrackLike],
        w: NDArray | None = None,
    ) -> StepResult:
        """Advance N systems by the control step starting at ``t0`` on their track(s).

        ``t0`` is one time or one per system, ``track`` one track for all or one per
        system. Sub-steps that contain a discontinuity of a track are split there, and
        each piece ends on the level's left limit, so a step input is integrated to RK4
        accuracy wherever it falls. All systems go through one batched pass: the pieces
        of each sub-step have per-system lengths, padded with zero-length pieces (which
        leave the state exactly as it is).
        """
        batch = z.shape[0]
        cmd = np.clip(cmd, -1.0, 1.0)
        if w is None:
            w = self.initial_filter_state(batch)
        start, levels_at, inside = self._track_times(batch, t0, track)
        if max(len(b) for b in inside) == 0:
            levels = levels_at(start[:, None] + self.stage_offsets[None, :])
            return self.step(z, cmd, np.ascontiguousarray(levels), w)
        pieces = self._cut_pieces(start, levels_at, inside)
        stops = self.system.bump_stops
        # Without the stops first (cheap); rows that reach a stop are redone with them.
        result = self._run_compiled_pieces(z, w, cmd, pieces, False)
        if stops:
            assert result.stroke_ratios is not None  # the compiled step always records them
            rows = self.touched_rows(result.stroke_ratios)
            if rows.size:
                sub = (pieces[0][rows], pieces[1][rows], pieces[2][rows], pieces[3][rows])
                redo = self._run_compiled_pieces(z[rows], w[rows], cmd[rows], sub, True)
                result.state[rows] = redo.state
                result.filter_state[rows] = redo.filter_state
                result.weighted_accel[rows] = redo.weighted_accel
        result.stroke_ratios = None
        return result

    def _track_times(
        self, batch: int, t0: float | NDArray, track: TrackLike | Sequence[TrackLike]
    ) -> tuple[NDArray, Callable[..., NDArray], list[list[float]]]:
        """Each system's start time, a function giving each system's track level at its
        row of times (``left``: the left limit), and the breakpoints of each system's
        track inside its control step."""
        start = np.broadcast_to(np.asarray(t0, dtype=float), (batch,))
        shared = not isinstance(track, Sequence)
        tracks: list[TrackLike] = list(track) if isinstance(track, Sequence) else [track] * batch
        if len(tracks) != batch:
            raise ValueError(f"got {len(tracks)} tracks for {batch} systems")

        def levels_at(times: NDArray, left: bool = False) -> NDArray:
            """Level of each system's track at its row of ``times``, m."""
            if shared:
                return np.asarray(tracks[0].level(times, left=left), dtype=float)
            return np.stack(
                [np.asarray(tr.level(t, left=left)) for tr, t in zip(tracks, times, strict=True)]
            )

        if shared:  # one track's breakpoints, found for all start times at once
            points = np.asarray(sorted(tracks[0].breakpoints), dtype=float)
            first = np.searchsorted(points, start, side="right")
            last = np.searchsorted(points, start + self.dt + 1e-12, side="right")
            inside = [points[a:b].tolist() for a, b in zip(first, last, strict=True)]
        else:
            inside = [
                sorted(b for b in tr.breakpoints if t < b <= t + self.dt + 1e-12)
                for tr, t in zip(tracks, start, strict=True)
            ]
        return start, levels_at, inside

    def _cut_pieces(
        self, start: NDArray, levels_at: Callable[..., NDArray], inside: list[list[float]]
    ) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """The RK4 pieces ``(lengths, l0, lm, l1)``, each ``(N, substeps, pieces)``, of
        control steps from ``start`` with sub-steps cut at the breakpoints ``inside``;
        a sub-step's pieces past its own cuts have length 0."""
        n_cuts = max(1, max(len(b) for b in inside))
        # cuts[i, j] = [a_j, the breakpoints strictly inside sub-step j, then b_j repeated]
        # for system i; every sub-step takes as many pieces as the most-cut one needs.
        edges = start[:, None] + self.h * np.arange(self.substeps + 1)[None, :]
        a, b = edges[:, :-1, None], edges[:, 1:, None]
        padded = np.array(
            [bp + [start[i] + self.dt] * (n_cuts - len(bp)) for i, bp in enumerate(inside)]
        )[:, None, :]
        inner = np.sort(np.where((padded > a) & (padded < b), padded, b), axis=2)
        n_pieces = 1 + int((inner < b).sum(axis=2).max())  # of the most-cut sub-step
        cuts = np.concatenate([a, inner[:, :, : n_pieces - 1], b], axis=2)
        lo, hi = cuts[..., :-1], cuts[..., 1:]
        return hi - lo, levels_at(lo), levels_at(0.5 * (lo + hi)), levels_at(hi, left=True)

    def servo_energy(
        self,
        z: NDArray,
        cmd: NDArray,
        t0: float | NDArray,
        track: TrackLike | Sequence[TrackLike],
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """The work each hydraulic actuator does on the bogie and the energy it draws
        from its supply over the control steps from ``z`` (N, n), from ``t0``, J.

        Each row is one control step, integrated as the envs integrate it: the track
        fed as its level every :attr:`sample_offsets`, linear in between, and sub-steps
        cut where a step of the track falls in one (:meth:`step_track`); the bump
        stops if the bogie has them. Returns ``(state after the step, work, drawn)``,
        the last two ``(N, m)`` (:func:`~rail_env.compiled_rk4.rk4_servo_energy`).

        Raises
        ------
        ValueError
            If the system has no hydraulic actuator, or ``z`` and ``cmd`` are not its
            states and commands.
        """
        servos = self._servos
        if servos.shape[0] == 0:
            raise ValueError("servo_energy is for hydraulic actuators; this system has none")
        z, cmd = np.asarray(z, dtype=float), np.asarray(cmd, dtype=float)
        n, m = self.system.n_states, self.system.n_commands
        if z.ndim != 2 or z.shape[1] != n or cmd.shape != (z.shape[0], m):
            raise ValueError(
                f"servo_energy takes states (N, {n}) and commands (N, {m}) of this system "
                f"({', '.join(self.system.state_names)}), got {z.shape} and {cmd.shape}"
            )
        batch = z.shape[0]
        start, levels_at, inside = self._track_times(batch, t0, track)
        # as the envs feed the track: its samples, linear between
        samples = levels_at(start[:, None] + self.sample_offsets[None, :])
        pieces = regular_pieces(self.stage_levels(samples), self.h)  # (N, substeps, 1)
        plain = np.array([len(b) == 0 for b in inside])
        if not plain.all():  # rows whose step holds a track step: cut there (step_track)
            cut = self._cut_pieces(start, levels_at, inside)
            for piece, regular in zip(cut, pieces, strict=True):
                piece[plain] = 0.0
                piece[plain, :, :1] = regular[plain]
            pieces = cut
        cmd = np.clip(cmd, -1.0, 1.0)
        state, energy = run_servo_energy(
            self._kernel_args, servos, z, cmd, pieces, self.system.bump_stops
        )
        m = servos.shape[0]
        return state, energy[:, :m], energy[:, m:]
