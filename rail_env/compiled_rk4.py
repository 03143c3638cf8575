"""The compiled kernels: the nonlinear RK4 control step and the envs' fast paths (Numba).

The hydraulic actuator (orifice flow ``gamma x_v sqrt(P_s - sgn(x_v) P_L)``) and the bump
stops make the bogie nonlinear, so those control steps cannot be one matrix product. This
module runs the very scheme of :meth:`RK4Integrator._run` — classical RK4 sub-steps, the
actuators' nonlinearity at every stage, the pressure projected into ``[-P_s, P_s]``
after every sub-step, the weighting filter sampled at every sub-step end — as one
compiled loop over the systems, with the track given at the stage times; without the
stops, many systems go :data:`LANES` at a time (``rk4_lanes_step``: each system's
states side by side with the others', so the arithmetic runs in vector lanes). The
NumPy ``_run`` stays the reference (and builds the linear maps); tests hold the
kernels equal to it to rounding. The envs' steps do their bookkeeping here too:
loading track samples and commands, spotting stop contact, storing the state, the
outputs and the reward terms (``finish_fast_rows`` after the linear steps' one matrix
product, ``finish_nonlinear_rows`` after the hydraulic RK4).

Numba compiles on first use and caches the machine code beside this file.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from rail_env.actuators import HydraulicActuator
from rail_env.system import COACH_ACCEL_ROW, SuspensionSystem


@dataclass(frozen=True)
class NonlinearTerms:
    """What the compiled step needs of a :class:`SuspensionSystem`, as arrays.

    ``orifices`` rows are ``(spool index, pressure index, gamma, supply pressure)`` of
    each hydraulic actuator, ``servos`` rows its ``(upper mass's velocity index, lower
    mass's velocity index, piston area, alpha)``; ``stops`` rows ``(upper mass, lower
    mass, clearance)``.
    """

    state_matrix: NDArray[np.float64]
    track_vector: NDArray[np.float64]
    command_matrix: NDArray[np.float64]
    orifices: NDArray[np.float64]
    stops: NDArray[np.float64]
    stop_stiffness: float
    inverse_masses: NDArray[np.float64]
    inverse_clearances: NDArray[np.float64]
    servos: NDArray[np.float64]

    @classmethod
    def of(cls, system: SuspensionSystem) -> NonlinearTerms:
        hydraulic = [
            (act, sl)
            for act, sl in zip(system.actuators, system.actuator_slices, strict=True)
            if isinstance(act, HydraulicActuator)  # the one nonlinear actuator
        ]
        orifices = [
            (sl.start, sl.start + 1, act.flow_gain_gamma, act.supply_pressure)
            for act, sl in hydraulic
        ]
        servos = []
        for act, _ in hydraulic:
            row = act.stroke_rate_row()  # +1 at the upper mass's velocity, -1 at the lower's
            servos.append((np.argmax(row), np.argmin(row), act.area, act.alpha))
        p = system.params
        return cls(
            state_matrix=np.ascontiguousarray(system.state_matrix),
            track_vector=np.ascontiguousarray(system.track_vector),
            command_matrix=np.ascontiguousarray(system.command_matrix),
            orifices=np.array(orifices, dtype=float).reshape(-1, 4),
            stops=np.array(system.stop_geometry, dtype=float),
            stop_stiffness=float(system.limits.bump_stop_stiffness),
            inverse_masses=1.0 / np.array([p.coach_mass, p.frame_mass, p.wheelset_mass]),
            inverse_clearances=1.0 / np.array([g[2] for g in system.stop_geometry]),
            servos=np.array(servos, dtype=float).reshape(-1, 4),
        )


@numba.njit(cache=True, fastmath={"reassoc", "contract", "nsz"}, inline="always")
def _orifice_flow(spool, pressure, gamma, supply):
    """The servo's orifice flow term of the load pressure's rate, gamma x_v sqrt(P_s -
    sgn(x_v) P_L), 1/s x Pa (zero once the head is used up)."""
    head = supply - np.sign(spool) * pressure
    return np.sqrt(max(head, 0.0)) * spool * gamma


@numba.njit(cache=True, fastmath={"reassoc", "contract", "nsz"})
def _rates(x, level, drive, a, b, orifices, stops, use_stops, k_stop, inv_mass, out):
    n = x.size
    for r in range(n):
        acc = 0.0
        for c in range(n):
            acc += a[r, c] * x[c]
        out[r] = acc + level * b[r] + drive[r]
    for k in range(orifices.shape[0]):
        i_spool, i_pressure = int(orifices[k, 0]), int(orifices[k, 1])
        gamma, supply = orifices[k, 2], orifices[k, 3]
        out[i_pressure] += _orifice_flow(x[i_spool], x[i_pressure], gamma, supply)
    if use_stops:
        for k in range(stops.shape[0]):
            upper, lower, clearance = int(stops[k, 0]), int(stops[k, 1]), stops[k, 2]
            stroke = x[upper] - x[lower]
            force = -k_stop * np.sign(stroke) * max(abs(stroke) - clearance, 0.0)
            out[3 + upper] += force * inv_mass[upper]
            out[3 + lower] -= force * inv_mass[lower]


@numba.njit(cache=True, fastmath={"reassoc", "contract", "nsz"}, inline="always")
def _drive(b_u, command, out):
    """``out = b_u @ command``: the held commands' part of the rates."""
    for r in range(out.size):
        acc = 0.0
        for c in range(command.size):
            acc += b_u[r, c] * command[c]
        out[r] = acc


