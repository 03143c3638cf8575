"""LQG: LQR on the bogie plus a model of the track's spectrum, with a Kalman filter.

The LQR of :mod:`agents.lqr` treats the track as a random walk (white track velocity).
Real spectra are far from that: FRA and German tracks have most of their power at long
wavelengths, so the track velocity now says much about the next steps. Here the track
velocity is the output of its spectrum's rational model
(:func:`rail_env.tracks.velocity_model`), the model's state joins the bogie's, a
steady-state Kalman filter estimates it (and, from the sensors, the bogie's state) from
the observed motion, and LQR on the joint state minimises the reward's quadratic part.
For a Gaussian track of that spectrum, the linear model (no saturation, no bump stops)
and a filter that trusts the model, this is the optimal causal controller of its
observation: no policy that sees the same signals could have a lower expected cost.
Here it is near that, not a bound: the actuator saturates, the evaluation's tracks have
other spectra and speeds, and the filter allows for model error (:data:`MODEL_ERROR`).
It is the yardstick for the learned policies.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import control
import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm, solve_continuous_lyapunov, solve_discrete_are

from agents.base import Controller
from agents.lqr import LinearDesignModel, control_step_model, discrete_lqr, reward_cost
from rail_env.envs.core import EnvConfig, ObservationLayout, sensor_noise_rms
from rail_env.reward import RewardWeights
from rail_env.tracks import velocity_model

# What the filter allows for the model's error, relative to each state's typical size,
# in every state. The observation is exact to float32, but the model is not: with
# 1e-6 the nominal bogie costs 3 % less (156.8 against 161.8 on 16 held-out tracks),
# yet the filter then reads any model error as track, and the loop diverges under the
# env's parameter variation (randomize_params: 3672 against 158.7) and with the
# hydraulic servo's nonlinearity (1693 against 169.9).
MODEL_ERROR = 1e-2
# Measurement noise of the sensors observation, in its units (each entry is scaled to
# order 1; float32 resolves 1e-7). On 16 held-out tracks 1e-2 cost the nominal bogie
# 162.3 against 162.1 at 1e-4, and was better with the servo (168.8 against 175.3).
OBSERVATION_NOISE = 1e-2


@dataclass(frozen=True)
class TrackStepModel:
    """The track over one control step, from the state ``xi`` of its velocity model.

    ``level(t_k + offsets[j]) - level(t_k) = level_change[j] @ xi_k + noise`` and
    ``xi_{k+1} = transition @ xi_k + noise``; ``noise_cov`` is the covariance of the
    stacked noises ``[level changes (len(offsets)), xi_{k+1} (k)]`` (the white noise
    driving the model within the step).
    """

    transition: NDArray[np.float64]
    level_change: NDArray[np.float64]
    noise_cov: NDArray[np.float64]
    stationary_cov: NDArray[np.float64]  # of xi
    velocity: NDArray[np.float64]  # h: track velocity = h @ xi, m/s


def track_step_model(
    f_mat: NDArray[np.float64],
    g: NDArray[np.float64],
    h: NDArray[np.float64],
    offsets: NDArray[np.float64],
) -> TrackStepModel:
    """Exact discretisation of ``xi' = F xi + g w``, ``level' = h xi`` at ``offsets``.

    ``offsets`` (s) start at 0 and are evenly spaced (the env's track samples). The
    level change and ``xi`` evolve together as ``x = [xi, level change]``,
    ``x' = M x + [g, 0] w``; the noise covariance of each interval is Van Loan's.

    Examples
    --------
    >>> import numpy as np
    >>> from agents.lqg import track_step_model
    >>> # track velocity an Ornstein-Uhlenbeck process, xi' = -xi + w
    >>> m = track_step_model(-np.eye(1), np.ones(1), np.ones(1), np.array([0.0, 1.0]))
    >>> round(float(m.level_change[1, 0]), 6)  # from 1 m/s: 1 - exp(-1) m in 1 s
    0.632121
    >>> round(float(m.noise_cov[2, 2]), 6)  # Var xi after 1 s: (1 - exp(-2)) / 2
    0.432332
    """
    offsets = np.asarray(offsets, dtype=float)
    k, j = f_mat.shape[0], offsets.size - 1
    gaps = np.diff(offsets)
    if offsets[0] != 0.0 or j < 1 or not np.allclose(gaps, gaps[0]):
        raise ValueError("offsets must start at 0 and be evenly spaced")
    if np.any(np.linalg.eigvals(f_mat).real >= 0):
        raise ValueError("the track velocity model must be stable (stationary velocity)")
    gap = float(gaps[0])
    m = np.zeros((k + 1, k + 1))
    m[:k, :k], m[k, :k] = f_mat, h
    gg = np.zeros((k + 1, k + 1))
    gg[:k, :k] = np.outer(g, g)
    # Van Loan: expm([[-M, GG'], [0, M']] dt) = [[., Phi^-1 Q], [0, Phi']]
    big = np.zeros((2 * (k + 1), 2 * (k + 1)))
    big[: k + 1, : k + 1], big[: k + 1, k + 1 :], big[k + 1 :, k + 1 :] = -m, gg, m.T
    vl = expm(big * gap)
    phi = vl[k + 1 :, k + 1 :].T
    q_gap = phi @ vl[: k + 1, k + 1 :]
    # deterministic part and the stacked noises at the offsets after the first
    powers = [np.eye(k + 1)]
    for _ in range(j):
        powers.append(phi @ powers[-1])
    level_change = np.array([p[k, :k] for p in powers])
    cov = np.zeros((j, j, k + 1, k + 1))  # cov[a, b] = Cov(x_{a+1}, x_{b+1})
    diag = np.zeros((k + 1, k + 1))
    for a in range(j):
        diag = phi @ diag @ phi.T + q_gap
        for b in range(a + 1):
            cov[a, b] = powers[a - b] @ diag if a == b else powers[a - b] @ cov[b, b]
            cov[b, a] = cov[a, b].T
    # noises: level change at each offset (0 at the first), then xi at the last
    pick = np.zeros((j + 1 + k, j * (k + 1)))
    for a in range(j):
        pick[a + 1, a * (k + 1) + k] = 1.0
    pick[j + 1 :, (j - 1) * (k + 1) : (j - 1) * (k + 1) + k] = np.eye(k)
    stacked = cov.transpose(0, 2, 1, 3).reshape(j * (k + 1), j * (k + 1))
    noise_cov = pick @ stacked @ pick.T
    stationary = solve_continuous_lyapunov(f_mat, -np.outer(g, g))
    return TrackStepModel(
        powers[j][:k, :k],
        level_change,
        0.5 * (noise_cov + noise_cov.T),
        stationary,
        np.asarray(h, dtype=float),
    )


@dataclass(frozen=True)
class TrackAwareDesignModel:
    """The bogie's control-step model joined with its track's: ``x = [s, xi]``.

    ``x' = A x + B u + noise`` (covariance ``process_noise``); per-step cost
    ``x'Qx + u'Ru + 2 x'Nu`` is the reward's quadratic part (see
    :class:`agents.lqr.LinearDesignModel`); ``s`` is what the full observation measures.
    """

    a: NDArray[np.float64]
    b: NDArray[np.float64]
    q: NDArray[np.float64]
    r: NDArray[np.float64]
    n: NDArray[np.float64]
    process_noise: NDArray[np.float64]
    plant: LinearDesignModel
    track: TrackStepModel
    obs_state: NDArray[np.float64]  # observation after a step = obs_state @ s' + obs_command @ u
    obs_command: NDArray[np.float64]

    @property
    def state_scale(self) -> NDArray[np.float64]:
        """Typical size of each joint state: the bogie's, then the track model's std."""
        return np.concatenate([self.plant.state_scale, np.sqrt(np.diag(self.track.stationary_cov))])


def track_aware_design_model(config: EnvConfig) -> TrackAwareDesignModel:
    """The design model of an env with its track's spectrum and speed (``track_options``).

    Whatever the env's track kind (steps, bumps too), the disturbance model is the
    random track of ``config.track_options``: its spectrum at its speed.
    """
    step = control_step_model(config)
    opts = config.track_options
    track = track_step_model(*velocity_model(opts.spectrum, opts.speed), step.sample_offsets)
    ns, k, m = step.a.shape[0], track.transition.shape[0], step.b.shape[1]
    # Relative to the level at the step's start, the track enters as level changes;
    # the relative state then drops the change over the whole step.
    to_rel = step.levels_s.copy()
    to_rel[:, -1] -= step.position_mask
    a = np.zeros((ns + k, ns + k))
    a[:ns, :ns], a[:ns, ns:], a[ns:, ns:] = step.a, to_rel @ track.level_change, track.transition
    b = np.vstack([step.b, np.zeros((k, m))])
    c_y = np.concatenate([step.c_y, step.levels_y @ track.level_change])
    noise_map = np.zeros((ns + k, track.noise_cov.shape[0]))
    nl = track.level_change.shape[0]
    noise_map[:ns, :nl], noise_map[ns:, nl:] = to_rel, np.eye(k)
    q, r, nn = reward_cost(step, a, b, c_y)
    noise = noise_map @ track.noise_cov @ noise_map.T
    return TrackAwareDesignModel(
        a, b, q, r, nn, noise, step.design, track, step.obs_state, step.obs_command
    )


class LQGController(Controller):
    """LQG: Kalman filter of the bogie and the track, then LQR on the estimate.

    **Model.** The LQR's (one control step of bogie, actuator and weighting filter,
    relative to the track; linearised about rest for the hydraulic actuator) joined
    with the rational model of the track velocity of the env's spectrum and speed
    (``track_options``). **Filter.** With the ``full`` observation the bogie's state
    ``s`` is read off it, and the track's is inferred from how the bogie moved over
    the last step (the part of ``s_k - A s_{k-1} - B u_{k-1}`` the bogie's own
    dynamics do not explain), by a steady-state Kalman filter whose process and
    measurement noises are correlated (both come from the track within the step).
    With the ``sensors`` observation (what PPO sees by default: strokes, rates,
    velocities, accelerations, forces) a steady-state Kalman filter estimates both
    from it. The filter is fed the clipped commands the env applies. **Control.**
    ``u = -K [s, xi_hat]``, K the LQR gain of the joint model with the reward's
    quadratic cost.

    It is optimal for the linear model and a Gaussian track of that spectrum, up to
    the filter's allowance for model error (1 % of each state's typical size, see
    :data:`MODEL_ERROR`: it costs 3 % on the nominal bogie and keeps the loop stable
    under parameter variation and the servo's nonlinearity). It ignores the
    saturation, the bump stops and the hydraulic nonlinearity, and the rational model
    is close to the spectrum inside its wavelength band (within 7 %, tested) but not
    outside.

    Parameters
    ----------
    config, layout
        The env (use :meth:`from_env`), either observation.
    design_weights : dict, optional
        Reward weights to design for instead of the env's (some or all of
        :class:`rail_env.reward.RewardWeights`), e.g. ``{"effort": 0.005}`` for a
        cheaper force (more comfort, more force); default the env's own, which
        makes it the optimum of the env's reward.

    Examples
    --------
    >>> import gymnasium as gym
    >>> import rail_env
    >>> from agents import LQGController
    >>> env = gym.make("QuarterBogie-v0", track="random")  # the sensors observation
    >>> lqg = LQGController.from_env(env)
    >>> obs, _ = env.reset(seed=0)
    >>> for _ in range(100):  # 1 s: the filter has locked on to bogie and track
    ...     action, _ = lqg.predict(obs)
    ...     obs, *_ = env.step(action)
    >>> lqg.track_velocity().shape  # its estimate of the track's vertical velocity, m/s
    (1,)
    """

    name = "lqg"

    def __init__(
        self,
        config: EnvConfig,
        layout: ObservationLayout,
        design_weights: dict[str, float] | None = None,
    ) -> None:
        super().__init__(config, layout)
        weights = {**dataclasses.asdict(config.reward_weights), **(design_weights or {})}
        self.design_weights = RewardWeights.from_dict(weights)
        design = dataclasses.replace(config, reward_weights=self.design_weights)
        self.model = mdl = track_aware_design_model(design)
        self.gain, self.riccati = discrete_lqr(
            mdl.a, mdl.b, mdl.q, mdl.r, mdl.n, scale=mdl.state_scale
        )
        self.n_plant = ns = mdl.plant.a.shape[0]
        self.observe = mdl.plant.state_from_obs  # s = observe @ obs (full observation)
        if self.observe is not None:
            self.filter_gain = track_filter_gain(mdl, np.full(ns, MODEL_ERROR))
        else:
            # The env's sensor noise, where it exceeds what the filter assumes anyway.
            names = layout.names[: mdl.obs_state.shape[0]]
            noise = sensor_noise_rms(config.sensor_noise, names)
            rms = np.maximum(OBSERVATION_NOISE, noise)
            self.filter_gain = state_filter_gain(mdl, np.full(ns, MODEL_ERROR), rms)
        self._last = np.zeros((0, ns))  # s and u of the previous step, xi_hat of this one
        self._last_u = np.zeros((0, mdl.b.shape[1]))
        self._track = np.zeros((0, mdl.a.shape[0] - ns))
        self._fresh = np.zeros(0, dtype=bool)

    def state_estimate(self) -> NDArray[np.float64]:
        """The bogie state ``s`` the controller acted on per batch row (see
        :class:`agents.lqr.LinearDesignModel`): read off the ``full`` observation,
        estimated from the ``sensors`` one."""
        return self._last

    def track_velocity(self) -> NDArray[np.float64]:
        """The filter's estimate of the track's vertical velocity per batch row, m/s."""
        return self._track @ self.model.track.velocity

    def _reset_rows(self, mask: NDArray[np.bool_], new_batch: bool) -> None:
        if new_batch:
            self._last = np.zeros((mask.size, self.n_plant))
            self._last_u = np.zeros((mask.size, self.model.b.shape[1]))
            self._track = np.zeros((mask.size, self._track.shape[1]))
            self._fresh = np.ones(mask.size, dtype=bool)
        else:
            self._fresh |= mask

    def _act(self, obs: NDArray[np.float64]) -> NDArray[np.float64]:
        if self.observe is None:
            return self._act_on_sensors(obs)
        s = obs @ self.observe.T
        ns, a, b = self.n_plant, self.model.a, self.model.b
        # what the bogie's own dynamics do not explain of the last step
        surprise = s - self._last @ a[:ns, :ns].T - self._last_u @ b[:ns].T
        surprise -= self._track @ a[:ns, ns:].T
        track = self._track @ a[ns:, ns:].T + surprise @ self.filter_gain.T
        if self._fresh.any():  # a new episode: the track's state unknown
            track[self._fresh] = 0.0
            self._fresh[:] = False
        u = self._control(np.hstack([s, track]))
        self._last, self._last_u, self._track = s, u, track
        return u

    def _act_on_sensors(self, obs: NDArray[np.float64]) -> NDArray[np.float64]:
        ns, mdl = self.n_plant, self.model
        joint = np.hstack([self._last, self._track])  # estimate at the previous step
        pred = joint @ mdl.a.T + self._last_u @ mdl.b.T
        if self._fresh.any():  # a new episode: nothing known but this observation
            pred[self._fresh] = 0.0
            self._last_u[self._fresh] = 0.0
            self._fresh[:] = False
        expected = pred[:, :ns] @ mdl.obs_state.T + self._last_u @ mdl.obs_command.T
        est = pred + (obs - expected) @ self.filter_gain.T
        u = self._control(est)
        self._last, self._last_u, self._track = est[:, :ns], u, est[:, ns:]
        return u

    def _control(self, estimate: NDArray[np.float64]) -> NDArray[np.float64]:
        """The command for the joint state estimate ``[s, xi_hat]`` (N, n): ``-K x``, clipped."""
        return np.clip(-(estimate @ self.gain.T), -1.0, 1.0)


def track_filter_gain(model: TrackAwareDesignModel, noise: NDArray) -> NDArray[np.float64]:
    """Steady-state Kalman gain of the track's state from the bogie's unexplained motion.

    ``xi_k = Phi xi_{k-1} + L (s_k - A_ss s_{k-1} - B u_{k-1} - A_sx xi_hat_{k-1})``,
    with ``xi_k = Phi xi_{k-1} + nu_x`` and the "measurement" ``A_sx xi_{k-1} + nu_s``;
    ``nu_s``, ``nu_x`` are the correlated noises of one step
    (``model.process_noise``), plus ``noise`` (relative to each state's typical size)
    for the model's error. Solved with python-control's ``dare`` on the
    dual problem, in scaled states like :func:`agents.lqr.discrete_lqr`.
    """
    ns = model.plant.a.shape[0]
    h, phi = model.a[:ns, ns:], model.a[ns:, ns:]
    w = model.process_noise
    d_z, d_x = model.state_scale[:ns], model.state_scale[ns:]
    w_zz = w[:ns, :ns] + np.diag((noise * d_z) ** 2)
    h_s = h * d_x[None, :] / d_z[:, None]
    phi_s = phi * d_x[None, :] / d_x[:, None]
    w_xx = w[ns:, ns:] / np.outer(d_x, d_x)
    w_zz = w_zz / np.outer(d_z, d_z)
    w_xz = w[ns:, :ns] / np.outer(d_x, d_z)
    w_zz = 0.5 * (w_zz + w_zz.T)
    p = _solve_dare(phi_s.T, h_s.T, 0.5 * (w_xx + w_xx.T), w_zz, w_xz, "the track")
    gain_s = (phi_s @ p @ h_s.T + w_xz) @ np.linalg.inv(h_s @ p @ h_s.T + w_zz)
    return gain_s * d_x[:, None] / d_z[None, :]


def state_filter_gain(
    model: TrackAwareDesignModel, noise: NDArray, measurement_noise: NDArray | None = None
) -> NDArray[np.float64]:
    """Steady-state Kalman gain of the joint state ``[s, xi]`` from the observation.

    ``x_hat = x_pred + K (obs - obs_state @ s_pred - obs_command @ u)``, with the step's
    track noise (``model.process_noise``) plus ``noise`` (relative to each bogie
    state's typical size) for the model's error as process noise, and as measurement
    noise ``measurement_noise`` (the RMS of each observation entry's, in its units;
    default :data:`OBSERVATION_NOISE` for all, about the float32 resolution and the
    model's error). Solved with python-control's ``dare`` on the dual problem, in
    scaled states like :func:`agents.lqr.discrete_lqr`.
    """
    ns = model.plant.a.shape[0]
    c = np.hstack([model.obs_state, np.zeros((model.obs_state.shape[0], model.a.shape[0] - ns))])
    d = model.state_scale
    w = model.process_noise.copy()
    w[:ns, :ns] += np.diag((noise * d[:ns]) ** 2)
    a_s, c_s = model.a * d[None, :] / d[:, None], c * d[None, :]
    w_s = w / np.outer(d, d)
    rms = np.full(c.shape[0], OBSERVATION_NOISE) if measurement_noise is None else measurement_noise
    v = np.diag(np.asarray(rms, dtype=np.float64) ** 2)
    p_s = _solve_dare(a_s.T, c_s.T, 0.5 * (w_s + w_s.T), v, None, "the bogie")
    gain_s = p_s @ c_s.T @ np.linalg.inv(c_s @ p_s @ c_s.T + v)
    return gain_s * d[:, None]


def _solve_dare(
    a: NDArray, b: NDArray, q: NDArray, r: NDArray, s: NDArray | None, what: str
) -> NDArray[np.float64]:
    """X of ``X = A'XA - (A'XB + S)(R + B'XB)^-1 (B'XA + S') + Q`` (python-control).

    The filters' equations are stiff (the track's slowest mode is within 0.6 % of the
    unit circle per step): where python-control's (SciPy's balanced) solver gives up,
    SciPy's unbalanced one is tried, then the doubling algorithm
    (:func:`doubling_dare`), before the error.
    """
    errors = (np.linalg.LinAlgError, control.ControlArgument, ValueError)
    try:
        return np.asarray(control.dare(a, b, q, r, s)[0])
    except errors:
        try:
            return solve_discrete_are(a, b, q, r, s=s, balanced=False)
        except errors as exc:
            failed = exc
    try:  # the Schur solvers' reordering can fail where the equation has a solution
        return doubling_dare(a, b, q, r, s)
    except (np.linalg.LinAlgError, ValueError):
        raise ValueError(f"no steady-state Kalman filter of {what}: {failed}") from None


def dare_residual(
    x: NDArray, a: NDArray, b: NDArray, q: NDArray, r: NDArray, s: NDArray | None = None
) -> float:
    """How far ``x`` is from solving the DARE of :func:`_solve_dare`: the largest entry
    of ``A'XA - (A'XB + S)(R + B'XB)^-1 (B'XA + S') + Q - X``, relative to X's largest."""
    s = np.zeros(b.shape) if s is None else s
    cross = a.T @ x @ b + s
    right = a.T @ x @ a - cross @ np.linalg.solve(r + b.T @ x @ b, cross.T) + q
    return float(np.max(np.abs(right - x)) / max(np.max(np.abs(x)), np.finfo(float).tiny))


def doubling_dare(
    a: NDArray,
    b: NDArray,
    q: NDArray,
    r: NDArray,
    s: NDArray | None = None,
    tol: float = 1e-13,
    max_iterations: int = 100,
) -> NDArray[np.float64]:
    """The stabilising X of the DARE of :func:`_solve_dare`, by the structure-preserving
    doubling algorithm (Chu, Fan and Lin, *Linear Algebra Appl.* 396, 2005): each
    iteration doubles the horizon of the Riccati recursion, so a mode within 0.6 % of
    the unit circle takes about ten (nine for the filter that needed it, 2026-12-25), and
    it needs no reordered Schur form. ValueError if it does not converge, or if X does
    not solve the equation.

    Examples
    --------
    >>> import control
    >>> import numpy as np
    >>> from agents.lqg import doubling_dare
    >>> a, b = np.array([[1.0, 0.1], [0.0, 0.99]]), np.array([[0.0], [0.1]])
    >>> q, r = np.eye(2), np.array([[0.5]])
    >>> x = doubling_dare(a, b, q, r)
    >>> bool(np.allclose(x, control.dare(a, b, q, r)[0], rtol=1e-9))
    True
    """
    a, b, q, r = (np.asarray(m, dtype=np.float64) for m in (a, b, q, r))
    r_inv_st = np.linalg.solve(r, (np.zeros(b.shape) if s is None else np.asarray(s)).T)
    a_k = a - b @ r_inv_st  # the cross term S taken into A and Q
    g_k = b @ np.linalg.solve(r, b.T)
    h_k = q - (np.zeros(b.shape) if s is None else np.asarray(s)) @ r_inv_st
    g_k, h_k = 0.5 * (g_k + g_k.T), 0.5 * (h_k + h_k.T)
    identity = np.eye(a.shape[0])
    for _ in range(max_iterations):
        w = identity + g_k @ h_k
        w_a = np.linalg.solve(w, a_k)  # (I + G H)^-1 A
        w_g = np.linalg.solve(w, g_k)  # (I + G H)^-1 G
        h_next = h_k + a_k.T @ h_k @ w_a
        g_k = g_k + a_k @ w_g @ a_k.T
        a_k = a_k @ w_a
        h_next, g_k = 0.5 * (h_next + h_next.T), 0.5 * (g_k + g_k.T)
        step = np.max(np.abs(h_next - h_k))
        h_k = h_next
        if step <= tol * np.max(np.abs(h_k)):
            break
    else:
        raise ValueError(f"the doubling algorithm did not converge in {max_iterations} steps")
    if not np.all(np.isfinite(h_k)) or dare_residual(h_k, a, b, q, r, s) > 1e-8:
        raise ValueError("the doubling algorithm's X does not solve the equation")
    return h_k
