"""The batched simulation behind both envs: N bogies, their tracks, observations and rewards.

:class:`QuarterBogieEnv` is this with N = 1 and :class:`QuarterBogieVectorEnv` with N
bogies, so a batched run and N single runs with the same seeds follow the same
arithmetic. Randomness enters only through the per-env generators the caller passes.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from gymnasium import error as gym_error
from numpy.typing import NDArray
from threadpoolctl import ThreadpoolController

from rail_env.actuators import HydraulicActuator, check_actuator, check_actuator_options
from rail_env.comfort import check_weighting
from rail_env.compiled_rk4 import (
    add_sensor_noise,
    finish_fast_rows,
    finish_nonlinear_rows,
    linear_step_one,
    load_inputs,
    nonlinear_step_one,
    rewards_of_rows,
    run_lanes,
    run_regular,
    track_ahead,
)
from rail_env.integrator import RK4Integrator
from rail_env.model import check_placement
from rail_env.params import (
    BogieParams,
    SuspensionLimits,
    is_number,
    near_choice,
    near_names,
    plain,
    plain_fields,
)
from rail_env.reward import (
    COMFORT_REF,
    PENETRATION_REF,
    TERMS,
    RewardWeights,
    normalisers,
    term_matrix,
)
from rail_env.scenarios import (
    PROFILE_START_RANDOM,
    TRACK_KINDS,
    TrackOptions,
    check_track_kind,
    check_track_size,
    is_profile,
    make_track,
    warn_if_mixed_overrides,
    warn_if_unused_options,
    warn_if_unused_reset_options,
)
from rail_env.system import SuspensionSystem
from rail_env.tracks import (
    GENERIC,
    ProfilePool,
    ProfileTrack,
    Track,
    sample_tracks,
    sampling_code,
    warn_if_steep,
)
from rail_env.user_warnings import RailEnvWarning, UnitWarning, warn_user

OBSERVATIONS: tuple[str, ...] = ("sensors", "full")
_OTHER = {"sensors": "full", "full": "sensors"}

# Observation scales (typical magnitudes on a typical track; see the env docstring).
VELOCITY_SCALE = 0.05  # m/s
COACH_ACCEL_SCALE = 0.5  # m/s²
FRAME_ACCEL_SCALE = 2.0  # m/s²
STROKE_SCALE_FRACTION = 0.1  # of the clearance
RELATIVE_DISPLACEMENT_SCALE = 0.005  # m
TRACK_AHEAD_SCALE = 0.005  # m, the preview's level differences
PREVIEW_ERROR_SPACING = 0.25  # m: preview_error is white on this grid, linear in between
# Preview errors, RMS m, above which a value is mm given for m, most likely: the track's
# own level is millimetres, and a 50-m position error is no preview of its wavelengths.
LARGEST_PREVIEW_ERRORS = {"preview_error": 0.05, "preview_offset": 50.0}
PREVIEW_OFFSET_SIGMAS = 10.0  # a random track covers a preview's offset out to this many RMS
# Bounds on the settings, with their reasons (the checks' messages give them).
MAX_DT = 0.1  # s: 10 Hz control, three samples a period of the coach's 3.1-Hz bounce
MAX_PREVIEW_SECONDS = 10.0  # s: the preview MPC's gain saturates by 0.2-0.5 s
MAX_PREVIEW_POINTS = 1000  # observation entries of the preview

# randomize_params ranges.
# Tare to fully laden, as fractions of the given coach mass: 6.8-9.2 t for the paper's 8 t
COACH_MASS_FRACTIONS = (0.85, 1.15)
SPRING_DAMPER_SPREAD = 0.10  # +-10 % on every stiffness and damping
_SPREAD_FIELDS = (
    "secondary_stiffness",
    "secondary_damping",
    "primary_stiffness",
    "primary_damping",
    "contact_stiffness",
)

LEVEL_CHUNK_STEPS = 64  # control steps of track samples computed at once per env
NOISE_CHUNK_STEPS = 256  # control steps of sensor noise drawn at once per env: a refill is
# one generator call per env, and with 64 those calls took a 4096-env batch to 0.55x its rate
LARGEST_SENSOR_NOISE = 1.0  # RMS in an entry's scale: above it, warned of (a percentage?)
OBS_BOUND = 1e4  # observations are clipped to +-OBS_BOUND (far beyond any real input)
# From this many envs on, a batch step runs on one BLAS thread: on an idle machine that
# is as fast, and with other threads busy (a learner's) OpenBLAS's threads made a
# 4096-env step 3-5x slower (benchmarks/bench_env.py prints both).
SINGLE_THREAD_BLAS_FROM = 256


@functools.cache
def _blas() -> ThreadpoolController:
    return ThreadpoolController().select(user_api="blas")


@dataclass(frozen=True)
class EnvConfig:
    """Validated settings shared by the single and the vector env (see the env docstring).

    Examples
    --------
    >>> from rail_env.envs.core import EnvConfig
    >>> config = EnvConfig.from_kwargs(placement="both", track="random", speed=40.0)
    >>> config.placement, config.track, config.track_options.speed, config.dt
    ('both', 'random', 40.0, 0.01)
    >>> EnvConfig.from_kwargs(placment="both")
    Traceback (most recent call last):
    ...
    TypeError: unknown argument(s) ['placment'] ('placment': did you mean 'placement'?); ...
    """

    placement: str = "secondary"
    actuator: str = "ideal"
    track: str = "mixed"
    track_options: TrackOptions = field(default_factory=TrackOptions)
    dt: float = 0.01
    episode_seconds: float = 10.0
    observation: str = "sensors"
    weighting: str = "Wk"
    reward_weights: RewardWeights = field(default_factory=RewardWeights)
    params: BogieParams = field(default_factory=BogieParams)
    limits: SuspensionLimits = field(default_factory=SuspensionLimits)
    randomize_params: bool = False
    bump_stops: bool = True
    substeps: int | None = None
    actuator_options: dict[str, float] = field(default_factory=dict)
    preview_seconds: float = 0.0
    preview_points: int | None = None  # None: one per control step
    # The preview as measured: RMS of a level error fixed along the track, m, and of a
    # position error drawn once an episode, m (see the env docstring)
    preview_error: float = 0.0
    preview_offset: float = 0.0
    # RMS of the measured entries' noise, in their scales: one for all, or by entry name
    sensor_noise: float | dict[str, float] = 0.0

    def __post_init__(self) -> None:
        plain_fields(self)  # NumPy scalars: their numbers
        check_placement(self.placement)
        check_actuator(self.actuator)
        check_actuator_options(self.actuator, self.actuator_options)
        # a profile given as a Path is kept as its str (config.yaml, the scenario infos)
        object.__setattr__(self, "track", check_track_kind(self.track))
        check_weighting(self.weighting)
        if self.observation not in OBSERVATIONS:
            raise ValueError(
                f"unknown observation {self.observation!r}; valid observations: "
                f"{list(OBSERVATIONS)}{near_choice(self.observation, OBSERVATIONS)}"
            )
        for name in ("dt", "episode_seconds"):
            value = getattr(self, name)
            if not (_nonnegative(value) and value > 0):  # True is no number of seconds
                raise ValueError(f"{name} must be a finite number of seconds > 0, got {value!r}")
        if self.dt > MAX_DT:
            raise ValueError(
                f"dt must be at most {MAX_DT} s (control at 10 Hz or faster: the coach "
                f"bounces at 3.1 Hz), got {self.dt!r}"
            )
        p = self.preview_seconds
        if not _nonnegative(p):
            raise ValueError(f"preview_seconds must be a finite number of seconds >= 0, got {p!r}")
        if p > MAX_PREVIEW_SECONDS:
            raise ValueError(
                f"preview_seconds must be at most {MAX_PREVIEW_SECONDS:g} s (the preview "
                f"MPC's gain saturates by 0.2-0.5 s), got {p!r}"
            )
        for name in ("preview_error", "preview_offset"):
            rms = getattr(self, name)
            if not _nonnegative(rms):
                raise ValueError(f"{name} must be a finite RMS >= 0 in m, got {rms!r}")
            if rms > 0 and self.preview_seconds == 0:
                raise ValueError(
                    f"{name}={rms!r} is an error of the preview, but the env has none: "
                    "give preview_seconds > 0 as well"
                )
            if rms > LARGEST_PREVIEW_ERRORS[name]:  # 1 (mm) given for m, most likely
                kind = "a level" if name == "preview_error" else "a position"
                warn_user(
                    f"{name}={rms:g} m RMS: it is in m, and {rms:g} mm would be "
                    f"{rms / 1000:g} ({kind} error above {LARGEST_PREVIEW_ERRORS[name]:g} m "
                    "hides the track it previews)",
                    UnitWarning,
                )
        noise = self.sensor_noise
        for key, rms in noise.items() if isinstance(noise, Mapping) else [(None, noise)]:
            if not _nonnegative(rms):
                what = "sensor_noise" if key is None else f"sensor_noise[{key!r}]"
                raise ValueError(
                    f"{what} must be a finite number >= 0 (an RMS in the entry's observation "
                    f"scale, e.g. 0.02), or sensor_noise a dict of them by entry, got {rms!r}"
                )
            if rms > LARGEST_SENSOR_NOISE:  # a percentage, most likely
                what = "sensor_noise" if key is None else f"sensor_noise[{key!r}]"
                warn_user(
                    f"{what}={rms:g}: it is an RMS in the entry's observation scale, where "
                    f"typical inputs are of order 1, so noise above {LARGEST_SENSOR_NOISE:g} "
                    f"hides what it measures (0.02 is 0.01 m/s² on the coach accelerometer); "
                    f"{rms:g} % would be {rms / 100:g}",
                    UnitWarning,
                )
        k = self.preview_points
        if k is not None and (isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1):
            raise ValueError(f"preview_points must be an integer >= 1 (or None), got {k!r}")
        if k is not None and self.preview_seconds == 0:  # as the preview's errors are
            raise ValueError(
                f"preview_points={k!r} sets the preview's points, but the env has none: give "
                "preview_seconds > 0 as well"
            )
        if self.preview_count > MAX_PREVIEW_POINTS:
            raise ValueError(
                f"a preview of {self.preview_count:,} points (preview_seconds="
                f"{p:g}, preview_points={k!r}, dt={self.dt:g}) is more than the "
                f"{MAX_PREVIEW_POINTS} observation entries allowed; give fewer "
                "preview_points or a shorter preview_seconds"
            )
        for name in ("randomize_params", "bump_stops"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"{name} must be True or False, got {getattr(self, name)!r}")
        if self.episode_seconds < self.dt:
            raise ValueError(
                f"episode_seconds ({self.episode_seconds}) must be at least one dt ({self.dt})"
            )
        check_track_size(self.track, self.track_options, self.episode_seconds + self.dt)
        if not isinstance(self.params, BogieParams):
            raise TypeError(
                f"params must be a BogieParams or a mapping of its fields, "
                f"got {type(self.params).__name__}"
            )
        if not isinstance(self.limits, SuspensionLimits):
            raise TypeError(
                f"limits must be a SuspensionLimits or a mapping of its fields, "
                f"got {type(self.limits).__name__}"
            )

    @classmethod
    def argument_names(cls) -> list[str]:
        """The env's keyword arguments, sorted: the fields, with the track options flat."""
        track_keys = {f.name for f in dataclasses.fields(TrackOptions)}
        return sorted({f.name for f in dataclasses.fields(cls)} - {"track_options"} | track_keys)

    @classmethod
    def from_kwargs(cls, **kwargs: Any) -> EnvConfig:
        """Build from the env's keyword arguments (track options given flat; NumPy
        scalars taken as the Python numbers they hold, :func:`~rail_env.params.plain`)."""
        kwargs = {k: plain(v) for k, v in kwargs.items()}
        track_keys = {f.name for f in dataclasses.fields(TrackOptions)}
        track_kw = {k: kwargs.pop(k) for k in list(kwargs) if k in track_keys}
        valid = cls.argument_names()
        unknown = sorted(set(kwargs) - set(valid))
        if unknown:  # a misspelling's nearest name first: the list of valid ones is long
            raise TypeError(
                f"unknown argument(s) {unknown}{near_names(unknown, valid)}; "
                f"valid arguments: {valid}"
            )
        if "reward_weights" in kwargs:
            kwargs["reward_weights"] = RewardWeights.from_dict(kwargs["reward_weights"])
        for key, kind in (("params", BogieParams), ("limits", SuspensionLimits)):
            if kwargs.get(key) is None:
                kwargs.pop(key, None)
            elif isinstance(kwargs[key], Mapping):  # as a YAML config gives it
                kwargs[key] = kind.from_dict(kwargs[key])
        if kwargs.get("actuator_options") is None:
            kwargs.pop("actuator_options", None)
        return cls(track_options=TrackOptions().updated(**track_kw), **kwargs)

    @property
    def max_steps(self) -> int:
        return round(self.episode_seconds / self.dt)

    @property
    def preview_offsets(self) -> NDArray[np.float64]:
        """How far ahead the preview looks, s: ``preview_points`` times evenly spaced up to
        ``preview_seconds``, by default one per control step (none without preview)."""
        points = self.preview_count
        return np.arange(1, points + 1, dtype=np.float64) * (self.preview_seconds / max(points, 1))

    @property
    def preview_count(self) -> int:
        """How many points the preview has: ``preview_points``, by default one per control
        step (0 without preview)."""
        if self.preview_seconds == 0:
            return 0
        return self.preview_points or max(1, round(self.preview_seconds / self.dt))