@numba.njit(cache=True, fastmath={"reassoc", "contract", "nsz"}, inline="always")
def _rk4_piece(x, h, l0, lm, l1, drive, a, b, orifices, stops, use_stops, k_stop, inv_mass,
               k1, k2, k3, k4, tmp):  # fmt: skip
    """One classical RK4 step of length ``h`` of ``x`` in place, the track at ``l0``,
    ``lm``, ``l1`` (start, middle, end), then ``|P_L| <= P_s`` (clip_state). Leaves the
    stage rates in ``k1`` .. ``k4``."""
    n = x.size
    _rates(x, l0, drive, a, b, orifices, stops, use_stops, k_stop, inv_mass, k1)
    for r in range(n):
        tmp[r] = x[r] + (0.5 * h) * k1[r]
    _rates(tmp, lm, drive, a, b, orifices, stops, use_stops, k_stop, inv_mass, k2)
    for r in range(n):
        tmp[r] = x[r] + (0.5 * h) * k2[r]
    _rates(tmp, lm, drive, a, b, orifices, stops, use_stops, k_stop, inv_mass, k3)
    for r in range(n):
        tmp[r] = x[r] + h * k3[r]
    _rates(tmp, l1, drive, a, b, orifices, stops, use_stops, k_stop, inv_mass, k4)
    for r in range(n):
        x[r] = x[r] + (h / 6.0) * (k1[r] + 2.0 * k2[r] + 2.0 * k3[r] + k4[r])
    for k in range(orifices.shape[0]):
        q, supply = int(orifices[k, 1]), orifices[k, 3]
        x[q] = min(max(x[q], -supply), supply)


@numba.njit(cache=True, fastmath={"reassoc", "contract", "nsz"})
def rk4_control_step(
    z,
    w,
    cmd,
    lengths,
    l0s,
    lms,
    l1s,
    use_stops,
    a,
    b,
    b_u,
    orifices,
    stops,
    k_stop,
    inv_mass,
    inv_clearance,
    fa,
    fb,
    fc,
    fd,
    checks,
    coach_row,
):
    """Advance ``z`` (N, n) and ``w`` (N, nf) by one control step in place.

    Sub-step ``j`` of system ``i`` is the RK4 pieces ``p`` of length ``lengths[i, j, p]``
    with the track at ``l0s``, ``lms``, ``l1s[i, j, p]`` (start, middle, end: left limit);
    zero-length pieces leave the state as it is. ``checks`` (S,) flags the sub-steps
    after which the stroke ratios are recorded. Returns the weighted coach acceleration
    (N,) and the stroke ratios (N, 2 x checks).
    """
    n_rows, n = z.shape
    nf = w.shape[1]
    substeps, n_pieces = lengths.shape[1], lengths.shape[2]
    n_checks = 1
    for j in range(substeps):
        n_checks += checks[j]
    y = np.zeros(n_rows)
    ratios = np.zeros((n_rows, 2 * n_checks))
    drive = np.zeros(n)
    k1, k2, k3, k4 = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
    tmp = np.zeros(n)
    w_new = np.zeros(nf)
    for i in range(n_rows):
        x = z[i]
        _drive(b_u, cmd[i], drive)
        for k in range(stops.shape[0]):
            ratios[i, k] = (x[int(stops[k, 0])] - x[int(stops[k, 1])]) * inv_clearance[k]
        col = 2
        for j in range(substeps):
            l1 = 0.0
            for p in range(n_pieces):
                h = lengths[i, j, p]
                l0, lm, l1 = l0s[i, j, p], lms[i, j, p], l1s[i, j, p]
                if h == 0.0:
                    continue
                _rk4_piece(x, h, l0, lm, l1, drive, a, b, orifices, stops, use_stops, k_stop,
                           inv_mass, k1, k2, k3, k4, tmp)  # fmt: skip
            if nf:
                accel = 0.0
                for c in range(n):
                    accel += a[coach_row, c] * x[c]
                accel = accel + l1 * b[coach_row] + drive[coach_row]
                if use_stops:
                    stroke = x[int(stops[0, 0])] - x[int(stops[0, 1])]
                    depth = np.sign(stroke) * max(abs(stroke) - stops[0, 2], 0.0)
                    accel = accel + (-k_stop * depth) * inv_mass[0]
                out = 0.0
                for c in range(nf):
                    out += w[i, c] * fc[c]
                y[i] = out + fd * accel
                for r in range(nf):
                    acc = 0.0
                    for c in range(nf):
                        acc += w[i, c] * fa[r, c]
                    w_new[r] = acc + accel * fb[r]
                w[i] = w_new
            if checks[j]:
                for k in range(stops.shape[0]):
                    upper, lower = int(stops[k, 0]), int(stops[k, 1])
                    ratios[i, col + k] = (x[upper] - x[lower]) * inv_clearance[k]
                col += 2
    return y, ratios


