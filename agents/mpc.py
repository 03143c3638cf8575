"""MPC: the LQG's estimate and cost, with the actuator's force limit in the optimisation.

LQG (:mod:`agents.lqg`) is optimal for the linear model, but its command is clipped to
the force limit after the fact. Here, at every control step, the forces of the next
``horizon`` steps are chosen to minimise the same quadratic cost over that horizon plus
the LQR's infinite-horizon cost-to-go (the Riccati solution) from its end, subject to
the command's limits (``|F| <= F_max``; for the hydraulic servo, the spool's travel), on
the model's prediction from the Kalman filter's estimate (the track's future is its
expected value given the estimate: certainty equivalence). The first of those commands
is applied. Where the limit is not reached in the horizon, the
answer is the LQR's: the controller is then exactly LQG.
"""

from __future__ import annotations

import dataclasses

import numba
import numpy as np
from numpy.typing import NDArray
from scipy.linalg import fractional_matrix_power

from agents.lqg import LQGController, TrackStepModel
from agents.lqr import ControlStepModel, control_step_model
from rail_env.envs.core import PREVIEW_ERROR_SPACING, EnvConfig, ObservationLayout

HORIZON = 30  # control steps (0.3 s at 10 ms); 80 gave the same a_w to 0.2 %
ITERATIONS = 100  # of the projected-gradient solver, warm-started from the last step's plan
MAX_HORIZON = 1000  # 10 s at 10 ms: a whole default episode
MAX_ITERATIONS = 10_000
# box_qp's compiled loop takes batches of up to this many rows x commands²: at an MPC's
# size (10-200 commands, 1-16 rows) NumPy's per-call overhead was most of the solver's
# time (30 commands, 8 rows: 3 ms a solve against 0.2 ms). Beyond it BLAS's product was
# the faster (200 commands: as fast at 16 rows, 1.4x at 8 in the loop's favour).
COMPILED_QP_WORK = 500_000


