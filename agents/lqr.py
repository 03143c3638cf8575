"""Discrete LQR on the linear(ised) bogie, with the reward's own quadratic cost."""

from __future__ import annotations

from dataclasses import dataclass, replace

import control
import numpy as np
from numpy.typing import NDArray

from agents.base import Controller, shipped_gains
from rail_env.actuators import HydraulicActuator
from rail_env.envs.core import BogieBatch, EnvConfig, ObservationLayout
from rail_env.params import is_number
from rail_env.user_warnings import warn_user


def discrete_lqr(
    a: NDArray,
    b: NDArray,
    q: NDArray,
    r: NDArray,
    n: NDArray | None = None,
    scale: NDArray | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Gain K (u = -K x) and Riccati solution P of ``sum x'Qx + u'Ru + 2x'Nu`` (python-control).

    ``scale``: typical magnitude of each state; the Riccati equation is solved for
    ``x / scale`` (states here span metres, m/s, pascals and filter units: unscaled,
    the symplectic pencil is too ill-conditioned for the solver), then mapped back.

    Examples
    --------
    >>> import numpy as np
    >>> from agents.lqr import discrete_lqr
    >>> k, p = discrete_lqr(np.array([[1.0]]), np.array([[1.0]]), np.eye(1), np.eye(1))
    >>> round(float(p[0, 0]), 6)  # P = 1 + P - P²/(1 + P)  ->  P = golden ratio
    1.618034
    """
    n = n if n is not None else np.zeros((a.shape[0], b.shape[1]))
    d = np.ones(a.shape[0]) if scale is None else np.asarray(scale, dtype=float)
    a_s, b_s = a * d[None, :] / d[:, None], b / d[:, None]
    q_s, n_s = q * np.outer(d, d), n * d[:, None]
    try:
        k_s, p_s, _ = control.dlqr(a_s, b_s, q_s, r, n_s)
    except (np.linalg.LinAlgError, control.ControlArgument, ValueError) as exc:
        raise ValueError(f"no stabilising LQR solution for these weights: {exc}") from None
    k_s, p_s = np.asarray(k_s), np.asarray(p_s)
    return k_s / d[None, :], p_s / np.outer(d, d)


@dataclass(frozen=True)
class LinearDesignModel:
    """The control-step model ``s' = A s + B u`` and the reward's quadratic cost on it.

    ``s = [u1 - t, u2 - t, u3 - t, u1', u2', u3', actuator states, filter states]``: the
    state relative to a level track, so the track's slow wander drops out and its
    changes are the disturbance. Per-step cost ``s'Qs + u'Ru + 2 s'Nu`` equals the
    reward's quadratic terms (comfort, strokes, effort, wheel load) exactly for a
    level track; the bump-stop term and the saturation are not in it.
    """

    a: NDArray[np.float64]
    b: NDArray[np.float64]
    q: NDArray[np.float64]
    r: NDArray[np.float64]
    n: NDArray[np.float64]
    state_from_obs: NDArray[np.float64] | None  # s = state_from_obs @ full observation
    state_scale: NDArray[np.float64]  # typical magnitude of each state


def _control_step_map(sim: BogieBatch) -> NDArray[np.float64]:
    """Rows ``[z', w', y]`` of the control-step map; linearised at rest if nonlinear."""
    integ = sim.integrator
    n, nf, nl, m = sim._n, sim._nf, sim._nl, sim.n_commands
    if integ.sample_map is not None:
        return integ.sample_map[: n + nf + 1]
    # Hydraulics: central differences of the RK4 step about the origin.
    system = sim.system
    typical = np.concatenate(
        [
            np.full(3, 0.01),
            np.full(3, 0.1),
            np.ones(n - 6),
            sim._filter_scale,
            np.full(nl, 0.01),
            np.ones(m),
        ]
    )
    for act, sl in zip(system.actuators, system.actuator_slices, strict=True):
        if isinstance(act, HydraulicActuator):
            typical[sl] = (act.spool_max, act.supply_pressure)
    eps = 1e-6 * typical
    size = n + nf + nl + m
    inputs = np.vstack([np.diag(eps), -np.diag(eps)])
    z, w = inputs[:, :n], inputs[:, n : n + nf]
    levels, u = inputs[:, n + nf : n + nf + nl], inputs[:, n + nf + nl :]
    res = integ._run(z, w, u, integ._regular_pieces(integ.stage_levels(levels)), stops=False)
    out = np.hstack([res.state, res.filter_state, res.weighted_accel[:, None]])
    return ((out[:size] - out[size:]) / (2.0 * eps[:, None])).T


@dataclass(frozen=True)
class ControlStepModel:
    """One control step of the bogie in coordinates relative to the track level at its start.

    ``s' = a s + b u + levels_s @ dlevel - position_mask * dlevel[-1]`` and the weighted
    coach acceleration ``y = c_y s + d_y u + levels_y @ dlevel``, where ``dlevel`` holds
    the track level at ``t_k + sample_offsets`` minus the level at ``t_k``. ``outputs``
    and ``weights`` give the reward's quadratic terms (see :func:`reward_cost`). The
    env's observation after a step is ``obs_state @ s' + obs_command @ u``.
    ``state_from_obs`` reads ``s`` off the ``full`` observation (None for another);
    ``state_scale`` is what one unit of each state's ``full`` observation means.
    """

    a: NDArray[np.float64]
    b: NDArray[np.float64]
    c_y: NDArray[np.float64]
    d_y: NDArray[np.float64]
    levels_s: NDArray[np.float64]
    levels_y: NDArray[np.float64]
    position_mask: NDArray[np.float64]
    sample_offsets: NDArray[np.float64]
    outputs: tuple[NDArray[np.float64], ...]  # o_z, o_w, o_y, o_u: post-step -> q
    weights: NDArray[np.float64]  # of the rows of q
    obs_state: NDArray[np.float64]
    obs_command: NDArray[np.float64]
    state_from_obs: NDArray[np.float64] | None
    state_scale: NDArray[np.float64]

    @property
    def design(self) -> LinearDesignModel:
        """The level-track design model (the LQR's)."""
        q, r, nn = reward_cost(self, self.a, self.b, self.c_y)
        return LinearDesignModel(self.a, self.b, q, r, nn, self.state_from_obs, self.state_scale)


def control_step_model(config: EnvConfig) -> ControlStepModel:
    """The control-step map of an env configuration, relative to the track (a preview
    of the track, if the env has one, is not part of it; nor is its sensor noise)."""
    config = replace(
        config,
        preview_seconds=0.0,
        preview_points=None,
        preview_error=0.0,
        preview_offset=0.0,
        sensor_noise=0.0,
    )
    sim = BogieBatch(config, 1)
    full = (
        sim if config.observation == "full" else BogieBatch(replace(config, observation="full"), 1)
    )
    from_full = _state_from_obs(full)
    n, nf, nl, m = sim._n, sim._nf, sim._nl, sim.n_commands
    step = _control_step_map(sim)
    # Inputs of the step map: [z, w, levels, u]; a level track t shifts z by t * e.
    e = np.zeros(n + nf)
    e[:3] = 1.0
    cols_s = np.r_[0 : n + nf]
    cols_l = np.r_[n + nf : n + nf + nl]
    cols_u = np.r_[n + nf + nl : n + nf + nl + m]
    out = sim.outputs[0]
    rows_q = slice(sim.obs_dim, sim.obs_dim + sim._n_q)
    o_z, o_w = out[rows_q, :n], out[rows_q, n : n + nf]
    o_y, o_u = out[rows_q, n + nf], out[rows_q, n + nf + 2 :]
    return ControlStepModel(
        a=step[: n + nf][:, cols_s],
        b=step[: n + nf][:, cols_u],
        c_y=step[n + nf][cols_s],
        d_y=step[n + nf][cols_u],
        levels_s=step[: n + nf][:, cols_l],
        levels_y=step[n + nf][cols_l],
        position_mask=e,
        sample_offsets=sim.integrator.sample_offsets.copy(),
        outputs=(o_z, o_w, o_y, o_u),
        weights=sim._term_matrix @ sim.weights,
        obs_state=out[: sim.obs_dim, : n + nf],
        obs_command=out[: sim.obs_dim, n + nf + 2 :],
        state_from_obs=from_full if sim is full else None,
        state_scale=np.abs(from_full).max(axis=1),
    )


def reward_cost(
    step: ControlStepModel, a: NDArray, b: NDArray, c_y: NDArray
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Q, R, N of the reward's quadratic terms for a model ``x' = a x + b u`` whose first
    rows are the bogie's relative state ``s`` (and ``y = c_y x + d_y u``)."""
    o_z, o_w, o_y, o_u = step.outputs
    n = o_z.shape[1]
    ns = n + o_w.shape[1]
    c_q = o_z @ a[:n] + o_w @ a[n:ns] + np.outer(o_y, c_y)
    d_q = o_z @ b[:n] + o_w @ b[n:ns] + np.outer(o_y, step.d_y) + o_u
    w = step.weights[:, None]
    q, r, nn = c_q.T @ (w * c_q), d_q.T @ (w * d_q), c_q.T @ (w * d_q)
    return 0.5 * (q + q.T), 0.5 * (r + r.T), nn  # symmetric up to rounding


def design_model(config: EnvConfig) -> LinearDesignModel:
    """Build the LQR design model of an env configuration (``observation="full"``)."""
    if config.observation != "full":
        raise ValueError(
            "the LQR controller needs the privileged state: make the env with "
            f"observation='full' (it has observation={config.observation!r})"
        )
    return control_step_model(config).design


def _state_from_obs(sim: BogieBatch) -> NDArray[np.float64]:
    layout = sim.observation_layout
    n, nf = sim._n, sim._nf
    needed = [f"{mass}_relative_displacement" for mass in ("coach", "frame", "wheel")]
    if any(name not in layout.names for name in needed):
        raise ValueError(
            "the LQR controller needs the privileged state: make the env with "
            f"observation='full' (it has {list(layout.names)})"
        )
    s_obs = np.zeros((n + nf, len(layout.names)))
    for j, mass in enumerate(("coach", "frame", "wheel")):
        s_obs[j, layout.index(f"{mass}_relative_displacement")] = 1.0
        s_obs[3 + j, layout.index(f"{mass}_velocity")] = 1.0
    system = sim.system
    for act, sl in zip(system.actuators, system.actuator_slices, strict=True):
        if act.state_names == ("force",):
            s_obs[sl.start, layout.index(f"{act.across}_force")] = 1.0
        elif isinstance(act, HydraulicActuator):
            s_obs[sl.start, layout.index(f"{act.across}_spool")] = 1.0
            s_obs[sl.start + 1, layout.index(f"{act.across}_force")] = 1.0 / act.area
    for k in range(nf):
        s_obs[n + k, layout.index(f"comfort_filter_{k}")] = 1.0
    return s_obs * layout.scales[None, :]


class LQRController(Controller):
    """Discrete LQR, ``u = -K s``, on the env's ``full`` observation.

    **Model.** One control step of the bogie, actuator and weighting filter, exactly as
    the env integrates it (the RK4 control-step map), in coordinates relative to the
    track. For the hydraulic actuator the map is linearised about rest (orifice flow
    ``gamma x_v sqrt(P_s)``). **Cost.** The reward's comfort, stroke, effort and
    wheel-load terms with the env's weights, expressed on ``(s, u)``.

    **Where it is not optimal.** It is optimal for the quadratic part of the reward
    when the track *velocity* is white noise (a random-walk profile), and there it has
    the lowest cost of the baselines (tested). It ignores the saturation of the command
    (clipped to [-1, 1]), the bump stops and their penalty, the hydraulic nonlinearity
    away from rest (pressure near supply, the orifice's square root), and above all the
    colour of real track spectra: FRA and German profiles have most of their power at
    long wavelengths, their velocity is far from white, and a controller with memory
    can exploit that. Measured on held-out FRA-4 tracks at 30 m/s (ideal secondary
    actuator), the tuned PID's episode cost is about 200 against LQR's 310 (LQR also
    saturates the actuator 21 % of the time); on a random-walk track LQR wins (439
    against 472). A learned policy should therefore be compared with both.

    Parameters
    ----------
    config, layout
        The env (use :meth:`from_env`); it must have ``observation="full"``.
    weight_scale : float, optional
        Multiplies R (>1: gentler); 1 is exactly the reward's weights. Below 1 the
        joint cost of state and command is no longer positive semi-definite (R and the
        cross term N come from the same outputs) and the Riccati equation may have no
        solution; for a cheaper force design for other reward weights
        (:class:`agents.lqg.LQGController` takes ``design_weights``). Default: the
        tuned value shipped for the case (tuning can only help with what the
        quadratic cost leaves out: saturation, actuator nonlinearity); if that value,
        tuned for another control period or weighting, is below 1 and has no solution
        on this env, 1, with a warning.

    Examples
    --------
    >>> import gymnasium as gym
    >>> import numpy as np
    >>> import rail_env
    >>> from agents import make_controller
    >>> env = gym.make("QuarterBogie-v0", observation="full", track="random")
    >>> lqr = make_controller("lqr", env)  # the shipped weight_scale of the case
    >>> names = env.unwrapped.observation_layout.names
    >>> rising = np.zeros(len(names), np.float32)
    >>> rising[names.index("coach_velocity")] = 0.5
    >>> action, _ = lqr.predict(rising)
    >>> action.shape, bool(action[0] < 0)  # the coach rising: the force pulls it down
    ((1,), True)
    """

    name = "lqr"

    def __init__(
        self, config: EnvConfig, layout: ObservationLayout, weight_scale: float | None = None
    ) -> None:
        super().__init__(config, layout)
        record = None
        if weight_scale is None:
            record = shipped_gains("lqr", config)
            weight_scale = 1.0 if record is None else float(record["gains"]["weight_scale"])
        self.weight_scale = weight_scale
        if not (is_number(weight_scale) and weight_scale > 0):
            raise ValueError(f"weight_scale must be a finite number > 0, got {weight_scale!r}")
        self.model = design_model(config)
        m = self.model
        try:
            self.gain, self.riccati = discrete_lqr(
                m.a, m.b, m.q, weight_scale * m.r, m.n, scale=m.state_scale
            )
        except ValueError as exc:
            if record is None or weight_scale >= 1.0:  # the caller's weight, or no way out
                raise
            # A shipped weight below 1, tuned for another env (another control period or
            # weighting), can leave the cost indefinite here; 1 is the reward's own cost.
            elsewhere = record.get("tuned_elsewhere")
            tuned = f"another env ({'; '.join(elsewhere)})" if elsewhere else "this env"
            warn_user(
                f"the shipped LQR weight_scale {weight_scale:.4g}, tuned for {tuned}, has no "
                f"stabilising solution on this one ({exc}): "
                "LQR uses weight_scale 1, the reward's own weights (python -m agents.tune "
                "--controller lqr tunes it for this env)"
            )
            self.weight_scale = 1.0
            self.gain, self.riccati = discrete_lqr(m.a, m.b, m.q, m.r, m.n, scale=m.state_scale)
        assert m.state_from_obs is not None  # design_model insists on the full observation
        self.gain_obs = self.gain @ m.state_from_obs

    def _act(self, obs: NDArray[np.float64]) -> NDArray[np.float64]:
        return -(obs @ self.gain_obs.T)