def system_args(
    terms: NonlinearTerms,
    filter_matrices: tuple[NDArray, NDArray, NDArray, float],
    checks: NDArray[np.int64],
) -> tuple[Any, ...]:
    """The arguments of :func:`rk4_control_step` after ``use_stops``: built once per
    integrator, not per step."""
    fa, fb, fc, fd = filter_matrices
    return (
        terms.state_matrix,
        terms.track_vector,
        terms.command_matrix,
        terms.orifices,
        terms.stops,
        terms.stop_stiffness,
        terms.inverse_masses,
        terms.inverse_clearances,
        np.ascontiguousarray(fa, dtype=np.float64),
        np.ascontiguousarray(fb, dtype=np.float64),
        np.ascontiguousarray(fc, dtype=np.float64),
        float(fd),
        np.ascontiguousarray(checks, dtype=np.int64),
        COACH_ACCEL_ROW,
    )


def _inputs(*arrays: NDArray) -> tuple[NDArray, ...]:
    """C-contiguous float64 copies (the kernel advances ``z`` and ``w`` in place)."""
    return tuple(np.array(x, dtype=np.float64, order="C") for x in arrays)


def run_pieces(
    args: tuple[Any, ...],
    z: NDArray,
    w: NDArray,
    cmd: NDArray,
    pieces: tuple[NDArray, NDArray, NDArray, NDArray],
    stops: bool,
) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """One control step of N systems over ``pieces = (lengths, l0, lm, l1)``, each
    ``(N, substeps, pieces per sub-step)``; ``args`` from :func:`system_args`. Returns
    new ``(z, w, y, stroke ratios)``."""
    z, w, cmd, lengths, l0, lm, l1 = _inputs(z, w, cmd, *pieces)
    y, ratios = rk4_control_step(z, w, cmd, lengths, l0, lm, l1, bool(stops), *args)
    return z, w, y, ratios


def run_regular(
    args: tuple[Any, ...],
    h: float,
    z: NDArray,
    w: NDArray,
    cmd: NDArray,
    levels: NDArray,
    stops: bool,
    lanes: bool = False,
) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """:func:`run_pieces` over regular sub-steps of length ``h``, the track at the stage
    times ``levels`` (N, 2 S + 1): the pieces are made in the compiled call.

    ``lanes`` (without the stops only): :func:`rk4_lanes_step`, the same scheme for
    :data:`LANES` systems at a time, faster for many systems; equal to rounding.
    """
    if lanes and not stops:
        a, b, b_u = args[:3]  # one system for all
        return run_lanes(args, h, z, w, cmd, levels, (a[None], b[None], b_u[None]))
    z, w, cmd, levels = _inputs(z, w, cmd, levels)
    y, ratios = _rk4_regular_step(z, w, cmd, levels, float(h), bool(stops), *args)
    return z, w, y, ratios


def run_lanes(
    args: tuple[Any, ...],
    h: float,
    z: NDArray,
    w: NDArray,
    cmd: NDArray,
    levels: NDArray,
    systems: tuple[NDArray, NDArray, NDArray],
) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """:func:`rk4_lanes_step`, without the stops, for systems that differ only in
    ``systems = (a, b, b_u)``: each system's state matrix, track vector and command
    matrix, stacked (N, ...), or one for all (1, ...). ``args`` (from
    :func:`system_args`) gives the rest. Returns new ``(z, w, y, stroke ratios)``."""
    z, w, cmd, levels = _inputs(z, w, cmd, levels)
    a, b, b_u = (np.ascontiguousarray(x, dtype=np.float64) for x in systems)
    y, ratios = rk4_lanes_step(z, w, cmd, levels, float(h), a, b, b_u, *args[3:])
    return z, w, y, ratios


