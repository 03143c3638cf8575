"""Run controllers on batches of episodes and summarise what happened.

One implementation for tuning, tests and ``evaluate.py``: every controller sees the
same tracks for the same seeds, and the metrics come from :mod:`rail_env.comfort` on the
recorded infos.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from rail_env.actuators import LagActuator
from rail_env.comfort import (
    MEAN_COMFORT_ZONE,
    crest_factor,
    mean_comfort_vertical,
    mtvv,
    sperling_wz,
    vdv,
    weighted_rms,
)
from rail_env.envs import QuarterBogieVectorEnv
from rail_env.envs.core import BogieBatch, params_dict
from rail_env.model import force_distribution
from rail_env.params import BogieParams
from rail_env.reward import TERMS
from rail_env.system import COACH_ACCEL_ROW

# Samples of the dense coach acceleration per control step (1 ms at 10 ms): Sperling's
# band ends at 30 Hz, and the images of a 10-ms staircase then fold back from 500 Hz.
DENSE_PER_STEP = 10
DENSE_CHUNK_STEPS = 10_000  # control steps solved at a time


class Policy(Protocol):
    def predict(
        self,
        observation: NDArray,
        state: Any = None,
        episode_start: NDArray | None = None,
        deterministic: bool = True,
    ) -> tuple[NDArray, Any]: ...


class ActionReplay:
    """A policy that plays recorded actions ``(steps, episodes, n_commands)``, one step
    per call, from the start again when every episode starts."""

    def __init__(self, actions: NDArray) -> None:
        self.actions, self._k = np.asarray(actions), 0

    def predict(
        self,
        observation: NDArray,
        state: Any = None,
        episode_start: NDArray | None = None,
        deterministic: bool = True,
    ) -> tuple[NDArray, Any]:
        if episode_start is not None and np.all(episode_start):
            self._k = 0
        action = self.actions[self._k]
        self._k += 1
        return action, state


@dataclass
class Episodes:
    """Recorded episodes, arrays shaped ``(steps, episodes, ...)``; SI units."""

    dt: float
    time: NDArray[np.float64]
    state: NDArray[np.float64]
    accel: NDArray[np.float64]
    track: NDArray[np.float64]
    force: NDArray[np.float64]
    weighted_accel: NDArray[np.float64]
    reward: NDArray[np.float64]
    terms: dict[str, NDArray[np.float64]]
    scenarios: list[dict[str, Any]] = field(default_factory=list)
    params: list[dict[str, float]] = field(default_factory=list)  # each episode's bogie
    # The coach acceleration DENSE_PER_STEP times a control step, (steps x that,
    # episodes), from the exact solution between the control instants; NaN for an
    # episode it cannot be solved for (hydraulic servo, bump-stop contact).
    dense_accel: NDArray[np.float64] | None = None
    # Its part that the held commands step at each control instant, (steps, episodes):
    # an ideal actuator's force over the coach's mass; zero for a lag's.
    dense_steps: NDArray[np.float64] | None = None
    dense_per_step: int = 0  # samples of dense_accel per control step
    # The work each actuator does on the bogie in each step, J, (steps, episodes, m):
    # the integral of its force times its stroke's rate (actuator_work, servo_energy).
    work: NDArray[np.float64] | None = None
    # The energy each actuator draws from its supply in each step, J, (steps, episodes,
    # m): an ideal or lag actuator its work where positive (none recovered), the
    # servo P_s times its valve's flow (servo_energy).
    drawn: NDArray[np.float64] | None = None
    # comfort_record's records, built once each (Wz, N_MV and the PSD figure share them)
    _comfort_records: dict[int, tuple[NDArray[np.float64], float]] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )

    @property
    def returns(self) -> NDArray[np.float64]:
        return self.reward.sum(axis=0)

    @property
    def n(self) -> int:
        return self.reward.shape[1]

    # The weighted metrics use the env's streaming weighting filter, run at the RK4
    # sub-step rate: the 100 Hz record of the raw acceleration would alias the content
    # an actuator's stepwise force puts above 50 Hz, where Wk still weighs 0.1-0.4.
    def _per_episode(self, measure: Any) -> NDArray[np.float64]:
        """``measure(record, fs, weighting=None)`` of each episode's weighted coach
        acceleration (weighting=None: the record is weighted already)."""
        fs = 1.0 / self.dt
        return np.array(
            [measure(self.weighted_accel[:, i], fs, weighting=None) for i in range(self.n)]
        )

    def weighted_rms_accel(self) -> NDArray[np.float64]:
        """Weighted (Wk, or the env's weighting) RMS coach acceleration per episode, m/s²."""
        return self._per_episode(weighted_rms)

    def vdv(self) -> NDArray[np.float64]:
        """Vibration dose value of the weighted coach acceleration per episode, m/s^1.75."""
        return self._per_episode(vdv)

    def mtvv(self) -> NDArray[np.float64]:
        """Maximum transient vibration value (running RMS over 1 s, ISO 2631-1) of the
        weighted coach acceleration per episode, m/s²."""
        return self._per_episode(mtvv)

    def crest_factor(self) -> NDArray[np.float64]:
        """Peak over RMS of the weighted coach acceleration per episode."""
        return self._per_episode(crest_factor)

    def comfort_record(self, i: int) -> tuple[NDArray[np.float64], float]:
        """Episode ``i``'s coach acceleration as an accelerometer behind an ideal
        anti-aliasing filter would record it, and its rate (Hz): :attr:`dense_accel`
        with its steps band-limited (:func:`~rail_env.metrics.band_limited_staircase`)
        where it is known, else the record at the control instants. That one folds back
        the steps an ideal actuator's held force puts in the acceleration: Sperling's Wz
        4.5-6.1 % too high for the tuned PID and LQG at 100 Hz, 0.6-0.8 % even at 1 kHz."""
        if i not in self._comfort_records:
            self._comfort_records[i] = self._build_comfort_record(i)
        return self._comfort_records[i]

    def _build_comfort_record(self, i: int) -> tuple[NDArray[np.float64], float]:
        fs = 1.0 / self.dt
        dense = None if self.dense_accel is None else self.dense_accel[:, i]
        if dense is None or self.dense_steps is None or not np.isfinite(dense).all():
            return self.accel[:, i, 0], fs
        steps = self.dense_steps[:, i]
        if not steps.any():  # nothing steps (a lag): the dense record as it is
            return dense, self.dense_per_step * fs
        # rail_env.metrics imports scipy.stats (0.5 s): not for agents.tune --help
        from rail_env.metrics import band_limited_staircase

        per_step = self.dense_per_step
        held = np.repeat(steps, per_step)
        band = band_limited_staircase(steps, self.dt, per_step)
        return dense - held + band, per_step * fs

    def sperling(self) -> NDArray[np.float64]:
        """Sperling's Wz of the coach acceleration per episode, of
        :meth:`comfort_record` (a lag's force has no steps; without a dense record, as
        for the servo, the record at the instants is within 0.01 %)."""
        return np.array([sperling_wz(*self.comfort_record(i)) for i in range(self.n)])

    def peak_accel(self) -> NDArray[np.float64]:
        """Largest ``|u1''|`` per episode, m/s²: of :attr:`dense_accel` where it is known
        (every 1 ms), else of the record at the control instants, which can miss a peak
        between them (the passive coach's after a step by 1 %)."""
        at_instants = np.abs(self.accel[..., 0]).max(axis=0)
        if self.dense_accel is None:
            return at_instants
        dense = np.abs(self.dense_accel).max(axis=0)  # NaN where not known
        return np.where(np.isfinite(dense), dense, at_instants)

    def n_mv_vertical(self) -> NDArray[np.float64]:
        """EN 12299's mean comfort, its vertical term (the worst 5-min zone's 6 a_zP95,
        :func:`~rail_env.comfort.mean_comfort_vertical`) per episode, of
        :meth:`comfort_record`; NaN for an episode shorter than the standard's 5-min
        zone."""
        out = np.full(self.n, np.nan)
        if self.accel.shape[0] * self.dt < MEAN_COMFORT_ZONE - 1e-9:
            return out
        for i in range(self.n):
            out[i] = mean_comfort_vertical(*self.comfort_record(i), "Wb")["n_mv_vertical"]
        return out

    def strokes(self) -> NDArray[np.float64]:
        """Secondary and primary strokes, ``(steps, episodes, 2)``, m."""
        s = self.state
        return np.stack([s[..., 0] - s[..., 1], s[..., 1] - s[..., 2]], axis=-1)

    def max_strokes(self) -> NDArray[np.float64]:
        return np.abs(self.strokes()).max(axis=0)

    def actuator_power(self) -> NDArray[np.float64]:
        """Mean power the actuators draw from their supply per episode, W
        (:attr:`drawn`): an ideal or lag actuator's work on its stroke where a step's is
        positive (none recovered, as an actuator without regeneration supplies it); a
        servo's supply pressure times its valve's flow, what its pump gives at constant
        pressure, whatever the oil column stores and gives back."""
        return self.step_drawn().sum(axis=(0, 2)) / self._seconds()

    def net_actuator_power(self) -> NDArray[np.float64]:
        """The mean net mechanical power the actuators put into the bogie, W: their work
        on their strokes, what they absorb counted against it; below zero they take
        more energy out of the bogie than they put in, as a damper does."""
        return self.step_work().sum(axis=(0, 2)) / self._seconds()

    def step_work(self) -> NDArray[np.float64]:
        """Each actuator's work on the bogie in each step, J, ``(steps, episodes, m)``."""
        if self.work is None:
            raise ValueError("these episodes were recorded without the actuators' work")
        return self.work

    def step_drawn(self) -> NDArray[np.float64]:
        """The energy each actuator draws from its supply in each step, J, ``(steps,
        episodes, m)``."""
        if self.drawn is None:
            raise ValueError("these episodes were recorded without the actuators' energy")
        return self.drawn

    def _seconds(self) -> float:
        return self.reward.shape[0] * self.dt

    def bump_stop_steps(self) -> NDArray[np.int64]:
        """Steps in contact with a bump stop, per episode."""
        return (self.terms["bump_stop"] > 0).sum(axis=0)

    def stop_contact_time(self) -> NDArray[np.float64]:
        """Time in contact with a bump stop (at the control instants) per episode, s."""
        return self.bump_stop_steps().astype(np.float64) * self.dt

    def wheel_load_changes(self) -> NDArray[np.float64]:
        """Dynamic wheel load ``dQ / Q_static`` at each step, ``(steps, episodes)``: dQ =
        k3 (t - u3), positive when the wheel presses harder, and Q_static the weight of
        the episode's own bogie (a tare coach's wheel lifts off at a smaller dQ)."""
        bogies = [BogieParams.from_dict(p) for p in self.params]
        stiffness = np.array([b.contact_stiffness for b in bogies])
        weight = np.array([b.static_wheel_load for b in bogies])
        return stiffness * (self.track - self.state[..., 2]) / weight

    def max_wheel_load_change(self) -> NDArray[np.float64]:
        """Largest ``|dQ| / Q_static`` per episode."""
        return np.abs(self.wheel_load_changes()).max(axis=0)

    def max_wheel_unloading(self) -> NDArray[np.float64]:
        """Largest ``-dQ / Q_static`` per episode (0 if the load never falls). At 1 the
        wheel would lift off the rail: the linear contact spring does not model that, it
        pulls the wheel down instead."""
        return np.maximum(-self.wheel_load_changes(), 0.0).max(axis=0)


def check_spaces(policy: Any, sim: BogieBatch) -> None:
    """Raise ValueError if ``policy`` declares spaces (an SB3 model trained outside
    ``train.py``, say) whose shapes are not those of ``sim``'s env.

    Such a policy has no ``check_env``; without this, an observation of another size
    fails deep in its ``predict`` with no word of the env.
    """
    config = sim.config
    for what, env_shape in (
        ("observation", (len(sim.observation_layout.names),)),
        ("action", (sim.n_commands,)),
    ):
        shape = getattr(getattr(policy, f"{what}_space", None), "shape", None)
        if shape is not None and tuple(shape) != env_shape:
            raise ValueError(
                f"the policy's {what} space has shape {tuple(shape)}, the env's "
                f"{env_shape} (placement={config.placement!r}, "
                f"observation={config.observation!r}, "
                f"preview_seconds={config.preview_seconds!r}): give the env arguments "
                "the policy was trained on"
            )


def run_episodes(
    policy: Policy,
    env_kwargs: dict[str, Any],
    seeds: list[int],
    options: dict[str, Any] | list[dict[str, Any]] | None = None,
    dense: bool = True,
    dense_per_step: int = DENSE_PER_STEP,
) -> Episodes:
    """One episode per seed, all in one batched env; ``policy.predict`` drives it.

    Parameters
    ----------
    policy
        Anything with SB3's ``predict`` (controllers, PPO agents, SB3 models). If it
        has a ``check_env(env)``, as controllers and PPO agents do, it is called first:
        a policy built or trained for another env (placement, actuator, dt,
        observation) raises ValueError. Otherwise its ``observation_space`` and
        ``action_space``, if it has them (SB3 models do), must have the env's shapes.
    env_kwargs
        Keyword arguments of QuarterBogie-v0.
    seeds
        Track seeds, one episode each.
    options
        Reset options (e.g. ``{"track": "step"}``): one dict for every episode, or one
        per episode.
    dense
        Also solve for the coach acceleration between the control instants
        (:attr:`Episodes.dense_accel`, what :meth:`Episodes.sperling` needs; about a
        sixth more time). False leaves it None, for callers that need no Sperling Wz.
    dense_per_step
        Its samples per control step (10: every 1 ms at the 10-ms step).

    Raises
    ------
    ValueError
        If ``seeds`` is empty, ``env_kwargs`` are not valid, or ``policy`` does not fit
        the env.

    Examples
    --------
    The passive bogie under a 10 mm step: the coach overshoots to 1.726 times the step
    0.147 s after it (REFERENCE §1; here sampled every 10 ms):

    >>> import gymnasium as gym
    >>> import rail_env
    >>> from agents import make_controller
    >>> from agents.rollout import run_episodes
    >>> kw = {"track": "step", "step_amplitude": 0.01, "step_time": 0.0, "episode_seconds": 2.0}
    >>> passive = make_controller("passive", gym.make("QuarterBogie-v0", **kw))
    >>> episodes = run_episodes(passive, kw, seeds=[0])
    >>> coach = episodes.state[:, 0, 0]  # m, one column per episode
    >>> round(float(coach.max()) / 0.01, 2), float(episodes.time[coach.argmax(), 0])
    (1.72, 0.15)
    """
    if isinstance(seeds, str | bytes) or not hasattr(seeds, "__len__"):
        raise ValueError(f"seeds must be a list of track seeds, one per episode, got {seeds!r}")
    if len(seeds) == 0:
        raise ValueError("seeds is empty: give one track seed per episode to run")
    envs = QuarterBogieVectorEnv(num_envs=len(seeds), **env_kwargs)
    check_env = getattr(policy, "check_env", None)
    if callable(check_env):  # a controller or PPO policy built for another env
        check_env(envs)
    else:
        check_spaces(policy, envs.sim)
    obs, _ = envs.reset(seed=list(seeds), options=options)
    start_state, start_force = envs.sim.state[:, :6].copy(), envs.sim.force.copy()
    steps = envs.config.max_steps
    n = len(seeds)
    m = envs.sim.n_commands
    rec = {
        "time": np.zeros((steps, n)),
        "state": np.zeros((steps, n, 6)),
        "accel": np.zeros((steps, n, 3)),
        "track": np.zeros((steps, n)),
        "force": np.zeros((steps, n, m)),
        "weighted_accel": np.zeros((steps, n)),
        "reward": np.zeros((steps, n)),
    }
    terms = {t: np.zeros((steps, n)) for t in TERMS}
    scenarios = [dict(s) for s in envs.sim.scenarios]
    params = [params_dict(p) for p in envs.sim.env_params]
    # every state variable at each control instant and the commands held over each
    # step, for the accelerations between the instants (dense_accelerations) and the
    # servo's energy (servo_energy)
    servo = envs.config.actuator == "hydraulic"
    keep = dense or servo
    full_state = np.zeros((steps + 1 if keep else 0, n, envs.sim.state.shape[1]))
    held = np.zeros((steps, n, m))  # the clipped commands, held over each step
    if keep:
        full_state[0] = envs.sim.state
    start = np.ones(n, dtype=bool)
    for k in range(steps):
        answer = policy.predict(obs, episode_start=start, deterministic=True)
        if not (isinstance(answer, tuple) and len(answer) == 2):
            raise TypeError(
                f"{type(policy).__name__}.predict must return (actions, state), as SB3's "
                f"predict does; it returned {type(answer).__name__}"
            )
        action = answer[0]
        start[:] = False
        obs, reward, _, _, info = envs.step(action)
        held[k] = envs.sim.command
        if keep:
            full_state[k + 1] = envs.sim.state
        rec["reward"][k] = reward
        for key in ("time", "state", "accel", "track", "force", "weighted_accel"):
            rec[key][k] = info[key]
        for t in TERMS:
            terms[t][k] = info["reward_terms"][t]
    dense_accel, dense_steps = (
        dense_accelerations(envs, full_state, held, terms["bump_stop"], dense_per_step)
        if dense
        else (None, None)
    )
    if servo:
        work, drawn = servo_energy(envs, full_state, held)
    else:
        work = actuator_work(envs, start_state, start_force, rec["state"], rec["force"], held)
        drawn = work.clip(min=0.0)  # none recovered
    return Episodes(
        dt=envs.config.dt,
        work=work,
        drawn=drawn,
        terms=terms,
        scenarios=scenarios,
        params=params,
        dense_accel=dense_accel,
        dense_steps=dense_steps,
        dense_per_step=dense_per_step if dense else 0,
        **rec,
    )


# Gauss-Legendre nodes and weights on [0, 1]: a step's work integral, exact for a
# held force times the Hermite cubic's stroke rate.
_GAUSS_NODES, _GAUSS_WEIGHTS = np.polynomial.legendre.leggauss(8)  # on [-1, 1]
_WORK_NODES, _WORK_WEIGHTS = (_GAUSS_NODES + 1.0) / 2.0, _GAUSS_WEIGHTS / 2.0


def actuator_work(
    envs: QuarterBogieVectorEnv,
    start_state: NDArray[np.float64],
    start_force: NDArray[np.float64],
    state: NDArray[np.float64],
    force: NDArray[np.float64],
    commands: NDArray[np.float64],
) -> NDArray[np.float64]:
    """The work of each actuator on the bogie in each control step, J, ``(steps, N, m)``,
    from the states (``(steps, N, 6)``, absolute), forces (``(steps, N, m)``) and the
    clipped commands held (``(steps, N, m)``) of each step, and the state and force at
    the start (``(N, 6)``, ``(N, m)``).

    The work is the integral of the force times the rate of the actuator's stroke in
    the force's direction (:func:`~rail_env.model.force_distribution`: a secondary
    actuator pushes the coach up and the frame down, so its stroke is ``u1 - u2``).
    Within a step the stroke is the cubic through its values and rates at the step's
    ends, and the force an ideal actuator's held one (its work then exact: the force
    times the stroke's change) or a lag's exponential approach to its command (exact);
    8-point Gauss-Legendre. The servo's is :func:`servo_energy`'s.

    Examples
    --------
    A secondary force F held until the coach has settled stretches the secondary spring
    by F / k1: the actuator has put in F² / k1, half of it in the spring, half lost in
    the dampers on the way.

    >>> import numpy as np
    >>> from agents.rollout import ActionReplay, run_episodes
    >>> from rail_env.params import BogieParams
    >>> kw = {"track": "step", "step_amplitude": 1e-9, "episode_seconds": 10.0}
    >>> replay = ActionReplay(np.full((1000, 1, 1), 0.5))  # 6 kN of a 12 kN actuator
    >>> episodes = run_episodes(replay, kw, [0])
    >>> work = float(episodes.work.sum())
    >>> round(work, 6), round(6e3**2 / BogieParams().secondary_stiffness, 6)
    (6.206897, 6.206897)
    """
    kind = envs.config.actuator
    if kind not in ("ideal", "lag"):
        raise ValueError(f"actuator_work is for the ideal and lag actuators, not {kind!r}")
    dt = envs.config.dt
    along = force_distribution(envs.config.placement)  # (3, m)
    u = np.concatenate([start_state[None], state])  # (steps + 1, N, 6)
    stroke, rate = u[..., :3] @ along, u[..., 3:] @ along  # (steps + 1, N, m)
    t = _WORK_NODES[:, None, None, None]  # (nodes, 1, 1, 1), fractions of the step
    s0, s1, v0, v1 = stroke[:-1], stroke[1:], rate[:-1] * dt, rate[1:] * dt
    rate_at = (
        (6 * t**2 - 6 * t) * (s0 - s1) + (3 * t**2 - 4 * t + 1) * v0 + (3 * t**2 - 2 * t) * v1
    ) / dt  # the cubic's rate at the nodes, (nodes, steps, N, m)
    if kind == "ideal":
        force_at = force[None]
    else:  # from each step's starting force toward its command
        f0 = np.concatenate([start_force[None], force[:-1]])
        lags = [a for a in envs.sim.systems[0].actuators if isinstance(a, LagActuator)]
        target = commands * np.array([a.force_max for a in lags])
        decay = np.exp(-t * dt / np.array([a.time_constant for a in lags]))
        force_at = target + (f0 - target) * decay
    return dt * np.tensordot(_WORK_WEIGHTS, force_at * rate_at, axes=1)


def servo_energy(
    envs: QuarterBogieVectorEnv, full_state: NDArray[np.float64], commands: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The hydraulic actuators' work on the bogie and the energy they draw from their
    supply in each control step of the episodes just run in ``envs``, J, each ``(steps,
    N, m)``, from every state variable at the control instants (``full_state``,
    ``(steps + 1, N, n)``) and the clipped commands held (``(steps, N, m)``).

    Each step is integrated again from its start, as the env integrated it, with the
    two energies' rates summed over the RK4 stages
    (:meth:`~rail_env.integrator.RK4Integrator.servo_energy`): the servo's pressure
    moves within a step more than the steps' ends tell.

    Examples
    --------
    With the valve closed (no command) the servo draws nothing from its supply, while
    its oil column, a spring, takes work from the bogie's motion and gives it back:

    >>> import numpy as np
    >>> from agents.rollout import ActionReplay, run_episodes
    >>> kw = {"actuator": "hydraulic", "track": "step", "step_amplitude": 0.01,
    ...       "step_time": 0.0, "episode_seconds": 2.0}
    >>> closed = run_episodes(ActionReplay(np.zeros((200, 1, 1))), kw, [0])
    >>> float(closed.drawn.sum()), bool(closed.work.min() < 0 < closed.work.max())
    (0.0, True)
    """
    steps, n = commands.shape[:2]
    work, drawn = np.zeros(commands.shape), np.zeros(commands.shape)
    dt = envs.config.dt
    for i in range(n):
        integ, track = envs.sim.integrators[i], envs.sim.tracks[i]
        for first in range(0, steps, DENSE_CHUNK_STEPS):  # an hour's run in bounded memory
            rows = slice(first, min(steps, first + DENSE_CHUNK_STEPS))
            t0 = np.arange(rows.start, rows.stop) * dt
            _, work[rows, i], drawn[rows, i] = integ.servo_energy(
                full_state[rows, i], commands[rows, i], t0, track
            )
    return work, drawn


def dense_accelerations(
    envs: QuarterBogieVectorEnv,
    full_state: NDArray[np.float64],
    commands: NDArray[np.float64],
    stop_term: NDArray[np.float64],
    per_step: int = DENSE_PER_STEP,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The coach acceleration of each episode just run in ``envs``, ``per_step`` times
    a control step, ``(steps x per_step, episodes)``: the exact solution of its
    linear bogie between the control instants from the states there (``full_state``,
    ``(steps + 1, episodes, n)``), the commands held (``(steps, episodes, m)``) and its
    track sampled as densely. NaN for an episode that touched a bump stop
    (``stop_term``) or whose actuator is not linear. Also its part that the commands
    step, ``(steps, episodes)``."""
    dt, steps, n = envs.config.dt, commands.shape[0], commands.shape[1]
    out = np.full((steps, per_step, n), np.nan)
    stepped = np.full((steps, n), np.nan)
    within = np.linspace(0.0, dt, per_step + 1)[None, :]
    for i in range(n):
        system = envs.sim.systems[i]
        if not system.is_linear or np.any(stop_term[:, i] > 0):
            continue
        for first in range(0, steps, DENSE_CHUNK_STEPS):  # an hour's run in bounded memory
            rows = slice(first, min(steps, first + DENSE_CHUNK_STEPS))
            times = np.arange(rows.start, rows.stop)[:, None] * dt + within  # (K, R + 1)
            levels = np.asarray(envs.sim.tracks[i].level(times.ravel())).reshape(times.shape)
            acc = system.held_command_accelerations(
                full_state[rows, i], commands[rows, i], levels, dt
            )
            out[rows, :, i] = acc[..., 0]
        # the coach's row of the command matrix: what a held command adds at once
        stepped[:, i] = commands[:, i] @ system.command_matrix[COACH_ACCEL_ROW]  # clipped
    return out.reshape(steps * per_step, n), stepped