_PARAM_NAMES = tuple(f.name for f in dataclasses.fields(BogieParams))


def _nonnegative(value: object) -> bool:
    """A finite int or float >= 0 (not a bool)."""
    return is_number(value) and value >= 0  # type: ignore[operator]


def sensor_noise_rms(
    sensor_noise: float | Mapping[str, float],
    names: Sequence[str],
    elsewhere: Sequence[str] = (),
) -> NDArray[np.float64]:
    """The noise RMS of each observation entry in ``names`` (in its scale): ``sensor_noise``
    on every measured entry, or a dict's value by entry name (0 for the others). The
    comfort filter's states are the reward's bookkeeping, not a sensor: never noisy. A
    dict may also name entries of ``elsewhere`` (the bogie's other observation: one noise
    for controllers on either), which do not apply here.

    Examples
    --------
    >>> from rail_env.envs.core import sensor_noise_rms
    >>> names = ("secondary_stroke", "coach_accel", "comfort_filter_0")
    >>> sensor_noise_rms(0.05, names).tolist()
    [0.05, 0.05, 0.0]
    >>> sensor_noise_rms({"coach_accel": 0.1}, names).tolist()
    [0.0, 0.1, 0.0]
    """
    measured = [name for name in names if not name.startswith("comfort_filter_")]
    if not isinstance(sensor_noise, Mapping):
        return np.array([float(sensor_noise) if n in measured else 0.0 for n in names])
    valid = measured + [n for n in elsewhere if n not in measured and "comfort_filter_" not in n]
    unknown = sorted(set(sensor_noise) - set(valid))
    if unknown:
        raise ValueError(
            f"sensor_noise names unknown or unmeasured entries {unknown}"
            f"{near_names(map(str, unknown), valid)}; the measured entries: {valid}"
        )
    return np.array([float(sensor_noise.get(n, 0.0)) if n in measured else 0.0 for n in names])


def params_dict(params: BogieParams) -> dict[str, float]:
    """``dataclasses.asdict(params)``, a tenth of its cost (a 4096-env reset needs 4096)."""
    return {name: getattr(params, name) for name in _PARAM_NAMES}


def _filter_state_scales(integ: RK4Integrator) -> NDArray[np.float64]:
    """RMS of each weighting-filter state for a 1 m/s² RMS input flat over 0.5-20 Hz."""
    a, b, _, _ = integ.filter_matrices
    if a.shape[0] == 0:
        return np.ones(0)
    f = np.linspace(0.5, 20.0, 400)
    zs = np.exp(2j * np.pi * f * integ.h)
    resp = np.array([np.linalg.solve(z * np.eye(a.shape[0]) - a, b) for z in zs])
    # flat PSD of unit variance over the band: mean of |H|² over it
    return np.sqrt(np.mean(np.abs(resp) ** 2, axis=0))