@numba.njit(cache=True, fastmath={"reassoc", "contract", "nsz"})
def rk4_servo_energy(
    z, cmd, lengths, l0s, lms, l1s, use_stops, a, b, b_u, orifices, stops, k_stop, inv_mass, servos
):
    """The hydraulic actuators' energy over one control step of each row of ``z`` (N, n),
    J, ``(N, 2 m)``; ``z`` is advanced in place by :func:`rk4_control_step`'s sub-steps
    over the same pieces. Columns ``:m``: the work each actuator does on the bogie,
    the integral of ``A P_L (v_upper - v_lower)``; columns ``m:``: the energy its valve
    draws from the supply, the integral of ``P_s |Q|``, ``Q = gamma x_v sqrt(P_s - sgn(x_v)
    P_L) / alpha`` the valve's flow (a four-way valve takes from the supply what it
    passes to the load). Both are summed over the RK4 stages with RK4's weights, as RK4
    integrates a state whose rate they are: fourth order, as the state is."""
    n_rows, n = z.shape
    substeps, n_pieces = lengths.shape[1], lengths.shape[2]
    m = orifices.shape[0]
    out = np.zeros((n_rows, 2 * m))
    drive = np.zeros(n)
    k1, k2, k3, k4 = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
    tmp, x0 = np.zeros(n), np.zeros(n)
    for i in range(n_rows):
        x = z[i]
        _drive(b_u, cmd[i], drive)
        for j in range(substeps):
            for p in range(n_pieces):
                h = lengths[i, j, p]
                if h == 0.0:
                    continue
                for r in range(n):
                    x0[r] = x[r]
                l0, lm, l1 = l0s[i, j, p], lms[i, j, p], l1s[i, j, p]
                _rk4_piece(x, h, l0, lm, l1, drive, a, b, orifices, stops, use_stops, k_stop,
                           inv_mass, k1, k2, k3, k4, tmp)  # fmt: skip
                for s in range(4):  # stage s's state: x0 + c_s h k_s (k_0 unused)
                    c_s = (0.0, 0.5, 0.5, 1.0)[s]
                    weight = h * (1.0, 2.0, 2.0, 1.0)[s] / 6.0
                    slope = k1 if s == 1 else k2 if s == 2 else k3
                    for k in range(m):
                        i_spool, i_pressure = int(orifices[k, 0]), int(orifices[k, 1])
                        up, down = int(servos[k, 0]), int(servos[k, 1])
                        spool = x0[i_spool] + c_s * h * slope[i_spool]
                        pressure = x0[i_pressure] + c_s * h * slope[i_pressure]
                        rate = x0[up] - x0[down] + c_s * h * (slope[up] - slope[down])
                        gamma, supply = orifices[k, 2], orifices[k, 3]
                        flow = _orifice_flow(spool, pressure, gamma, supply) / servos[k, 3]
                        out[i, k] += weight * servos[k, 2] * pressure * rate
                        out[i, m + k] += weight * supply * abs(flow)
    return out


def run_servo_energy(
    args: tuple[Any, ...],
    servos: NDArray[np.float64],
    z: NDArray,
    cmd: NDArray,
    pieces: tuple[NDArray, NDArray, NDArray, NDArray],
    stops: bool,
) -> tuple[NDArray, NDArray]:
    """:func:`rk4_servo_energy` over ``pieces = (lengths, l0, lm, l1)``, each ``(N,
    substeps, pieces per sub-step)``; ``args`` from :func:`system_args`, ``servos`` from
    :class:`NonlinearTerms`. Returns the new ``z`` and the energies, J, ``(N, 2 m)``."""
    z, cmd, lengths, l0, lm, l1 = _inputs(z, cmd, *pieces)
    kernel_args = (*args[:7], servos)  # the system's, then the servos'
    energy = rk4_servo_energy(z, cmd, lengths, l0, lm, l1, bool(stops), *kernel_args)
    return z, energy


LANES = 8  # systems advanced side by side in rk4_lanes_step (two AVX2 vectors)
_FAST = {"reassoc", "contract", "nsz"}  # the kernels' fastmath flags (NaN, Inf kept)