def condensed_qp(
    a: NDArray[np.float64],
    b: NDArray[np.float64],
    q: NDArray[np.float64],
    r: NDArray[np.float64],
    n: NDArray[np.float64],
    terminal: NDArray[np.float64],
    horizon: int,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Hessian ``H`` and linear map ``F`` of the horizon's cost in the commands.

    With ``x_{k+1} = A x_k + B u_k`` from ``x_0``, the cost
    ``sum_{k<horizon} (x_k'Qx_k + u_k'Ru_k + 2 x_k'N u_k) + x_h' P x_h`` is
    ``U'HU + 2 x_0'F'U`` plus a term in ``x_0`` alone, ``U = [u_0, ..., u_{h-1}]``.

    Examples
    --------
    >>> import numpy as np
    >>> from agents.mpc import condensed_qp
    >>> # x' = x + u, cost x² + u², P = golden ratio (the LQR's): u_0 = -K x_0 for any horizon
    >>> p = np.array([[(1 + 5**0.5) / 2]])
    >>> h, f = condensed_qp(np.eye(1), np.eye(1), np.eye(1), np.eye(1), np.zeros((1, 1)), p, 3)
    >>> u0 = -np.linalg.solve(h, f)[0, 0]  # per unit x_0
    >>> round(float(u0), 6), round(float(p[0, 0] / (1 + p[0, 0])), 6)
    (-0.618034, 0.618034)
    """
    nx, m = b.shape
    hess = np.zeros((horizon * m, horizon * m))
    lin = np.zeros((horizon * m, nx))
    free = np.eye(nx)  # d x_k / d x_0
    forced = np.zeros((nx, horizon * m))  # d x_k / d U
    for k in range(horizon + 1):
        weight = terminal if k == horizon else q
        hess += forced.T @ weight @ forced
        lin += forced.T @ weight @ free
        if k == horizon:
            break
        cols = slice(k * m, (k + 1) * m)
        hess[cols, cols] += r
        cross = forced.T @ n  # 2 x_k' N u_k, x_k = free x_0 + forced U
        hess[:, cols] += cross
        hess[cols, :] += cross.T
        lin[cols] += n.T @ free
        forced = a @ forced
        forced[:, cols] += b
        free = a @ free
    return 0.5 * (hess + hess.T), lin


def box_qp(
    hess: NDArray[np.float64],
    lin: NDArray[np.float64],
    start: NDArray[np.float64],
    iterations: int,
    step: float | None = None,
) -> NDArray[np.float64]:
    """Minimise ``U'HU + 2 f'U`` over ``|U| <= 1`` for a batch of ``f`` (rows of ``lin``).

    Accelerated projected gradient (FISTA, with restarts) from ``start``: the Hessian
    is the same for every row and step, so nothing is factorised. ``step``: the
    gradient step, ``1 / max eig(H)`` (computed if not given). A small batch (rows x
    commands² up to :data:`COMPILED_QP_WORK`, as an MPC's) runs compiled, row by row;
    a larger one in NumPy, all rows at once. The two do the same arithmetic, the
    products summed in another order (within 1e-13 of each other, tested). Tested
    against SciPy's ``lsq_linear``.

    Examples
    --------
    >>> import numpy as np
    >>> from agents.mpc import box_qp
    >>> # min u'u + 2 f u over |u| <= 1: u = -f, clipped to the box
    >>> box_qp(np.eye(3), np.array([[0.5, -2.0, 3.0]]), np.zeros((1, 3)), 50).tolist()
    [[-0.5, 1.0, -1.0]]
    """
    if step is None:
        step = 1.0 / np.linalg.eigvalsh(hess)[-1]
    if start.shape[0] * hess.shape[0] ** 2 <= COMPILED_QP_WORK:
        return _box_qp_rows(
            np.ascontiguousarray(hess, dtype=np.float64),
            np.ascontiguousarray(lin, dtype=np.float64),
            np.ascontiguousarray(start, dtype=np.float64),
            iterations,
            float(step),
        )
    return _box_qp_numpy(hess, lin, start, iterations, step)


def _box_qp_numpy(
    hess: NDArray[np.float64],
    lin: NDArray[np.float64],
    start: NDArray[np.float64],
    iterations: int,
    step: float,
) -> NDArray[np.float64]:
    """:func:`box_qp` in NumPy calls on all rows at once (one BLAS product a step)."""
    u = np.clip(start, -1.0, 1.0)
    y = u
    t = np.ones((u.shape[0], 1))
    for _ in range(iterations):
        u_next = np.clip(y - step * (y @ hess + lin), -1.0, 1.0)
        # Momentum restarts where it points uphill (O'Donoghue and Candes 2015): on
        # this strongly convex problem that keeps the convergence linear.
        uphill = np.sum((y - u_next) * (u_next - u), axis=1, keepdims=True) > 0.0
        t = np.where(uphill, 1.0, t)
        t_next = 0.5 * (1.0 + np.sqrt(1.0 + 4.0 * t * t))
        y = u_next + ((t - 1.0) / t_next) * (u_next - u)
        u, t = u_next, t_next
    return u


@numba.njit(cache=True, inline="always")
def _clip_unit(v: float) -> float:
    """``v`` clipped to [-1, 1]; a NaN stays NaN, as in np.clip (min/max would drop it)."""
    if v > 1.0:
        return 1.0
    if v < -1.0:
        return -1.0
    return v


@numba.njit(cache=True)
def _box_qp_rows(
    hess: NDArray[np.float64],
    lin: NDArray[np.float64],
    start: NDArray[np.float64],
    iterations: int,
    step: float,
) -> NDArray[np.float64]:
    """:func:`_box_qp_numpy`'s iterations, one row at a time, compiled."""
    rows, n = start.shape
    out = np.empty((rows, n))
    u, y = np.empty(n), np.empty(n)
    u_next, grad = np.empty(n), np.empty(n)
    for row in range(rows):
        for j in range(n):
            u[j] = y[j] = _clip_unit(start[row, j])
        t = 1.0
        for _ in range(iterations):
            grad[:] = 0.0
            for k in range(n):  # grad = y @ hess, summed over k in order
                yk = y[k]
                for j in range(n):
                    grad[j] += yk * hess[k, j]
            uphill = 0.0
            for j in range(n):
                v = _clip_unit(y[j] - step * (grad[j] + lin[row, j]))
                u_next[j] = v
                uphill += (y[j] - v) * (v - u[j])
            if uphill > 0.0:  # the momentum restart, as in the NumPy path
                t = 1.0
            t_next = 0.5 * (1.0 + np.sqrt(1.0 + 4.0 * t * t))
            momentum = (t - 1.0) / t_next
            for j in range(n):
                y[j] = u_next[j] + momentum * (u_next[j] - u[j])
                u[j] = u_next[j]
            t = t_next
        out[row] = u
    return out


class MPCController(LQGController):
    """Model-predictive control: LQG's filter and cost, the force limit as a constraint.

    Each step it solves, for each batch row, the box-constrained quadratic programme of
    the next ``horizon`` commands (:func:`condensed_qp`, :func:`box_qp`) on the joint
    bogie and track model of :class:`~agents.lqg.LQGController`, from its Kalman
    estimate, with the LQR's Riccati solution as the cost beyond the horizon, and
    applies the first command. Without saturation in the horizon it is LQG (tested).
    It still ignores the bump stops and the hydraulic servo's nonlinearity.

    Parameters
    ----------
    config, layout
        The env (use :meth:`from_env`), either observation.
    design_weights : dict, optional
        Reward weights to design for instead of the env's (see LQGController).
    horizon : int
        Control steps planned ahead.
    iterations : int
        Solver iterations per step.

    Examples
    --------
    >>> import gymnasium as gym
    >>> import rail_env
    >>> from agents import MPCController
    >>> env = gym.make("QuarterBogie-v0", track="random")
    >>> mpc = MPCController.from_env(env, design_weights={"effort": 0.005})
    >>> obs, _ = env.reset(seed=0)
    >>> action, _ = mpc.predict(obs)
    >>> bool(abs(action[0]) <= 1.0)
    True
    """

    name = "mpc"

    def __init__(
        self,
        config: EnvConfig,
        layout: ObservationLayout,
        design_weights: dict[str, float] | None = None,
        horizon: int = HORIZON,
        iterations: int = ITERATIONS,
    ) -> None:
        # The horizon's Hessian is (horizon x actions)^2 and built in O(horizon^2); the
        # solver runs every step: both at most what a 10-s episode could use.
        for label, value, most in (
            ("horizon", horizon, MAX_HORIZON),
            ("iterations", iterations, MAX_ITERATIONS),
        ):
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= most:
                raise ValueError(f"{label} must be an integer in [1, {most}], got {value!r}")
        super().__init__(config, layout, design_weights)
        self.horizon, self.iterations = horizon, iterations
        self.hessian = self._programme()
        self._step = 1.0 / np.linalg.eigvalsh(self.hessian)[-1]
        self._plan = np.zeros((0, self.hessian.shape[0]))

    def _programme(self) -> NDArray[np.float64]:
        """The horizon's Hessian; sets the maps of :meth:`_linear_term`."""
        mdl, d = self.model, self.model.state_scale
        # Built in the LQR's scaled states (agents.lqr.discrete_lqr); the programme in
        # the commands is the same in any state units.
        hess, lin = condensed_qp(
            mdl.a * d[None, :] / d[:, None],
            mdl.b / d[:, None],
            mdl.q * np.outer(d, d),
            mdl.r,
            mdl.n * d[:, None],
            self.riccati * np.outer(d, d),
            self.horizon,
        )
        self._lin = (lin / d[None, :]).T
        return hess

    def _linear_term(self, estimate: NDArray[np.float64]) -> NDArray[np.float64]:
        """The programme's linear term ``f`` per batch row, from the joint estimate."""
        return estimate @ self._lin

    def _reset_rows(self, mask: NDArray[np.bool_], new_batch: bool) -> None:
        super()._reset_rows(mask, new_batch)
        if new_batch:
            self._plan = np.zeros((mask.size, self.hessian.shape[0]))
        else:
            self._plan[mask] = 0.0

    def _control(self, estimate: NDArray[np.float64]) -> NDArray[np.float64]:
        m = self.model.b.shape[1]
        # Warm start: the last plan, one step on, its last command held.
        start = np.concatenate([self._plan[:, m:], self._plan[:, -m:]], axis=1)
        lin = self._linear_term(estimate)
        self._plan = box_qp(self.hessian, lin, start, self.iterations, self._step)
        return self._plan[:, :m].copy()


def disturbance_cost_model(
    step: ControlStepModel,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The control step with the track's change over it as a second, known input.

    ``s' = A s + B u + E d`` with ``d`` the track level at the step's sample offsets
    minus the level at its start (:class:`agents.lqr.ControlStepModel`), and the reward's
    quadratic terms ``q = C s + D [u, d]``. Returns ``E`` and the per-step cost's
    ``Q = C'WC``, ``R = D'WD``, ``N = C'WD`` of the joint input ``[u, d]``.
    """
    o_z, o_w, o_y, o_u = step.outputs
    n = o_z.shape[1]
    a, b = step.a, step.b
    e = step.levels_s.copy()
    e[:, -1] -= step.position_mask  # the state is relative to the level at the step's end
    c_q = o_z @ a[:n] + o_w @ a[n:] + np.outer(o_y, step.c_y)
    d_u = o_z @ b[:n] + o_w @ b[n:] + np.outer(o_y, step.d_y) + o_u
    d_d = o_z @ e[:n] + o_w @ e[n:] + np.outer(o_y, step.levels_y)
    d_q = np.hstack([d_u, d_d])
    w = step.weights[:, None]
    q, r = c_q.T @ (w * c_q), d_q.T @ (w * d_q)
    return e, 0.5 * (q + q.T), 0.5 * (r + r.T), c_q.T @ (w * d_q)


class PreviewMPCController(MPCController):
    """MPC that knows the track ahead: the env's preview observation in the prediction.

    The classical counterpart of a policy trained with ``preview_seconds``. Over the
    ``preview_seconds / dt`` control steps the preview covers, the bogie's prediction is
    driven by the previewed track (linearly interpolated between the preview's points
    to the env's 1 ms track samples), not by the track model's expectation; beyond, the
    cost-to-go is LQG's (the Riccati solution of the bogie joined with the track model),
    with the track model's state at the horizon its mean given the filter's estimate now
    and the previewed level changes (:func:`track_state_given_changes`; not conditioned
    on the preview, a 0.02 s preview made it worse than the blind MPC: cost 176 against
    162, and 137 conditioned). The force limit is a constraint, as in
    :class:`MPCController`; the bogie's state comes from LQG's Kalman filter, which does
    not use the preview. It need not: reading the true state off the ``full``
    observation instead cost the same (secondary, 16 held-out tracks: 58.64 with 0.1 s
    of preview, 43.13 against 43.12 with 0.5 s).

    In an env whose preview is measured (``preview_error``, ``preview_offset``) it acts
    on the preview's mean given the measured preview and the track model's state
    (:func:`preview_smoother`; the errors' covariances :func:`spline_error_covariance`
    and, to first order, :func:`offset_error_covariance`, at the env's nominal speed).
    On 8 training-seed tracks with 0.1 s of preview: taking a preview with 0.25 mm of
    level error as exact made it far worse than the PID (secondary: a_w 0.18 against
    the PID's 0.099 and the smoother's 0.055); weighing a 1 m position error cut its
    cost on the primary placement from 99.8 to 76.6, and raised it on the secondary
    from 64.0 to 68.7 (0.5 m: 58.8 to 60.5), where ignoring the error had cost little.

    Parameters
    ----------
    config, layout
        An env with ``preview_seconds`` > 0, either observation.
    design_weights : dict, optional
        As for :class:`LQGController`.
    iterations : int
        Solver iterations per step.

    Examples
    --------
    >>> import gymnasium as gym
    >>> import rail_env
    >>> from agents.mpc import PreviewMPCController
    >>> env = gym.make("QuarterBogie-v0", track="random", preview_seconds=0.2)
    >>> mpc = PreviewMPCController.from_env(env)
    >>> mpc.horizon  # control steps: the preview's 0.2 s
    20
    >>> obs, _ = env.reset(seed=0)
    >>> action, _ = mpc.predict(obs)
    >>> action.shape
    (1,)
    """

    name = "preview_mpc"
    uses_preview = True

    def __init__(
        self,
        config: EnvConfig,
        layout: ObservationLayout,
        design_weights: dict[str, float] | None = None,
        iterations: int = ITERATIONS,
    ) -> None:
        horizon = int(np.floor(config.preview_seconds / config.dt + 1e-9))
        if horizon < 1:
            raise ValueError(
                "the preview MPC needs an env with a preview of at least one control step "
                f"(preview_seconds >= dt = {config.dt}), got preview_seconds="
                f"{config.preview_seconds}"
            )
        super().__init__(config, layout, design_weights, horizon, iterations)
        self._ahead = np.zeros((0, config.preview_offsets.size))
        self._n_base = len(self.layout.names)
        self._ahead_scale = layout.scales[self._n_base :]

    def _programme(self) -> NDArray[np.float64]:
        config, horizon = self.config, self.horizon
        design = dataclasses.replace(config, reward_weights=self.design_weights)
        step = control_step_model(design)
        plant = step.design
        d, ns = plant.state_scale, self.n_plant
        # Cost-to-go: the LQG's Riccati solution of bogie and track model at the horizon,
        # the track model's state there its expectation given the estimate and preview.
        p_ss, p_sx = self.riccati[:ns, :ns], self.riccati[:ns, ns:]
        e, q, r, nn = disturbance_cost_model(step)
        m, nl = plant.b.shape[1], e.shape[1]
        hess, lin = condensed_qp(
            plant.a * d[None, :] / d[:, None],
            np.hstack([plant.b, e]) / d[:, None],
            q * np.outer(d, d),
            r,
            nn * d[:, None],
            p_ss * np.outer(d, d),
            horizon,
        )
        per = m + nl
        u_idx = (np.arange(horizon)[:, None] * per + np.arange(m)[None, :]).ravel()
        d_idx = (np.arange(horizon)[:, None] * per + m + np.arange(nl)[None, :]).ravel()
        # The programme's linear term: f = s @ _lin + ahead @ _lin_ahead + xi @ _lin_track
        self._lin = (lin[u_idx] / d[None, :]).T
        # The track samples of the horizon's steps from the preview's points, linearly
        # interpolated (with the level now, 0, at 0 s): d = interp @ ahead.
        times = np.r_[0.0, config.preview_offsets]
        sample_times = (np.arange(horizon)[:, None] * config.dt + step.sample_offsets).ravel()
        starts = np.repeat(np.arange(horizon) * config.dt, nl)
        interp = _interpolation_matrix(times, sample_times) - _interpolation_matrix(times, starts)
        interp = interp[:, 1:]
        # The track model's state at the horizon given the preview (its level change over
        # each step): xi_H = from_estimate @ xi + from_changes @ changes.
        from_estimate, from_changes = track_state_given_changes(self.model.track, horizon)
        changes = interp[nl - 1 :: nl]
        # d s_H / d u_k = A^(H-1-k) B: the terminal cost's term in U and xi_H
        forced = np.hstack(
            [np.linalg.matrix_power(plant.a, horizon - 1 - k) @ plant.b for k in range(horizon)]
        )
        to_terminal = forced.T @ p_sx
        self._lin_track = (to_terminal @ from_estimate).T
        self._lin_ahead = (
            hess[np.ix_(u_idx, d_idx)] @ interp + to_terminal @ from_changes @ changes
        ).T
        if config.preview_error > 0 or config.preview_offset > 0:
            # the preview's mean given its errors: ahead @ wy + xi @ wx
            speed, ahead = config.track_options.speed, config.preview_offsets
            error = spline_error_covariance(
                ahead, config.preview_error, PREVIEW_ERROR_SPACING, speed
            ) + offset_error_covariance(
                self.model.track, ahead, config.dt, config.preview_offset / speed
            )
            wy, wx = preview_smoother(self.model.track, ahead, config.dt, error)
            self._lin_track = self._lin_track + wx @ self._lin_ahead
            self._lin_ahead = wy @ self._lin_ahead
        return hess[np.ix_(u_idx, u_idx)]

    def _act(self, obs: NDArray[np.float64]) -> NDArray[np.float64]:
        self._ahead = obs[:, self._n_base :] * self._ahead_scale  # m, relative to now
        return super()._act(obs[:, : self._n_base])

    def _linear_term(self, estimate: NDArray[np.float64]) -> NDArray[np.float64]:
        s, xi = estimate[:, : self.n_plant], estimate[:, self.n_plant :]
        return s @ self._lin + self._ahead @ self._lin_ahead + xi @ self._lin_track


def track_state_given_changes(
    track: TrackStepModel, steps: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The mean of the track model's state ``steps`` control steps on, given its state
    now and the track's level change over each of those steps (known from a preview).

    A Kalman filter along the horizon, the level change over each step its measurement
    (with the noises of :class:`agents.lqg.TrackStepModel`, correlated), from the
    stationary covariance (the preview, exact, outweighs the estimate now). The mean is
    linear in both: returns ``(M, G)`` with ``xi_steps = M @ xi_now + G @ changes``.
    """
    phi, c = track.transition, track.level_change[-1]
    j = track.level_change.shape[0] - 1  # the change over the whole step
    r, cross, q = (
        track.noise_cov[j, j],
        track.noise_cov[j + 1 :, j],
        track.noise_cov[j + 1 :, j + 1 :],
    )
    cov = track.stationary_cov.copy()
    k = phi.shape[0]
    m_map, g_map = np.eye(k), np.zeros((k, steps))
    for step in range(steps):
        innovation = c @ cov @ c + r
        gain = (phi @ cov @ c + cross) / innovation
        keep = phi - np.outer(gain, c)
        m_map, g_map = keep @ m_map, keep @ g_map
        g_map[:, step] += gain
        cov = phi @ cov @ phi.T + q - np.outer(gain, gain) * innovation
    return m_map, g_map


def spline_error_covariance(
    times: NDArray[np.float64], rms: float, spacing: float, speed: float
) -> NDArray[np.float64]:
    """Covariance of a measured preview's level error, m²: entry ``k`` reads ``e(x +
    v times[k]) - e(x)``, ``e`` white of ``rms`` on a grid ``spacing`` m apart, linear in
    between, at a position ``x`` uniform over a grid interval (as the env's
    ``preview_error``).

    A linear interpolant of white values has, averaged over where ``x`` falls, the
    autocovariance ``rms² B(h / spacing)``, ``B`` the cubic B-spline (2/3 at 0, 0 from 2
    on): the hat function's autocorrelation.

    Examples
    --------
    >>> import numpy as np
    >>> from agents.mpc import spline_error_covariance
    >>> # points 1 m apart, well beyond the 0.25 m grid's reach: each 2/3 + 2/3
    >>> cov = spline_error_covariance(np.array([1.0, 2.0]), 1.0, 0.25, 1.0)
    >>> np.round(cov * 3, 6).tolist()
    [[4.0, 2.0], [2.0, 4.0]]
    """
    u = np.abs(np.asarray(times, dtype=float)) * speed / spacing
    diff = np.abs(u[:, None] - u[None, :])

    def bspline(x: NDArray[np.float64]) -> NDArray[np.float64]:
        near = 2.0 / 3.0 - x**2 + 0.5 * x**3
        far = np.clip(2.0 - x, 0.0, None) ** 3 / 6.0
        return np.where(x <= 1.0, near, far)

    here = 2.0 / 3.0
    return rms**2 * (bspline(diff) - bspline(u)[:, None] - bspline(u)[None, :] + here)


def offset_error_covariance(
    track: TrackStepModel, times: NDArray[np.float64], dt: float, rms_seconds: float
) -> NDArray[np.float64]:
    """Covariance of a preview's error from a position error ``s`` (``rms_seconds`` RMS,
    the env's ``preview_offset`` over the speed), to first order in ``s``: entry ``k``
    reads ``L(t_k + s) - L(s) ~ L(t_k) + s (v(t_k) - v(0))``, ``v`` the track's
    velocity, of the track model's stationary covariance.

    Examples
    --------
    >>> import numpy as np
    >>> from agents.lqg import track_step_model
    >>> from agents.mpc import offset_error_covariance
    >>> # velocity an Ornstein-Uhlenbeck process of variance 1/2, correlation exp(-t)
    >>> track = track_step_model(-np.eye(1), np.ones(1), np.ones(1), np.array([0.0, 1.0]))
    >>> cov = offset_error_covariance(track, np.array([1.0]), 1.0, 1.0)
    >>> round(float(cov[0, 0]), 6), round(1.0 - float(np.exp(-1.0)), 6)  # 2 (1/2) (1 - 1/e)
    (0.632121, 0.632121)
    """
    h, p = track.velocity, track.stationary_cov
    lags = np.abs(np.r_[0.0, times][:, None] - np.r_[0.0, times][None, :]) / dt
    distinct, where = np.unique(lags, return_inverse=True)  # one matrix power per lag
    rho = [h @ fractional_matrix_power(track.transition, n).real @ p @ h for n in distinct]
    cov = np.asarray(rho)[where.reshape(lags.shape)]  # velocity covariances of [now, times]
    diff = cov[1:, 1:] - cov[1:, :1] - cov[:1, 1:] + cov[0, 0]
    return rms_seconds**2 * diff


def preview_smoother(
    track: TrackStepModel,
    times: NDArray[np.float64],
    dt: float,
    error_cov: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The mean of the track's level changes ``times`` ahead, given a preview of them
    with an error of covariance ``error_cov`` and the track model's state now.

    Under the track model (:class:`agents.lqg.TrackStepModel`, its state ``xi`` now
    taken as known) the changes are ``L = A xi + eta``, ``eta`` of covariance ``C``; the
    preview reads ``y = L + error``. Their mean given both is ``A xi + G (y - A xi)``,
    ``G = C (C + error_cov)^-1`` (a Wiener smoother). Returns ``(Wy, Wx)`` with the mean
    ``y @ Wy + xi @ Wx`` (rows of a batch).

    Examples
    --------
    >>> import numpy as np
    >>> from agents.lqg import track_step_model
    >>> from agents.mpc import preview_smoother
    >>> # level' = xi, xi' = -xi + w: an exact preview is taken as it is
    >>> track = track_step_model(-np.eye(1), np.ones(1), np.ones(1), np.array([0.0, 0.1]))
    >>> wy, wx = preview_smoother(track, np.array([0.1, 0.2]), 0.1, np.zeros((2, 2)))
    >>> np.allclose(wy, np.eye(2)), np.allclose(wx, 0.0)
    (True, True)
    """
    phi, c = track.transition, track.level_change[-1]
    j = track.level_change.shape[0] - 1  # the noise of the change over a whole step
    noise = track.noise_cov[j:, j:]  # [that change, xi's]
    k, per = phi.shape[0], noise.shape[0]
    steps = int(np.ceil(times.max() / dt - 1e-9))
    # Step ends' levels L_s = sum of the changes before, linear in xi now and the noises.
    on_state = np.eye(k)
    on_noise = np.zeros((k, steps * per))
    level_state, level_noise = np.zeros(k), np.zeros(steps * per)
    a_ends, b_ends = [], []
    for s in range(steps):
        level_state = level_state + c @ on_state
        level_noise = level_noise + c @ on_noise
        level_noise[s * per] += 1.0
        a_ends.append(level_state.copy())
        b_ends.append(level_noise.copy())
        on_state = phi @ on_state
        on_noise = phi @ on_noise
        on_noise[:, s * per + 1 : (s + 1) * per] += np.eye(k)
    knots = np.arange(steps + 1.0) * dt
    interp = _interpolation_matrix(knots, times)[:, 1:]  # the level now is 0
    a = interp @ np.array(a_ends)
    b = interp @ np.array(b_ends)
    cov = b @ np.kron(np.eye(steps), noise) @ b.T
    gain = np.linalg.solve(cov + error_cov, cov).T  # G = C (C + R)^-1 (both symmetric)
    return gain.T, a.T @ (np.eye(times.size) - gain.T)


def _interpolation_matrix(knots: NDArray[np.float64], at: NDArray[np.float64]) -> NDArray:
    """``W`` with ``W @ y = np.interp(at, knots, y)`` for any values ``y`` at ``knots``."""
    eye = np.eye(knots.size)
    return np.column_stack([np.interp(at, knots, eye[:, j]) for j in range(knots.size)])