def _preview_samples(config: EnvConfig) -> tuple[int, NDArray[np.float64]]:
    """Where a chunk of control steps samples the track for the preview.

    Returns ``(stride, offsets)``: the preview after the chunk's step ``s`` is samples
    ``[s * stride, s * stride + K)``, taken at ``offsets`` (s from the chunk's start).
    With the preview's points ``dt / stride`` apart (the default: one per step) the
    steps' windows overlap and one grid serves them all; else each step has its own K
    samples (stride K).
    """
    ahead = config.preview_offsets
    k = ahead.size
    if k == 0:
        return 0, np.zeros(0)
    spacing = config.preview_seconds / k
    ratio = config.dt / spacing
    if ratio >= 1 and abs(ratio - round(ratio)) < 1e-9 and round(ratio) != k:
        stride = round(ratio)
        size = (LEVEL_CHUNK_STEPS - 1) * stride + k
        return stride, config.dt + spacing * np.arange(1, size + 1, dtype=np.float64)
    steps_end = (np.arange(LEVEL_CHUNK_STEPS)[:, None] + 1) * config.dt
    return k, (steps_end + ahead[None, :]).ravel()


@dataclass(frozen=True)
class ObservationLayout:
    """Names of the observation entries and the scales they are divided by (SI units).

    Examples
    --------
    >>> import gymnasium as gym
    >>> import rail_env
    >>> layout = gym.make("QuarterBogie-v0").unwrapped.observation_layout
    >>> layout.names[:2], float(layout.scales[0])
    (('secondary_stroke', 'primary_stroke'), 0.004)
    >>> layout.index("coach_velocity")
    4
    """

    names: tuple[str, ...]
    scales: NDArray[np.float64]
    preview: int = 0  # the last entries: the track ahead (``preview_seconds``)

    def without_preview(self) -> ObservationLayout:
        """The layout of the entries before the preview (what the model-based
        controllers read)."""
        if not self.preview:
            return self
        return ObservationLayout(self.names[: -self.preview], self.scales[: -self.preview])

    def index(self, name: str) -> int:
        """Position of ``name``; ValueError listing the names if absent."""
        if name not in self.names:
            raise ValueError(f"observation has no {name!r}; it has {list(self.names)}")
        return self.names.index(name)

    def physical(self, observation: NDArray) -> NDArray[np.float64]:
        """Observation(s) back in SI units."""
        return np.asarray(observation, dtype=np.float64) * self.scales


def _output_matrix(
    system: SuspensionSystem, integ: RK4Integrator, config: EnvConfig, filter_scale: NDArray
) -> tuple[NDArray[np.float64], ObservationLayout]:
    """Linear outputs of the post-step vector ``p = [z, w, y, t, u]``.

    Rows: the observation (``obs_dim``), the normalised reward quantities ``q``, the
    accelerations (3) and the forces (m). Returns the matrix and the observation layout.
    """
    n, nf, m = system.n_states, integ.n_filter, system.n_commands
    i_w, i_y, i_t, i_u = n, n + nf, n + nf + 1, n + nf + 2
    width = n + nf + 2 + m

    def row() -> NDArray[np.float64]:
        return np.zeros(width)

    accel = np.zeros((3, width))
    accel[:, :n] = system.state_matrix[3:6]
    accel[:, i_t] = system.track_vector[3:6]
    accel[:, i_u:] = system.command_matrix[3:6]
    force = np.zeros((m, width))
    force[:, :n] = system.force_state
    force[:, i_u:] = np.diag(system.force_cmd)
    lim = config.limits
    force_max = np.array(lim.force_max(config.placement))

    # (name, physical row, scale): the observation is the physical value / scale.
    obs: list[tuple[str, NDArray[np.float64], float]] = []
    names = ("secondary", "primary")
    if config.observation == "sensors":
        for name, (upper, lower, clearance) in zip(names, system.stop_geometry, strict=True):
            r = row()
            r[upper], r[lower] = 1.0, -1.0
            obs.append((f"{name}_stroke", r, STROKE_SCALE_FRACTION * clearance))
        for name, (upper, lower, _) in zip(names, system.stop_geometry, strict=True):
            r = row()
            r[3 + upper], r[3 + lower] = 1.0, -1.0
            obs.append((f"{name}_stroke_rate", r, VELOCITY_SCALE))
        for j, mass in enumerate(("coach", "frame")):
            r = row()
            r[3 + j] = 1.0
            obs.append((f"{mass}_velocity", r, VELOCITY_SCALE))
        obs.append(("coach_accel", accel[0], COACH_ACCEL_SCALE))
        obs.append(("frame_accel", accel[1], FRAME_ACCEL_SCALE))
    else:
        for j, mass in enumerate(("coach", "frame", "wheel")):
            r = row()
            r[j], r[i_t] = 1.0, -1.0
            obs.append((f"{mass}_relative_displacement", r, RELATIVE_DISPLACEMENT_SCALE))
        for j, mass in enumerate(("coach", "frame", "wheel")):
            r = row()
            r[3 + j] = 1.0
            obs.append((f"{mass}_velocity", r, VELOCITY_SCALE))
    for act, f_row, f_max in zip(system.actuators, force, force_max, strict=True):
        obs.append((f"{act.across}_force", f_row, f_max))
    for act, sl in zip(system.actuators, system.actuator_slices, strict=True):
        if isinstance(act, HydraulicActuator):
            r = row()
            r[sl.start] = 1.0
            obs.append((f"{act.across}_spool", r, act.spool_max))
    for k in range(nf):
        r = row()
        r[i_w + k] = 1.0
        obs.append((f"comfort_filter_{k}", r, float(filter_scale[k])))
    layout = ObservationLayout(tuple(o[0] for o in obs), np.array([o[2] for o in obs]))
    obs_rows = np.array([o[1] / o[2] for o in obs])

    scales = normalisers(lim, force_max, config.params.static_wheel_load)
    q = np.zeros((4 + m, width))
    q[0, i_y] = 1.0
    for k, (upper, lower, _) in enumerate(system.stop_geometry):
        q[1 + k, upper], q[1 + k, lower] = 1.0, -1.0
    q[3 : 3 + m] = force
    k3 = system.params.contact_stiffness
    q[3 + m, i_t], q[3 + m, 2] = k3, -k3
    q /= scales[:, None]
    return np.vstack([obs_rows, q, accel, force]), layout


def env_weighting(env_kwargs: Mapping[str, Any]) -> str:
    """The comfort weighting of an env of ``env_kwargs``: its own, else the default.

    Examples
    --------
    >>> from rail_env.envs.core import env_weighting
    >>> env_weighting({}), env_weighting({"weighting": "Sperling"})
    ('Wk', 'Sperling')
    """
    return str(env_kwargs.get("weighting", EnvConfig.weighting))


def check_env_kwargs(**kwargs: Any) -> EnvConfig:
    """The :class:`EnvConfig` of the env's keyword arguments, and a one-env batch built
    from it, so that every argument is checked now with the env's own messages: a profile
    file's content and sensor-noise names included. For command lines, before any work.

    Examples
    --------
    >>> from rail_env.envs.core import check_env_kwargs
    >>> check_env_kwargs(placement="both", sensor_noise={"coach_accel": 0.05}).placement
    'both'
    """
    config = EnvConfig.from_kwargs(**copy.deepcopy(kwargs))
    BogieBatch(config, 1)
    return config