@numba.njit(cache=True, fastmath=_FAST, inline="always")
def _lane_rates(x, levels, col, drive, nz_rows, nz_cols, nz_values, b, orifices, out):
    """:func:`_rates` without the stops for :data:`LANES` systems, ``x`` (n, LANES): the
    state matrices as their nonzero entries (they are sparse; ``nz_values`` (k, LANES),
    one column per system), ``b`` (n, LANES), the track at ``levels[col]``."""
    n = x.shape[0]
    for r in range(n):
        for j in range(LANES):
            out[r, j] = levels[col, j] * b[r, j] + drive[r, j]
    for k in range(nz_rows.size):
        r, c = nz_rows[k], nz_cols[k]
        for j in range(LANES):
            out[r, j] += nz_values[k, j] * x[c, j]
    for k in range(orifices.shape[0]):
        i_spool, i_pressure = int(orifices[k, 0]), int(orifices[k, 1])
        gamma, supply = orifices[k, 2], orifices[k, 3]
        for j in range(LANES):
            out[i_pressure, j] += _orifice_flow(x[i_spool, j], x[i_pressure, j], gamma, supply)


@numba.njit(cache=True, fastmath=_FAST)
def rk4_lanes_step(
    z,
    w,
    cmd,
    levels,
    h,
    a,
    b,
    b_u,
    orifices,
    stops,
    k_stop,
    inv_mass,
    inv_clearance,
    fa,
    fb,
    fc,
    fd,
    checks,
    coach_row,
):
    """:func:`rk4_control_step` over regular sub-steps of length ``h``, without the
    bump stops, :data:`LANES` systems at a time (a system's states side by side with
    the others', so the arithmetic runs in vector lanes). The track at the stage times
    is ``levels`` (N, 2 S + 1); ``a``, ``b``, ``b_u`` are each system's (N, ...), or
    one for all (1, ...); the other arguments are :func:`system_args`'s. Advances
    ``z`` and ``w`` in place; returns the weighted coach acceleration (N,) and the
    stroke ratios (N, 2 x checks).
    """
    n_rows, n = z.shape
    nf, m = w.shape[1], cmd.shape[1]
    shared = a.shape[0] == 1
    substeps, n_levels = (levels.shape[1] - 1) // 2, levels.shape[1]
    n_checks = 1
    for s in range(substeps):
        n_checks += checks[s]
    nonzero = np.zeros((n, n), dtype=np.bool_)  # the union of the systems' patterns
    for i in range(a.shape[0]):
        for r in range(n):
            for c in range(n):
                nonzero[r, c] |= a[i, r, c] != 0.0
    count = nonzero.sum()
    nz_rows, nz_cols = np.empty(count, np.int64), np.empty(count, np.int64)
    count = 0
    for r in range(n):
        for c in range(n):
            if nonzero[r, c]:
                nz_rows[count], nz_cols[count] = r, c
                count += 1
    y = np.zeros(n_rows)
    ratios = np.zeros((n_rows, 2 * n_checks))
    x, tmp, drive = np.zeros((n, LANES)), np.zeros((n, LANES)), np.zeros((n, LANES))
    k1, k2 = np.zeros((n, LANES)), np.zeros((n, LANES))
    k3, k4 = np.zeros((n, LANES)), np.zeros((n, LANES))
    wl, w_new = np.zeros((nf, LANES)), np.zeros((nf, LANES))
    lv = np.zeros((n_levels, LANES))
    nz_values, b_lanes = np.zeros((count, LANES)), np.zeros((n, LANES))
    coach, accel, out = np.zeros((n, LANES)), np.zeros(LANES), np.zeros(LANES)
    half, sixth = 0.5 * h, h / 6.0
    for start in range(0, n_rows, LANES):
        rows = min(LANES, n_rows - start)
        for j in range(LANES):
            i = start + min(j, rows - 1)  # a short last block repeats its last system
            src = 0 if shared else i
            for k in range(count):
                nz_values[k, j] = a[src, nz_rows[k], nz_cols[k]]
            for r in range(n):
                x[r, j] = z[i, r]
                b_lanes[r, j] = b[src, r]
                coach[r, j] = a[src, coach_row, r]
                acc = 0.0
                for c in range(m):
                    acc += b_u[src, r, c] * cmd[i, c]
                drive[r, j] = acc
            for r in range(nf):
                wl[r, j] = w[i, r]
            for c in range(n_levels):
                lv[c, j] = levels[i, c]
        for j in range(rows):
            for k in range(stops.shape[0]):
                upper, lower = int(stops[k, 0]), int(stops[k, 1])
                ratios[start + j, k] = (x[upper, j] - x[lower, j]) * inv_clearance[k]
        col = 2
        for s in range(substeps):
            _lane_rates(x, lv, 2 * s, drive, nz_rows, nz_cols, nz_values, b_lanes, orifices, k1)
            for r in range(n):
                for j in range(LANES):
                    tmp[r, j] = x[r, j] + half * k1[r, j]
            _lane_rates(
                tmp, lv, 2 * s + 1, drive, nz_rows, nz_cols, nz_values, b_lanes, orifices, k2
            )
            for r in range(n):
                for j in range(LANES):
                    tmp[r, j] = x[r, j] + half * k2[r, j]
            _lane_rates(
                tmp, lv, 2 * s + 1, drive, nz_rows, nz_cols, nz_values, b_lanes, orifices, k3
            )
            for r in range(n):
                for j in range(LANES):
                    tmp[r, j] = x[r, j] + h * k3[r, j]
            _lane_rates(
                tmp, lv, 2 * s + 2, drive, nz_rows, nz_cols, nz_values, b_lanes, orifices, k4
            )
            for r in range(n):
                for j in range(LANES):
                    x[r, j] += sixth * (k1[r, j] + 2.0 * k2[r, j] + 2.0 * k3[r, j] + k4[r, j])
            for k in range(orifices.shape[0]):  # |P_L| <= P_s (clip_state)
                q, supply = int(orifices[k, 1]), orifices[k, 3]
                for j in range(LANES):
                    x[q, j] = min(max(x[q, j], -supply), supply)
            if nf:
                for j in range(LANES):
                    accel[j] = lv[2 * s + 2, j] * b_lanes[coach_row, j] + drive[coach_row, j]
                for c in range(n):
                    for j in range(LANES):
                        accel[j] += coach[c, j] * x[c, j]
                for j in range(LANES):
                    out[j] = fd * accel[j]
                for c in range(nf):
                    for j in range(LANES):
                        out[j] += wl[c, j] * fc[c]
                for r in range(nf):
                    for j in range(LANES):
                        w_new[r, j] = accel[j] * fb[r]
                    for c in range(nf):
                        v = fa[r, c]
                        for j in range(LANES):
                            w_new[r, j] += wl[c, j] * v
                for r in range(nf):
                    for j in range(LANES):
                        wl[r, j] = w_new[r, j]
            if checks[s]:
                for j in range(rows):
                    for k in range(stops.shape[0]):
                        upper, lower = int(stops[k, 0]), int(stops[k, 1])
                        ratios[start + j, col + k] = (x[upper, j] - x[lower, j]) * inv_clearance[k]
                col += 2
        for j in range(rows):
            i = start + j
            for r in range(n):
                z[i, r] = x[r, j]
            for r in range(nf):
                w[i, r] = wl[r, j]
            y[i] = out[j]
    return y, ratios


@numba.njit(cache=True)
def regular_pieces(levels, h):
    """One piece per sub-step of length ``h`` from the stage levels (N, 2 S + 1)."""
    rows, substeps = levels.shape[0], (levels.shape[1] - 1) // 2
    lengths = np.full((rows, substeps, 1), h)
    l0, lm, l1 = np.empty_like(lengths), np.empty_like(lengths), np.empty_like(lengths)
    for i in range(rows):
        for j in range(substeps):
            l0[i, j, 0] = levels[i, 2 * j]
            lm[i, j, 0] = levels[i, 2 * j + 1]
            l1[i, j, 0] = levels[i, 2 * j + 2]
    return lengths, l0, lm, l1


@numba.njit(cache=True)
def _rk4_regular_step(z, w, cmd, levels, h, use_stops, *args):
    lengths, l0, lm, l1 = regular_pieces(levels, h)
    return rk4_control_step(z, w, cmd, lengths, l0, lm, l1, use_stops, *args)


@numba.njit(cache=True, inline="always")  # called per row: a call would cost more
def _off_fast_path(res, i, r0, nr, n_z):
    """True if fast-path result row ``i`` has a stroke past its stop (contact) or a NaN."""
    for k in range(nr):
        if not abs(res[i, r0 + k]) <= 1.0:
            return True
    if nr == 0:
        for k in range(n_z):
            if not np.isfinite(res[i, k]):
                return True
    return False


@numba.njit(cache=True, inline="always")
def _terms_and_reward(res, i, q0, nq, term_matrix, weights, terms):
    """Row ``i``'s reward terms (into ``terms[i]``) from its quantities
    ``q = res[i, q0:q0+nq]``; returns the reward, minus the weighted sum of the terms."""
    n_terms = terms.shape[1]
    for t in range(n_terms):
        terms[i, t] = 0.0
    for j in range(nq):
        q2 = res[i, q0 + j] * res[i, q0 + j]
        for t in range(n_terms):
            terms[i, t] += q2 * term_matrix[j, t]
    reward = 0.0
    for t in range(n_terms):
        reward -= terms[i, t] * weights[t]
    return reward