class BogieBatch:
    """N quarter bogies stepped together.

    Per control step, for ideal and lag actuators with shared parameters and no
    bump-stop contact, *everything* — the RK4 sub-steps, the weighting filter, the
    observation and the reward's linear quantities — is one product of the batch's
    ``[state, filter state, track samples, command]`` with a precomputed matrix. With
    hydraulic actuators the RK4 stages run compiled, many bogies at once in vector
    lanes, and one compiled pass gives outputs and rewards. Rows that touch a bump stop
    or cross a track step take the stage-by-stage path (compiled, or split at the
    track step) and the same output matrix; randomised parameters give each env its
    own matrices.

    Parameters
    ----------
    config : EnvConfig
    num_envs : int
    """

    def __init__(self, config: EnvConfig, num_envs: int) -> None:
        num_envs = plain(num_envs)  # np.int64 from a sweep, say
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        self.config = config
        self.num_envs = num_envs
        self._said_mixed_draws = False  # the track options a mixed track overrides, said once
        self.system = self._make_system(config.params)
        self.integrator = RK4Integrator(
            self.system, config.dt, config.substeps, weighting=config.weighting
        )
        self._filter_scale = _filter_state_scales(self.integrator)
        # With randomised parameters every env has its own system, integrator, outputs.
        self.systems: list[SuspensionSystem] = [self.system] * num_envs
        self.integrators: list[RK4Integrator] = [self.integrator] * num_envs
        self.env_params: list[BogieParams] = [config.params] * num_envs
        out, self.observation_layout = _output_matrix(
            self.system, self.integrator, config, self._filter_scale
        )
        self.obs_dim = len(self.observation_layout.names)  # the entries the outputs give
        # Preview: the track ahead, sampled with the track samples, chunk by chunk.
        self._ahead_offsets = config.preview_offsets
        self.n_preview = self._ahead_offsets.size
        if self.n_preview:
            base = self.observation_layout
            self.observation_layout = ObservationLayout(
                base.names + tuple(f"track_ahead_{k + 1}" for k in range(self.n_preview)),
                np.r_[base.scales, np.full(self.n_preview, TRACK_AHEAD_SCALE)],
                self.n_preview,
            )
        self.observation_size = self.obs_dim + self.n_preview
        self._ahead_stride, offsets = _preview_samples(config)
        self._ahead_chunk_offsets = offsets[None, :]  # from the chunk's start, s
        self._ahead = np.zeros((1, num_envs, offsets.size))
        self._preview = np.zeros((num_envs, self.n_preview))  # scaled, as observed
        # A measured preview (preview_error, preview_offset) reads the track plus an error
        # track at a shifted time, relative to the same reading where the bogie is, from a
        # generator each env spawns at its reset (after the noise's), so the tracks drawn
        # are those without. Exact: relative to the level, no shift, _here holds nothing.
        self._measured_preview = config.preview_error > 0 or config.preview_offset > 0
        self._preview_shift = np.zeros(num_envs)  # s: the position error at the speed
        here_steps = LEVEL_CHUNK_STEPS if self._measured_preview else 0
        self._here = np.zeros((1, num_envs, here_steps))  # the reading at each step's end
        self._here_offsets = np.arange(1.0, here_steps + 1)[None, :] * config.dt
        if self._measured_preview:
            self._error_tracks: list[ProfileTrack | None] = [None] * num_envs
            self._error_kinds = np.zeros(num_envs, dtype=np.int64)
            self._error_params = np.zeros((num_envs, 4))
            self._error_profiles = ProfilePool(num_envs)
            self._error_samples = (np.zeros_like(self._ahead), np.zeros_like(self._here))
        self.outputs: list[NDArray[np.float64]] = [out] * num_envs
        n, nf, m = self.system.n_states, self.integrator.n_filter, self.system.n_commands
        nl = self.integrator.track_samples + 1
        self.n_commands = m
        self._n_q = 4 + m
        # Layout of the pre-step buffer [z, w, track samples, u] and of the post-step vector.
        self._n, self._nf, self._nl = n, nf, nl
        # The pre-step buffer holds the state between steps too.
        self._buffer = np.zeros((num_envs, n + nf + nl + m))
        # The fast path's matrix; with randomised parameters one per env, (N, in, out).
        self._fast = None
        if self.integrator.sample_map is not None:
            fast = self._fast_map(self.integrator.sample_map, out)
            self._fast = np.repeat(fast[None], num_envs, 0) if config.randomize_params else fast
        self.steps = np.zeros(num_envs, dtype=np.int64)
        self.tracks: list[Any] = [None] * num_envs
        self._never_reset = num_envs  # envs without an episode yet: step() refuses to run
        self.scenarios: list[dict[str, object]] = [{} for _ in range(num_envs)]
        self.next_break = np.full(num_envs, np.inf)
        # (chunk step, env, sample): in step, the envs' rows lie side by side in memory
        self._levels = np.zeros((LEVEL_CHUNK_STEPS, num_envs, nl))
        # Sample times of a chunk of steps, from the chunk's start (s).
        self._chunk_offsets = (
            np.arange(LEVEL_CHUNK_STEPS)[:, None] * config.dt
            + self.integrator.sample_offsets[None, :]
        )
        self._chunk_pos = np.full(num_envs, LEVEL_CHUNK_STEPS)
        # How each env's track is sampled in the compiled refill (rail_env.tracks).
        self._track_kinds = np.zeros(num_envs, dtype=np.int64)
        self._track_params = np.zeros((num_envs, 4))
        self._profiles = ProfilePool(num_envs)
        self._rows = np.arange(num_envs)
        self._out = np.zeros((num_envs, out.shape[0]))
        if self._fast is not None:  # the product's result, reused; _out is a view of it
            self._res = np.zeros((num_envs, self._fast.shape[-1]))
        self.terms = np.zeros((num_envs, len(TERMS)))
        self._episode_terms = np.zeros((num_envs, len(TERMS)))  # sums since the reset
        self._reward = np.zeros(num_envs)
        self.weights = config.reward_weights.as_array()
        self._profile_cache: dict[str, tuple[ProfileTrack, dict[str, object]]] = {}
        self._started: dict[tuple[str, float], ProfileTrack] = {}  # fixed profile starts
        if is_profile(config.track):  # a malformed file fails here, not at the reset
            started, _ = self._profile_window(
                *self._profile(config.track, config.track_options),
                config.track_options,
                np.random.default_rng(0),  # a random start: checked, not used
            )
            self._warn_if_long(started, config)
        warn_if_unused_options(config.track, config.track_options)
        if config.track in ("step", "bump", "random") and config.track_options.profile_start:
            warn_user(  # train.py refuses it: --profile-start has no effect on ...
                f"profile_start={config.track_options.profile_start!r} with track="
                f"{config.track!r}: it places the episodes on a profile CSV (track="
                "'section.csv'), and only a reset asking for one uses it"
            )
        self._term_matrix = term_matrix(m)
        self._next_refill = 0  # steps until some env needs new track levels
        # Where things sit in a fast-map result row [z', w', y, stroke ratios, outputs].
        n_ratios = self.integrator.n_stroke_ratios if config.bump_stops else 0
        self._ratio_cols = slice(n + nf + 1, n + nf + 1 + n_ratios)
        width = self._fast.shape[-1] if self._fast is not None else out.shape[0]
        obs_start = width - out.shape[0]
        self._single_layout = np.array(
            [
                n + nf,  # state and filter entries
                n + nf,  # first track sample in the buffer
                n + nf + nl,  # first command in the buffer
                self._ratio_cols.start,
                n_ratios,
                obs_start,
                self.obs_dim,
                obs_start + self.obs_dim,  # reward quantities q
                self._n_q,
            ],
            dtype=np.int64,
        )
        self._comfort_col = obs_start + self.obs_dim  # q[0] = a_w / COMFORT_REF
        # Hydraulics with drawn parameters: each env's state, track and command matrices
        # and outputs, stacked for the batch's kernel (set at each env's reset).
        self._drawn_systems: tuple[NDArray[np.float64], ...] | None = None
        if config.randomize_params and self._fast is None:
            a, b, b_u = self.integrator.kernel_args[:3]
            self._drawn_systems = tuple(np.repeat(x[None], num_envs, 0) for x in (a, b, b_u, out))
        # The hydraulic steps (batch and single env): outputs [obs, q, accel, force] of
        # [z', w', y, level, u]; the stroke ratios they check (all, with the bump stops).
        n_checked = self.integrator.n_stroke_ratios if config.bump_stops else 0
        self._nonlinear_layout = np.array(
            [n + nf, n + nf, n + nf + nl, n_checked, self.obs_dim, self.obs_dim, self._n_q],
            dtype=np.int64,
        )
        self._no_crossing = np.zeros(num_envs, dtype=bool)
        # Sensor noise: white, on the measured entries with an RMS > 0, from a generator
        # each env spawns at its reset, so the tracks drawn are those without noise. An
        # env's current noise is _noise_rms times row _noise_pos[i] of its chunk of
        # float32 standard normal draws.
        elsewhere: tuple[str, ...] = ()
        if isinstance(config.sensor_noise, Mapping):  # it may name the other observation's
            with warnings.catch_warnings():  # its arguments' warnings were said above
                warnings.simplefilter("ignore", RailEnvWarning)
                other = dataclasses.replace(config, observation=_OTHER[config.observation])
            layout = _output_matrix(self.system, self.integrator, other, self._filter_scale)[1]
            elsewhere = layout.names
        names = self.observation_layout.names[: self.obs_dim]
        rms = sensor_noise_rms(config.sensor_noise, names, elsewhere)
        self._noisy = np.flatnonzero(rms > 0)
        self._noise_rms = rms[self._noisy]
        self._noise_chunk: NDArray[np.float32] | None = None
        if self._noisy.size:
            self._noise_rngs: list[np.random.Generator | None] = [None] * num_envs
            shape = (num_envs, NOISE_CHUNK_STEPS, self._noisy.size)
            self._noise_chunk = np.zeros(shape, dtype=np.float32)
            self._noise_pos = np.zeros(num_envs, dtype=np.intp)
        self._next_break_time = np.inf  # earliest track step of any env
        self._max_step = 0  # the largest step count of any env
        self._stale_bounds = False  # set by a reset: those two are redone before a step

    @property
    def state(self) -> NDArray[np.float64]:
        """States ``(N, n)``: ``[u1, u2, u3, u1', u2', u3', actuator states]`` (a view)."""
        return self._buffer[:, : self._n]

    @property
    def filter_state(self) -> NDArray[np.float64]:
        return self._buffer[:, self._n : self._n + self._nf]

    @property
    def level(self) -> NDArray[np.float64]:
        """Track level at the current instant, m (a view)."""
        return self._buffer[:, self._n + self._nf + self._nl - 1]

    @property
    def command(self) -> NDArray[np.float64]:
        """The last (clipped) command (a view)."""
        return self._buffer[:, self._n + self._nf + self._nl :]

    @property
    def time(self) -> NDArray[np.float64]:
        return self.steps.astype(np.float64) * self.config.dt

    # -- construction -----------------------------------------------------------
    def _make_system(self, params: BogieParams) -> SuspensionSystem:
        c = self.config
        return SuspensionSystem(
            params, c.placement, c.actuator, c.limits, c.actuator_options, c.bump_stops
        )

    def _fast_map(self, step_map: NDArray, out: NDArray[np.float64]) -> NDArray[np.float64]:
        """One matrix (transposed): ``[z, w, levels, u] -> [z', w', y, checks, outputs]``."""
        n, nf, nl = self._n, self._nf, self._nl
        width = step_map.shape[1]
        post = np.zeros((n + nf + 2 + self.n_commands, width))
        post[: n + nf + 1] = step_map[: n + nf + 1]
        post[n + nf + 1, n + nf + nl - 1] = 1.0  # track level at the end of the step
        post[n + nf + 2 :, n + nf + nl :] = np.eye(self.n_commands)
        return np.vstack([step_map, out @ post]).T.copy()

    def _draw_params(self, rng: np.random.Generator) -> BogieParams:
        base = self.config.params
        # 0.85 and 1.15 times 8000 are 6800 and 9200 exactly: the paper's draws as before
        tare, laden = (fraction * base.coach_mass for fraction in COACH_MASS_FRACTIONS)
        changes = {"coach_mass": float(rng.uniform(tare, laden))}
        for name in _SPREAD_FIELDS:
            factor = rng.uniform(1.0 - SPRING_DAMPER_SPREAD, 1.0 + SPRING_DAMPER_SPREAD)
            changes[name] = float(getattr(base, name) * factor)
        return base.replace(**changes)

    # -- reset ------------------------------------------------------------------
    def episode_track(self, options: Mapping[str, Any] | None) -> tuple[str, TrackOptions]:
        """The track kind and options that reset ``options`` ask for; ValueError naming
        the valid ones (the vector envs check every env's before resetting any)."""
        plain_reset = options is None or (isinstance(options, Mapping) and not options)
        if plain_reset and self.config.track in TRACK_KINDS:  # every autoreset: the env's own
            return self.config.track, self.config.track_options  # (a profile: checked again)
        if options is not None and not isinstance(options, Mapping):
            raise ValueError(
                f"reset options must be a dict such as {{'track': 'step'}}, got {options!r}"
            )
        asked: dict[str, Any] = plain(dict(options)) if options else {}  # NumPy: numbers
        valid = ["track", *(f.name for f in dataclasses.fields(TrackOptions))]
        unknown = sorted(str(key) for key in set(asked) - set(valid))
        if unknown:
            where = ""  # a seed or the env's arguments in options: where they go instead
            if "seed" in unknown:
                where += "; the seed is reset's own argument, reset(seed=..., options=...)"
            if any(k in EnvConfig.argument_names() for k in unknown):
                where += "; the bogie and the env's other arguments are fixed when it is made"
            guesses = near_names([k for k in unknown if k != "seed"], valid)
            raise ValueError(
                f"unknown reset option(s) {unknown}{guesses}; valid options: {valid}{where}"
            )
        kind = check_track_kind(asked.pop("track", self.config.track))
        track_options = self.config.track_options
        if asked:
            track_options = track_options.updated(**asked)
        return kind, track_options

    def reset_env(
        self, i: int, rng: np.random.Generator, options: dict[str, Any] | None = None
    ) -> None:
        """Start a new episode in env ``i`` (its reset info: :meth:`reset_info`)."""
        kind, track_options = self.episode_track(options)
        if options:  # here, not in episode_track: the envs check options with it first
            asked = {k: v for k, v in plain(dict(options)).items() if k != "track"}
            warn_if_unused_reset_options(kind, asked)
        if kind == "mixed" and not self._said_mixed_draws:
            self._said_mixed_draws = True
            warn_if_mixed_overrides(track_options)
        if self.config.randomize_params:
            params = self._draw_params(rng)
            self.env_params[i] = params
            self.systems[i] = self._make_system(params)
            self.integrators[i] = RK4Integrator(
                self.systems[i],
                self.config.dt,
                self.integrator.substeps,
                self.config.weighting,
                compiled_map=True,  # one per episode: the faster build (rounding-equal)
            )
            self.outputs[i] = _output_matrix(
                self.systems[i], self.integrators[i], self.config, self._filter_scale
            )[0]
            sample_map = self.integrators[i].sample_map
            if self._fast is not None and sample_map is not None:
                self._fast[i] = self._fast_map(sample_map, self.outputs[i])
            if self._drawn_systems is not None:
                drawn = (*self.integrators[i].kernel_args[:3], self.outputs[i])
                for stacked, mine in zip(self._drawn_systems, drawn, strict=True):
                    stacked[i] = mine
        track: Track
        if is_profile(kind):
            track, scenario = self._profile_window(
                *self._profile(kind, track_options), track_options, rng
            )
        else:
            c = self.config
            duration = c.episode_seconds + c.dt
            # What the preview reads past the run's end is track too (for a position
            # error, out to PREVIEW_OFFSET_SIGMAS of it).
            ahead_metres = PREVIEW_OFFSET_SIGMAS * c.preview_offset
            track, scenario = make_track(
                kind,
                track_options,
                rng,
                duration,
                c.preview_seconds,
                ahead_metres,
                run_seconds=c.max_steps * c.dt,
            )
        if self.tracks[i] is None:
            self._never_reset -= 1
        self.tracks[i], self.scenarios[i] = track, scenario
        code, self._track_params[i], profile = sampling_code(track)
        self._track_kinds[i] = code
        self._profiles.set(i, profile)
        self.next_break[i] = min(track.breakpoints, default=np.inf)
        self._stale_bounds = True  # _next_break_time, _max_step: before the next step
        # At rest on the track's level just before t = 0 (a step at t = 0 is still a
        # step): the gravity-free linear model is in equilibrium at any common height.
        rest = float(track.level(np.array([0.0]), left=True)[0])
        self._buffer[i] = 0.0
        self._buffer[i, :3] = rest
        self.steps[i] = 0
        self._chunk_pos[i] = LEVEL_CHUNK_STEPS
        self._next_refill = 0
        level = float(track.level(np.array([0.0]))[0])
        self._buffer[i, self._n + self._nf + self._nl - 1] = level
        post = np.zeros(self._n + self._nf + 2 + self.n_commands)
        post[:3] = rest
        post[self._n + self._nf + 1] = level
        self._out[i] = self.outputs[i] @ post
        self.terms[i] = 0.0
        self._episode_terms[i] = 0.0
        self._reward[i] = 0.0
        if self._noise_chunk is not None:
            self._noise_rngs[i] = rng.spawn(1)[0]  # leaves rng's own stream as it was
            self._refill_noise(i)
        if self._measured_preview:  # after the noise's spawn: the noise is as without
            self._reset_preview_error(i, rng.spawn(1)[0], track_options)
        if self.n_preview:
            ahead = self._read_preview(i, self._ahead_offsets)
            here = self._read_preview(i, np.zeros(1))[0] if self._measured_preview else level
            self._preview[i] = (ahead - here) / TRACK_AHEAD_SCALE

    def _reset_preview_error(
        self, i: int, draws: np.random.Generator, options: TrackOptions
    ) -> None:
        """Env ``i``'s preview error for its new episode, from ``draws``: a position
        error, and a level error track white on :data:`PREVIEW_ERROR_SPACING` over all
        that the preview reads. The episode's speed turns metres into seconds."""
        c = self.config
        speed = float(self.scenarios[i].get("speed", options.speed))  # type: ignore[arg-type]
        offset = c.preview_offset * float(draws.standard_normal())
        self._preview_shift[i] = offset / speed
        self.scenarios[i] = {**self.scenarios[i], "preview_offset": offset}  # not a cached one
        reach = speed * (c.episode_seconds + c.dt + c.preview_seconds) + abs(offset)
        n_points = math.ceil(reach / PREVIEW_ERROR_SPACING) + 2
        errors = c.preview_error * draws.standard_normal(n_points)
        error_track = ProfileTrack(np.arange(n_points) * PREVIEW_ERROR_SPACING, errors, speed)
        self._error_tracks[i] = error_track
        kind, self._error_params[i], profile = sampling_code(error_track)
        self._error_kinds[i] = kind
        self._error_profiles.set(i, profile)

    def _read_preview(self, i: int, times: NDArray[np.float64]) -> NDArray[np.float64]:
        """What env ``i``'s preview reads for the track at ``times``, s: the track's
        level there, or with a measured preview the level and error at shifted times."""
        track = self.tracks[i]
        if not self._measured_preview:
            return track.level(times)
        shifted = self._preview_shift[i] + times
        error_track = self._error_tracks[i]
        assert error_track is not None
        return track.level(shifted) + error_track.level(shifted)

    def reset_info(self, i: int) -> dict[str, Any]:
        """The info of env ``i`` at its episode's start: ``params`` (its bogie, a dict),
        ``scenario`` (its track) and the step info of the start."""
        return {
            "params": params_dict(self.env_params[i]),
            "scenario": dict(self.scenarios[i]),
            **self.step_info(i),
        }

    def _profile(self, path: str, options: TrackOptions) -> tuple[ProfileTrack, dict[str, object]]:
        """A measured profile's track and description, read once per path and speed."""
        key = f"{path}@{options.speed}"
        if key not in self._profile_cache:
            duration = self.config.episode_seconds + self.config.dt
            rng = np.random.default_rng(0)  # unused: a profile draws nothing
            track, scenario = make_track(path, options, rng, duration)
            assert isinstance(track, ProfileTrack)
            self._profile_cache[key] = track, scenario
            self._warn_if_short(track, path, options.speed)
            warn_if_steep(track, path)
        return self._profile_cache[key]

    def _profile_window(
        self,
        track: ProfileTrack,
        scenario: dict[str, object],
        options: TrackOptions,
        rng: np.random.Generator,
    ) -> tuple[ProfileTrack, dict[str, object]]:
        """The episode's part of a measured profile: from ``options.profile_start`` m past
        its first sample, or, ``"random"``, from a start drawn from ``rng`` (only then)
        uniform over those whose episode and preview the profile covers (0 if none)."""
        if options.profile_start == PROFILE_START_RANDOM:
            c = self.config
            seconds = c.episode_seconds + c.dt + c.preview_seconds
            reach = seconds * track.speed + PREVIEW_OFFSET_SIGMAS * c.preview_offset
            start = float(rng.uniform(0.0, max(track.length - reach, 0.0)))
            return track.starting_at(start), {**scenario, "start": start}
        start = float(options.profile_start)
        if not start:
            return track, {**scenario, "start": 0.0}
        key = (f"{scenario['path']}@{track.speed}", start)
        if key not in self._started:  # checked and warned about once
            self._started[key] = track.starting_at(start)
            self._warn_if_short(self._started[key], str(scenario["path"]), track.speed)
        return self._started[key], {**scenario, "start": start}

    @staticmethod
    def _warn_if_long(track: ProfileTrack, config: EnvConfig) -> None:
        """Every episode from one fixed start on a section more than twice an episode's
        length runs the same part of it (what a training would see of the section)."""
        if config.track_options.profile_start == PROFILE_START_RANDOM:
            return
        run = (config.episode_seconds + config.dt) * track.speed
        if track.length - track.start > 2 * run:
            warn_user(
                f"track profile {config.track} is {track.length:.0f} m long, and every "
                f"episode runs the same {run:.0f} m of it, from profile_start="
                f"{track.start:g} m; profile_start='random' starts each episode somewhere "
                "else along it (train.py's default for a profile)"
            )

    def _warn_if_short(self, track: ProfileTrack, path: str, speed: float) -> None:
        """A measured section shorter than an episode (the rest of it is level track) or
        than an episode and its preview (the preview reads level track past its end)."""
        seconds = self.config.episode_seconds
        if track.start:
            path += f" from profile_start={track.start:g} m"
        if track.duration < seconds - self.config.dt:
            warn_user(
                f"track profile {path} covers {track.duration:.2f} s at "
                f"{speed:g} m/s, less than episode_seconds={seconds:g}: the level holds its "
                f"last value for the rest of each episode (episode_seconds="
                f"{track.duration:.2f} runs the section alone)"
            )
        elif track.duration < seconds + self.config.preview_seconds - self.config.dt:
            blind = seconds + self.config.preview_seconds - track.duration
            warn_user(
                f"track profile {path} covers {track.duration:.2f} s at {speed:g} m/s, "
                f"less than the episode and its preview ({seconds:.2f} + "
                f"{self.config.preview_seconds:g} s): for the last {blind:.2f} s of each "
                "episode the preview reads the profile's last level past its end"
            )

    # -- stepping ---------------------------------------------------------------
    def _refill_levels(self) -> None:
        """New track samples for the envs that used up their chunk: compiled for the
        tracks :func:`~rail_env.tracks.sample_tracks` knows, ``level`` for others; and
        the steps until the next refill."""
        rows = np.nonzero(self._chunk_pos >= LEVEL_CHUNK_STEPS)[0]
        t0 = self.steps[rows] * self.config.dt
        self._sample_rows(self._levels, rows, t0, self._chunk_offsets)
        if self.n_preview:
            if self._measured_preview:
                t0 = t0 + self._preview_shift[rows]
            self._sample_rows(self._ahead, rows, t0, self._ahead_chunk_offsets)
        if self._measured_preview:
            self._sample_rows(self._here, rows, t0, self._here_offsets)
            pool = self._error_profiles.arrays()
            args = (self._error_kinds, self._error_params, *pool)
            for out, offsets, errors in zip(
                (self._ahead, self._here),
                (self._ahead_chunk_offsets, self._here_offsets),
                self._error_samples,
                strict=True,
            ):
                sample_tracks(errors, rows, t0, offsets, *args)
                out[:, rows] += errors[:, rows]
        self._chunk_pos[rows] = 0
        self._next_refill = LEVEL_CHUNK_STEPS - int(self._chunk_pos.max())

    def _sample_rows(
        self,
        out: NDArray[np.float64],
        rows: NDArray[np.intp],
        t0: NDArray[np.floating[Any]],
        offsets: NDArray[np.float64],
    ) -> None:
        """``out[s, i, k]`` = level of env ``i = rows[r]``'s track at ``t0[r] + offsets[s,
        k]``: compiled for the tracks :func:`~rail_env.tracks.sample_tracks` knows,
        through ``level`` for others."""
        args = (self._track_kinds, self._track_params, *self._profiles.arrays())
        sample_tracks(out, rows, t0, offsets, *args)
        for r in np.nonzero(self._track_kinds[rows] == GENERIC)[0]:
            out[:, rows[r]] = self.tracks[rows[r]].level(t0[r] + offsets)

    def _update_preview(self) -> None:
        """The track ahead of the end of the step just taken, relative to its level (or,
        measured, to the same reading where the bogie is)."""
        track_ahead(
            self._preview,
            self._ahead[0],
            self._chunk_pos,
            self._ahead_stride,
            np.ascontiguousarray(self.level),
            self._here[0],
            TRACK_AHEAD_SCALE,
        )

    def _refill_noise(self, i: int) -> None:
        """Env ``i``'s next NOISE_CHUNK_STEPS noise rows from its generator; the first
        is current."""
        assert self._noise_chunk is not None
        rng = self._noise_rngs[i]
        assert rng is not None, "an env steps before its first reset"
        rng.standard_normal(dtype=np.float32, out=self._noise_chunk[i])
        self._noise_pos[i] = 0

    def _advance_noise(self) -> None:
        """Every env's sensor noise for the observation after this step."""
        self._noise_pos += 1
        for i in np.flatnonzero(self._noise_pos >= NOISE_CHUNK_STEPS):
            self._refill_noise(int(i))

    def step(self, command: NDArray[np.float64]) -> None:
        """Advance every env by one control step with ``command`` (N, m), already valid."""
        if self.num_envs < SINGLE_THREAD_BLAS_FROM:
            self._step(command)
        else:
            with _blas().limit(limits=1):
                self._step(command)

    def require_reset(self, call: str) -> None:
        """Raise :class:`gymnasium.error.ResetNeeded` if an env has no episode yet."""
        if self._never_reset:
            raise gym_error.ResetNeeded(f"call reset() before {call}: no episode has started")

    def _refresh_bounds(self) -> None:
        """The earliest track step and the largest step count of the envs, after resets."""
        self._next_break_time = float(self.next_break.min())
        self._max_step = int(self.steps.max())
        self._stale_bounds = False

    def _step(self, command: NDArray[np.float64]) -> None:
        if self._never_reset:  # the check inline: this is every step's path
            self.require_reset("step()")
        if self._stale_bounds:
            self._refresh_bounds()
        n, nf, nl = self._n, self._nf, self._nl
        buf = self._buffer
        if self._next_refill <= 0:
            self._refill_levels()
        load_inputs(buf, self._levels, self._chunk_pos, command, n + nf, n + nf + nl)
        # A step of the track inside this control step: that env takes split sub-steps.
        crossing = None
        if self._next_break_time <= (self._max_step + 1) * self.config.dt + 1e-12:
            t0 = self.time
            crossing = (self.next_break > t0) & (self.next_break <= t0 + self.config.dt + 1e-12)
            if not crossing.any():
                crossing = None
        redone: list[Any] = []
        q0 = self._comfort_col  # the reward quantities q start with q[0] = a_w / a_ref
        if self._fast is not None:
            res = self._res
            if self._fast.ndim == 3:  # randomised parameters: each env its own matrix
                np.matmul(buf[:, None, :], self._fast, out=res[:, None, :])
            else:
                np.matmul(buf, self._fast, out=res)
            self._out = res[:, -self._out.shape[1] :]
            layout = self._single_layout
            slow = finish_fast_rows(
                res,
                buf,
                self._no_crossing if crossing is None else crossing,
                n + nf,
                layout[3],
                layout[4],
                q0,
                self._n_q,
                self._term_matrix,
                self.weights,
                self.terms,
                self._reward,
            )
        else:  # a nonlinear (hydraulic) bogie
            slow = self._step_nonlinear(self._no_crossing if crossing is None else crossing)
            res = self._out
        if slow.size:
            redone = self._step_slow(slow, crossing)
            rewards_of_rows(
                res, slow, q0, self._n_q, self._term_matrix, self.weights, self.terms, self._reward
            )
        penetration = None
        for rows, new_state, new_filter, depth in redone:
            buf[rows, :n], buf[rows, n : n + nf] = new_state, new_filter
            if depth is not None:
                if penetration is None:
                    penetration = np.zeros((self.num_envs, 2))
                penetration[rows] = depth
        # NaN strokes already took the slow path (NaN > clearance is never "clear").
        if (redone or not self.config.bump_stops) and not np.isfinite(buf[:, :n].sum()):
            bad = np.nonzero(~np.isfinite(buf[:, :n]).all(axis=1))[0]
            raise FloatingPointError(
                f"non-finite bogie state in env(s) {bad.tolist()} at t = {self.time[bad[0]]:.3f} s "
                f"(scenario {self.scenarios[bad[0]]}); a simulator error, not an episode end"
            )
        self.steps += 1
        self._max_step += 1
        self._chunk_pos += 1
        self._next_refill -= 1
        if penetration is not None:
            self.terms[:, -1] = np.sum((penetration / PENETRATION_REF) ** 2, axis=1)
            self._reward = -(self.terms @ self.weights)
        self._episode_terms += self.terms
        if self.n_preview:
            self._update_preview()
        if self._noise_chunk is not None:
            self._advance_noise()

    def _step_nonlinear(self, skip: NDArray[np.bool_]) -> NDArray[np.intp]:
        """Every env through the compiled RK4 stages without the stops (hydraulics), then
        :func:`~rail_env.compiled_rk4.finish_nonlinear_rows`. Returns the envs to redo
        on the slow path (stop contact, ``skip``)."""
        n, nf, nl = self._n, self._nf, self._nl
        buf, integ = self._buffer, self.integrators[0]
        levels = integ.stage_levels(buf[:, n + nf : n + nf + nl])
        commands = buf[:, n + nf + nl :]  # clipped by load_inputs
        args = (integ.kernel_args, integ.h, buf[:, :n], buf[:, n : n + nf], commands, levels)
        if self._drawn_systems is not None and self.num_envs > 1:  # one bogie each
            a, b, b_u, outputs = self._drawn_systems
            z, w, y, ratios = run_lanes(*args, (a, b, b_u))
        else:
            z, w, y, ratios = run_regular(*args, False, lanes=self.num_envs > 1)
            outputs = self.outputs[0][None]
        self._out = np.empty_like(self._out)  # a new array, as the slow path's
        return finish_nonlinear_rows(
            z,
            w,
            y,
            ratios,
            buf,
            skip,
            self._nonlinear_layout,
            outputs,
            self._out,
            self._term_matrix,
            self.weights,
            self.terms,
            self._reward,
        )

    def step_single(
        self, command: NDArray[np.float64]
    ) -> tuple[NDArray[np.float32], float, bool, dict[str, Any]]:
        """:meth:`step` for one env, with its observation, reward, truncation and info.

        The fast path is :meth:`step`'s, as one compiled call
        (:func:`rail_env.compiled_rk4.linear_step_one`; tested equal to rounding); with
        hydraulics the RK4 stages, the outputs and the reward are one compiled call too
        (:func:`rail_env.compiled_rk4.nonlinear_step_one`). A step off those (a track
        step, stop contact) goes through :meth:`step`.
        """
        if self._never_reset:
            self.require_reset("step()")
        if self._stale_bounds:
            self._refresh_bounds()
        n, nf, nl = self._n, self._nf, self._nl
        fast = self._fast if self._fast is None or self._fast.ndim == 2 else self._fast[0]
        t0 = self._max_step * self.config.dt
        if t0 < self._next_break_time <= t0 + self.config.dt + 1e-12:  # a track step
            return self._step_general_one(command)
        if self._chunk_pos[0] >= LEVEL_CHUNK_STEPS:
            self._refill_levels()
        buf = self._buffer[0]
        samples = self._levels[self._chunk_pos[0], 0]
        if fast is None:  # a nonlinear (hydraulic) bogie
            integ = self.integrators[0]
            ok, reward, res, obs, terms = nonlinear_step_one(
                buf,
                samples,
                command,
                integ.sample_to_stage,
                integ.h,
                self.outputs[0],
                self._nonlinear_layout,
                self._term_matrix,
                self.weights,
                OBS_BOUND,
                *integ.kernel_args,
            )
        else:
            ok, reward, res, obs, terms = linear_step_one(
                buf,
                fast,
                samples,
                command,
                self._single_layout,
                self._term_matrix,
                self.weights,
                OBS_BOUND,
            )
        if not ok:  # stop contact (or a non-finite state: the general path raises)
            return self._step_general_one(command)
        self._out = res[None, -self._out.shape[1] :]
        self.steps[0] += 1
        self._max_step += 1
        self._chunk_pos[0] += 1
        self._next_refill -= 1
        self.terms = terms[None]
        self._episode_terms[0] += terms
        self._reward[0] = reward
        if self._noise_chunk is not None:  # _advance_noise for one env
            pos = self._noise_pos
            pos[0] += 1
            if pos[0] >= NOISE_CHUNK_STEPS:
                self._refill_noise(0)
            sigma = self._noise_rms
            add_sensor_noise(obs[None], self._noise_chunk, pos, self._noisy, sigma, OBS_BOUND)
        if self.n_preview:
            self._update_preview()
            preview = np.clip(self._preview[0], -OBS_BOUND, OBS_BOUND).astype(np.float32)
            obs = np.concatenate([obs, preview])
        m = self.n_commands
        accel_force = res[-3 - m :].copy()
        info = {
            "time": self._max_step * self.config.dt,
            "state": buf[:6].copy(),
            "accel": accel_force[:3],
            "track": float(buf[n + nf + nl - 1]),
            "force": accel_force[3:],
            "weighted_accel": float(res[self._comfort_col] * COMFORT_REF),
            "reward_terms": dict(zip(TERMS, terms.tolist(), strict=True)),
        }
        return obs, reward, self._max_step >= self.config.max_steps, info

    def _step_general_one(
        self, command: NDArray[np.float64]
    ) -> tuple[NDArray[np.float32], float, bool, dict[str, Any]]:
        self.step(command[None])
        return self.observe()[0], float(self.reward[0]), bool(self.truncated[0]), self.step_info(0)

    def _step_slow(
        self, rows: NDArray[np.intp], crossing: NDArray[np.bool_] | None
    ) -> list[tuple[NDArray, NDArray, NDArray, NDArray | None]]:
        """Stage-by-stage RK4 for ``rows`` from the pre-step buffer; outputs into ``_out``.

        Returns ``(rows, state, filter state, bump-stop depth or None)`` per group.
        """
        n, nf, nl = self._n, self._nf, self._nl
        buf = self._buffer
        if crossing is None:
            crossing = np.zeros(self.num_envs, dtype=bool)
        cross, rest = rows[crossing[rows]], rows[~crossing[rows]]
        if self.config.randomize_params:
            groups = [np.array([i]) for i in rows]
        else:  # rows with and rows without a track step: one batched call each
            groups = [g for g in (rest, cross) if g.size]
        done = []
        for g in groups:
            i = int(g[0])
            integ = self.integrators[i]
            z, w, cmd = buf[g, :n], buf[g, n : n + nf], buf[g, n + nf + nl :]
            if crossing[i]:
                tracks = [self.tracks[k] for k in g]
                res = integ.step_track(z, cmd, self.time[g], tracks, w)
            else:
                levels = integ.stage_levels(buf[g, n + nf : n + nf + nl])
                if integ.map is None:  # hydraulics: stops only where a stroke reaches one
                    res = integ.step(z, cmd, levels, w)
                else:
                    res = integ.step_nonlinear(z, cmd, levels, w)
            post = np.hstack(
                [
                    res.state,
                    res.filter_state,
                    res.weighted_accel[:, None],
                    buf[g, n + nf + nl - 1 : n + nf + nl],
                    cmd,
                ]
            )
            out = post @ self.outputs[i].T
            system = self.systems[i]
            depth = system.stop_penetration(res.state)
            touching = np.any(depth != 0.0, axis=1)
            if touching.any():
                # The bump-stop forces are not in the linear outputs: add them.
                extra = system.stop_accelerations(res.state)
                m = self.n_commands
                out[:, -3 - m : -m] += extra
                if self.config.observation == "sensors":
                    out[:, 6] += extra[:, 0] / COACH_ACCEL_SCALE
                    out[:, 7] += extra[:, 1] / FRAME_ACCEL_SCALE
            self._out[g] = out
            done.append((g, res.state, res.filter_state, depth if touching.any() else None))
        return done

    @property
    def reward(self) -> NDArray[np.float64]:
        """Rewards of the last step (a copy)."""
        return self._reward.copy()

    @property
    def truncated(self) -> NDArray[np.bool_]:
        return self.steps >= self.config.max_steps

    # -- observation and info ---------------------------------------------------
    def observe(self) -> NDArray[np.float32]:
        """Observations of all envs, ``(N, observation_size)`` float32: the readings
        clipped to +-OBS_BOUND (the space), the sensor noise added, clipped again."""
        obs = np.empty((self.num_envs, self.observation_size), dtype=np.float32)
        obs[:, : self.obs_dim] = self._out[:, : self.obs_dim]
        obs[:, self.obs_dim :] = self._preview
        np.clip(obs, -OBS_BOUND, OBS_BOUND, out=obs)
        if self._noise_chunk is not None:  # the sensors' noise on the (clipped) readings
            sigma = self._noise_rms
            add_sensor_noise(obs, self._noise_chunk, self._noise_pos, self._noisy, sigma, OBS_BOUND)
        return obs

    @property
    def accel(self) -> NDArray[np.float64]:
        m = self.n_commands
        return self._out[:, -3 - m : -m]

    @property
    def force(self) -> NDArray[np.float64]:
        return self._out[:, -self.n_commands :]

    @property
    def weighted_accel(self) -> NDArray[np.float64]:
        """Wk- (or Wb-) weighted coach acceleration now, m/s² (the streaming filter's output)."""
        return self._out[:, self.obs_dim] * COMFORT_REF

    @property
    def episode_terms(self) -> NDArray[np.float64]:
        """Each reward term summed since each env's reset, ``(N, len(TERMS))`` (a view)."""
        return self._episode_terms

    def episode_weighted_rms_accel(self, rows: NDArray[np.intp] | list[int]) -> NDArray[np.float64]:
        """a_w of envs ``rows`` over their episodes so far, m/s²: the RMS of the comfort
        term's weighted coach acceleration, as ISO 2631-1's a_w over the episode."""
        steps = np.maximum(self.steps[rows], 1)
        return COMFORT_REF * np.sqrt(self._episode_terms[rows, TERMS.index("comfort")] / steps)

    def episode_summary(self, i: int) -> dict[str, Any]:
        """What env ``i``'s episode did since its reset: ``episode_weighted_rms_accel``
        (m/s²) and ``episode_reward_terms`` (each term summed)."""
        return {
            "episode_weighted_rms_accel": float(self.episode_weighted_rms_accel([i])[0]),
            "episode_reward_terms": dict(zip(TERMS, self._episode_terms[i].tolist())),  # noqa: B905
        }

    def step_info(self, i: int) -> dict[str, Any]:
        """The per-step info of env ``i`` (copies, SI units)."""
        return self.step_infos([i])[0]

    def step_infos(self, rows: Sequence[int] | None = None) -> list[dict[str, Any]]:
        """The per-step infos of envs ``rows`` (default: all), as :meth:`step_info`.

        Built together: each array entry is a view into a copy made for this call, so
        no entry overlaps another env's or the batch's state, and later steps leave it
        as it is.
        """
        index = np.arange(self.num_envs) if rows is None else np.asarray(rows, dtype=np.intp)
        m = self.n_commands
        out = self._out[index]  # fancy indexing copies
        columns = zip(
            (self.steps[index] * self.config.dt).tolist(),
            self._buffer[index, :6],
            out[:, -3 - m : -m],
            self._buffer[index, self._n + self._nf + self._nl - 1].tolist(),
            out[:, -m:],
            (out[:, self.obs_dim] * COMFORT_REF).tolist(),
            self.terms[index].tolist(),
            strict=True,
        )
        return [
            {
                "time": time,
                "state": state,
                "accel": accel,
                "track": track,
                "force": force,
                "weighted_accel": weighted,
                "reward_terms": dict(zip(TERMS, terms)),  # noqa: B905  (rows of len(TERMS))
            }
            for time, state, accel, track, force, weighted, terms in columns
        ]