@numba.njit(cache=True)
def linear_step_one(buf, fast, levels, command, layout, term_matrix, weights, obs_bound):
    """The single env's fast-path control step (see ``BogieBatch.step_single``).

    ``buf`` is the env's ``[z, w, track samples, u]`` row, updated in place when the
    step stays on the fast path; ``layout`` holds ``(n_z, samples start, commands start,
    ratios start, ratio count, observation start, observation size, q start, q size)``.
    Returns ``(ok, reward, result row, observation, terms)``; ``ok`` is False (and
    ``buf`` untouched but for the command and samples) on stop contact or a NaN.
    """
    n_z, lv, u0, r0, nr, o0, no, q0, nq = layout
    for k in range(levels.size):
        buf[lv + k] = levels[k]
    for k in range(command.size):
        buf[u0 + k] = min(1.0, max(-1.0, command[k]))
    n_in, n_out = fast.shape
    res = np.zeros((1, n_out))
    for r in range(n_in):
        v = buf[r]
        if v != 0.0:
            for c in range(n_out):
                res[0, c] += v * fast[r, c]
    obs = np.empty(no, dtype=np.float32)
    terms = np.zeros((1, term_matrix.shape[1]))
    if _off_fast_path(res, 0, r0, nr, n_z):
        return False, 0.0, res[0], obs, terms[0]
    for k in range(n_z):
        buf[k] = res[0, k]
    for k in range(no):
        obs[k] = min(obs_bound, max(-obs_bound, res[0, o0 + k]))
    reward = _terms_and_reward(res, 0, q0, nq, term_matrix, weights, terms)
    return True, reward, res[0], obs, terms[0]


@numba.njit(cache=True)
def finish_nonlinear_rows(
    z, w, y, ratios, buf, skip, layout, outputs, out, term_matrix, weights, terms, reward
):
    """Batch step through the RK4 stages (hydraulics), after the kernel, in one pass:
    for each row its outputs (``out[i] = outputs[i] @ [z', w', y, level, u]``:
    observation, reward quantities q, accelerations, forces; ``outputs`` (N, ...) or
    one for all (1, ...)), its new state into ``buf``, its reward terms and reward.
    ``layout`` is ``(n_z, samples start, commands start, stroke ratios to check,
    observation size, q start, q size)``. Returns the other rows, to redo on the slow
    path: a stroke past its stop, a non-finite state, or flagged in ``skip`` (a track
    step inside this control step); ``buf`` keeps their pre-step state."""
    n_z, lv, u0, nr, _, q0, nq = layout
    n, nf, m = z.shape[1], w.shape[1], buf.shape[1] - u0
    level = u0 - 1  # the last track sample: the level at the step's end
    post = np.empty(n_z + 2 + m)
    rows = np.empty(z.shape[0], dtype=np.intp)
    count = 0
    for i in range(z.shape[0]):
        bad = skip[i]
        for k in range(nr):
            bad = bad or not abs(ratios[i, k]) <= 1.0
        for k in range(n):
            bad = bad or not np.isfinite(z[i, k])
        if bad:
            rows[count] = i
            count += 1
            continue
        for k in range(n):
            post[k] = buf[i, k] = z[i, k]
        for k in range(nf):
            post[n + k] = buf[i, n + k] = w[i, k]
        post[n_z], post[n_z + 1] = y[i], buf[i, level]
        for k in range(m):
            post[n_z + 2 + k] = buf[i, u0 + k]
        src = 0 if outputs.shape[0] == 1 else i
        for r in range(outputs.shape[1]):
            acc = 0.0
            for c in range(post.size):
                acc += outputs[src, r, c] * post[c]
            out[i, r] = acc
        reward[i] = _terms_and_reward(out, i, q0, nq, term_matrix, weights, terms)
    return rows[:count]


@numba.njit(cache=True)
def nonlinear_step_one(
    buf,
    samples,
    command,
    sample_to_stage,
    h,
    outputs,
    layout,
    term_matrix,
    weights,
    obs_bound,
    *args,
):
    """The single env's step through the RK4 stages (hydraulics), as one compiled call:
    the stage levels from the track ``samples`` (``sample_to_stage``), the sub-steps of
    :func:`rk4_control_step` (``args`` from :func:`system_args`) and
    :func:`finish_nonlinear_rows` on ``buf``, the env's ``[z, w, track samples, u]``.
    Returns ``(ok, reward, outputs, observation, terms)``; ``ok`` is False (``buf``
    keeping its state) when a stroke reaches a stop or the state is not finite: the
    general path redoes the step.
    """
    n_z, lv, u0, _, no, _, _ = layout
    n = args[0].shape[0]  # the state matrix's size
    row = buf.reshape((1, buf.size))
    for k in range(samples.size):
        buf[lv + k] = samples[k]
    for k in range(command.size):
        buf[u0 + k] = min(1.0, max(-1.0, command[k]))
    stage = np.zeros((1, sample_to_stage.shape[0]))
    for s in range(sample_to_stage.shape[0]):
        for k in range(samples.size):
            stage[0, s] += sample_to_stage[s, k] * samples[k]
    z, w, cmd = row[:, :n].copy(), row[:, n:n_z].copy(), row[:, u0:].copy()
    y, ratios = _rk4_regular_step(z, w, cmd, stage, h, False, *args)
    out = np.zeros((1, outputs.shape[0]))
    terms = np.zeros((1, term_matrix.shape[1]))
    reward = np.zeros(1)
    skip = np.zeros(1, dtype=np.bool_)
    one = outputs.reshape((1, outputs.shape[0], outputs.shape[1]))
    redo = finish_nonlinear_rows(
        z, w, y, ratios, row, skip, layout, one, out, term_matrix, weights, terms, reward
    )
    obs = np.empty(no, dtype=np.float32)
    for k in range(no):
        obs[k] = min(obs_bound, max(-obs_bound, out[0, k]))
    return redo.size == 0, reward[0], out[0], obs, terms[0]


@numba.njit(cache=True)
def load_inputs(buf, levels, chunk_pos, command, lv, u0):
    """Batch step, before the product: env ``i``'s track samples (``levels[chunk_pos[i],
    i]``, levels shaped (chunk steps, N, samples)) and clipped commands into its buffer row."""
    for i in range(buf.shape[0]):
        p = chunk_pos[i]
        for k in range(levels.shape[2]):
            buf[i, lv + k] = levels[p, i, k]
        for k in range(command.shape[1]):
            buf[i, u0 + k] = min(1.0, max(-1.0, command[i, k]))


@numba.njit(cache=True)
def finish_fast_rows(res, buf, skip, n_z, r0, nr, q0, nq, term_matrix, weights, terms, reward):
    """Batch step, after the product, in one pass over ``res``: for each row on the fast
    path, its new state and filter state into ``buf`` and its reward terms and reward.
    Returns the other rows, to redo on the slow path: in stop contact, with a NaN, or
    flagged in ``skip`` (a track step inside this control step); ``buf`` keeps their
    pre-step state."""
    rows = np.empty(res.shape[0], dtype=np.intp)
    count = 0
    for i in range(res.shape[0]):
        if skip[i] or _off_fast_path(res, i, r0, nr, n_z):
            rows[count] = i
            count += 1
            continue
        for k in range(n_z):
            buf[i, k] = res[i, k]
        reward[i] = _terms_and_reward(res, i, q0, nq, term_matrix, weights, terms)
    return rows[:count]


@numba.njit(cache=True)
def rewards_of_rows(res, rows, q0, nq, term_matrix, weights, terms, reward):
    """The reward terms and rewards of ``rows`` (those the slow path redid)."""
    for i in rows:
        reward[i] = _terms_and_reward(res, i, q0, nq, term_matrix, weights, terms)


@numba.njit(cache=True)
def track_ahead(out, samples, chunk_pos, stride, level, here, scale):
    """The preview: ``out[i, j] = (samples[i, (chunk_pos[i] - 1) * stride + j] - level[i])
    / scale``, the levels ahead of the step env ``i`` just took, relative to its level;
    or, if ``here`` has columns (a measured preview), relative to ``here[i, chunk_pos[i]
    - 1]``, the same reading where the bogie is."""
    measured = here.shape[1] > 0
    for i in range(out.shape[0]):
        start = (chunk_pos[i] - 1) * stride
        ref = here[i, chunk_pos[i] - 1] if measured else level[i]
        for j in range(out.shape[1]):
            out[i, j] = (samples[i, start + j] - ref) / scale


@numba.njit(cache=True)
def add_sensor_noise(obs, chunk, pos, columns, sigma, bound):
    """The sensors' noise on the observations, in place: ``obs[i, columns[j]] += sigma[j] *
    chunk[i, pos[i], j]`` (standard normal draws), then clipped to ``[-bound, bound]``."""
    for i in range(obs.shape[0]):
        row = chunk[i, pos[i]]
        for j in range(columns.size):
            c = columns[j]
            obs[i, c] = min(bound, max(-bound, obs[i, c] + sigma[j] * row[j]))
