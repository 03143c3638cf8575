"""The controller interface: Stable-Baselines3's ``predict``, single or batched."""

from __future__ import annotations

import dataclasses
import inspect
import json
import numbers
import shlex
from collections.abc import Mapping, Sequence
from importlib import resources
from pathlib import Path
from typing import Any, ClassVar, NamedTuple, TypeVar

import numpy as np
from numpy.typing import NDArray

from rail_env.envs.core import EnvConfig, ObservationLayout
from rail_env.params import is_number, plain
from rail_env.scenarios import TrackOptions, is_profile
from rail_env.user_warnings import warn_user

CONTROLLERS: tuple[str, ...] = ("passive", "pid", "skyhook", "lqr", "lqg", "mpc")
# Controllers that need an env with a preview of the track (preview_seconds > 0).
PREVIEW_CONTROLLERS: tuple[str, ...] = ("preview_mpc",)
# LQR reads the privileged state (observation="full"); LQG and MPC estimate it from
# the sensors, as PPO sees them (they take "full" too).
NEEDS_FULL_STATE = frozenset({"lqr"})
# The controllers with gains tuned by `python -m agents.tune` (shipped in agents/gains/).
TUNABLE: tuple[str, ...] = ("pid", "skyhook", "lqr")
# Hydraulic actuator: spool command per unit of force error (relative to the force
# limit) of the inner force loop that force-demanding controllers close around it.
FORCE_LOOP_GAIN = 3.0


def env_description(env: Any) -> tuple[EnvConfig, ObservationLayout]:
    """The config and observation layout of a QuarterBogie env, vector env or SB3 VecEnv.

    Accepts ``gym.make(...)`` results (wrapped or not), :class:`QuarterBogieVectorEnv`,
    :class:`QuarterBogieSB3VecEnv` and SB3 wrappers around it (``VecNormalize``, ...).
    """
    for candidate in (env, getattr(env, "unwrapped", env)):
        if hasattr(candidate, "config") and hasattr(candidate, "observation_layout"):
            return candidate.config, candidate.observation_layout
    if hasattr(env, "get_attr"):
        try:
            return env.get_attr("config")[0], env.get_attr("observation_layout")[0]
        except AttributeError:
            pass
    inner = type(getattr(env, "unwrapped", env)).__name__  # CartPoleEnv, not TimeLimit
    raise TypeError(
        f"not a QuarterBogie env: {inner} (make one with gym.make('QuarterBogie-v0', ...))"
    )


# What a controller is designed for and a policy trained for: an env that differs in
# one of these is another problem (the track, bogie draws and sensor noise may differ).
# The weighting filter's states are observed; the limits scale an action to a force.
DESIGN_KEYS: tuple[str, ...] = (
    "placement",
    "actuator",
    "dt",
    "observation",
    "preview_seconds",
    "weighting",
    "limits",
)


def config_differences(
    mine: EnvConfig, theirs: EnvConfig, keys: tuple[str, ...]
) -> list[tuple[str, Any, Any]]:
    """``(name, mine, theirs)`` for each of ``keys`` in which the two configs differ, in
    order; a dataclass setting (``params``, ``limits``, ...) by each field that differs
    (``"params.coach_mass"``)."""
    differences = []
    for key in keys:
        a, b = getattr(mine, key), getattr(theirs, key)
        if a != b and dataclasses.is_dataclass(a) and type(a) is type(b):  # name the fields
            differences += [
                (f"{key}.{f.name}", getattr(a, f.name), getattr(b, f.name))
                for f in dataclasses.fields(a)
                if getattr(a, f.name) != getattr(b, f.name)
            ]
        elif a != b:
            differences.append((key, a, b))
    return differences


def design_mismatch(mine: EnvConfig, theirs: EnvConfig) -> str:
    """``"<key>=<mine>, the env has <key>=<theirs>"`` for the first of :data:`DESIGN_KEYS`
    in which the two configs differ, or ''."""
    for key, a, b in config_differences(mine, theirs, DESIGN_KEYS)[:1]:
        return f"{key}={a!r}, the env has {key}={b!r}"
    return ""


def observation_batch(observation: Any, width: int, who: str) -> tuple[NDArray[np.float64], bool]:
    """``observation`` as a batch ``(N, width)`` of floats, and whether it was one ``(width,)``;
    ValueError naming ``who`` if it is not numbers of that shape or not finite."""
    try:
        obs = np.asarray(observation, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{who} expects numeric observations, got {observation!r}") from None
    single = obs.ndim == 1
    batch = obs[None] if single else obs
    if batch.ndim != 2 or batch.shape[1] != width:
        raise ValueError(
            f"{who} expects observations of {width} entries, one (d,) or a batch (N, d), "
            f"got shape {obs.shape}"
        )
    if not np.isfinite(batch).all():
        rows = np.nonzero(~np.isfinite(batch).all(axis=1))[0]
        raise ValueError(f"{who}: observation row(s) {rows.tolist()} are not finite")
    return batch, single


_C = TypeVar("_C", bound="Controller")  # from_env builds the class it is called on


class Controller:
    """Base class: ``predict(observation, state, episode_start, deterministic)``.

    Subclasses implement :meth:`_act` on a batch of observations ``(N, d)`` and, if
    they have memory, :meth:`_reset_rows`. The memory is per batch row; rows reset where
    ``episode_start`` is true (and all rows when the batch size changes).

    Parameters
    ----------
    config : EnvConfig
        The env the controller is for.
    layout : ObservationLayout
        Its observation entries.
    """

    name = "controller"
    uses_preview: ClassVar[bool] = False  # True: _act gets the preview entries too

    def __init__(self, config: EnvConfig, layout: ObservationLayout) -> None:
        self.config = config
        # The classical controllers do not use a preview of the track: they read the
        # entries before it.
        self.layout = layout.without_preview()
        self._built_for = tuple(layout.names)
        self._obs_width = len(layout.names)
        self.n_actions = 2 if config.placement == "both" else 1
        self._batch = 0

    @classmethod
    def from_env(cls: type[_C], env: Any, **kwargs: Any) -> _C:
        """Build for ``env`` (any form accepted by :func:`env_description`); NumPy
        scalars in ``kwargs`` are the Python numbers they hold, as in the env's."""
        config, layout = env_description(env)
        params = list(inspect.signature(cls.__init__).parameters.values())[3:]  # past layout
        accepted = [p.name for p in params]
        unknown = sorted(set(kwargs) - set(accepted))
        if unknown and all(p.kind != p.VAR_KEYWORD for p in params):
            # Python's own TypeError names the first only, and nothing valid
            raise TypeError(
                f"{cls.__name__} takes no argument(s) {unknown}; it takes {accepted or 'none'}"
            )
        return cls(config, layout, **plain(kwargs))

    def predict(
        self,
        observation: NDArray,
        state: Any = None,
        episode_start: NDArray | None = None,
        deterministic: bool = True,
    ) -> tuple[NDArray[np.float32], Any]:
        """Action(s) in [-1, 1] for one observation ``(d,)`` or a batch ``(N, d)``.

        ``episode_start`` (as SB3 passes it): one flag per observation, or one for all;
        the rows flagged forget their memory (a PID's integral, a filter's estimate).
        ``state`` is returned as given, and ``deterministic`` is ignored: the classical
        controllers are deterministic.
        """
        c = self.config
        batch, single = observation_batch(
            observation,
            self._obs_width,
            f"{self.name} controller ({c.placement}/{c.actuator}/{c.observation})",
        )
        mask = None
        if episode_start is not None:
            mask = np.asarray(episode_start, dtype=bool).reshape(-1)
            if mask.size == 1:  # one flag for every row
                mask = np.repeat(mask, batch.shape[0])
            elif mask.size != batch.shape[0]:
                raise ValueError(
                    f"{self.name} controller: episode_start has {mask.size} entries for "
                    f"{batch.shape[0]} observation(s); give one per observation (or one)"
                )
        if batch.shape[0] != self._batch:
            self._batch = batch.shape[0]
            self._reset_rows(np.ones(self._batch, dtype=bool), new_batch=True)
        elif mask is not None and mask.any():
            self._reset_rows(mask, new_batch=False)
        width = self._obs_width if self.uses_preview else len(self.layout.names)
        action = np.clip(self._act(batch[:, :width]), -1.0, 1.0)
        action32: NDArray[np.float32] = action.astype(np.float32)
        return (action32[0] if single else action32), state

    def check_env(self, env: Any) -> None:
        """Raise ValueError if ``env`` is not the kind of env this controller was built for.

        Its placement, actuator, control period, observation, preview, comfort weighting
        and limits (:data:`DESIGN_KEYS`) must be the ones the controller was built (and
        its gains tuned or its model discretised) for. The
        track, the bogie's parameters and sensor noise may differ: a robustness test runs
        a controller on bogies or sensors it was not designed for.

        Examples
        --------
        >>> import gymnasium as gym
        >>> import rail_env
        >>> from agents import make_controller
        >>> pid = make_controller("pid", gym.make("QuarterBogie-v0", placement="secondary"))
        >>> try:
        ...     pid.check_env(gym.make("QuarterBogie-v0", placement="primary"))
        ... except ValueError as error:
        ...     print(str(error).split(";")[0])
        the pid controller was built for placement='secondary', the env has placement='primary'
        """
        config, layout = env_description(env)
        differ = design_mismatch(self.config, config)
        if differ:
            raise ValueError(
                f"the {self.name} controller was built for {differ}; build one for that "
                f"env: make_controller({self.name!r}, env)"
            )
        if tuple(layout.names) != self._built_for:
            raise ValueError(
                f"the {self.name} controller was built for the observation entries "
                f"{list(self._built_for)}, the env has {list(layout.names)}; build one for "
                f"that env: make_controller({self.name!r}, env)"
            )

    def reset(self) -> None:
        """Forget all memory (the next call starts fresh episodes)."""
        self._batch = 0

    def _reset_rows(self, mask: NDArray[np.bool_], new_batch: bool) -> None:
        """Reset the memory of the rows in ``mask`` (allocate it if ``new_batch``)."""

    def _act(self, obs: NDArray[np.float64]) -> NDArray[np.float64]:
        raise NotImplementedError

    def signal(self, obs: NDArray[np.float64], name: str) -> NDArray[np.float64]:
        """Observation entry ``name`` in SI units, shape (N,)."""
        i = self.layout.index(name)
        return obs[:, i] * self.layout.scales[i]

    @property
    def force_max(self) -> NDArray[np.float64]:
        return np.array(self.config.limits.force_max(self.config.placement))

    def command_for(
        self,
        force: NDArray[np.float64],
        obs: NDArray[np.float64],
        loop_gain: float | NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """The actuator command that realises a force demand ``force`` (N, m), N.

        Ideal and lag actuators take the force (set-point) itself. The hydraulic servo
        takes a spool opening, which sets a flow and so a rate of force: an inner
        proportional force loop on the measured actuator force (a load-pressure
        transducer) turns the demand into a spool command, as on real servo-hydraulics.
        ``loop_gain``: one for all actuators, or one per actuator (secondary first).
        """
        demand = force / self.force_max
        if self.config.actuator != "hydraulic":
            return demand
        across = (
            ("secondary", "primary")
            if self.config.placement == "both"
            else (self.config.placement,)
        )
        measured = np.column_stack([self.signal(obs, f"{a}_force") for a in across])
        return loop_gain * (demand - measured / self.force_max)


def loops(placement: str) -> tuple[str, ...]:
    """The suspensions a placement has actuators in, secondary first."""
    return ("secondary", "primary") if placement == "both" else (placement,)


def gain_number(value: Any, what: str) -> float:
    """``value`` as a float if it is a real number (NaN included: the caller checks the
    range); else a ValueError, "``what``, got ...". A bool, None or text from a gains
    file is not a gain (``True`` would run as 1).

    Examples
    --------
    >>> from agents.base import gain_number
    >>> gain_number(np.float32(2.5), "kp must be a number")
    2.5
    >>> gain_number(True, "kp must be a number")
    Traceback (most recent call last):
    ...
    ValueError: kp must be a number, got True
    """
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
        raise ValueError(f"{what}, got {value!r}")
    return float(value)


def gain_array(gains: Any, what: str) -> NDArray[np.float64]:
    """``gains`` as a float array if they are real numbers; else a ValueError, "``what``,
    got ..." (NumPy would read ``True`` as 1 and name no gain for text)."""
    try:
        raw = np.asarray(gains)
    except ValueError:  # ragged
        raise ValueError(f"{what}, got {gains!r}") from None
    if raw.dtype.kind not in "iuf":
        raise ValueError(f"{what}, got {gains!r}")
    return raw.astype(float)


class LoopController(Controller):
    """One force-demanding loop per actuator on a measured signal (PID, skyhook).

    Subclasses set :attr:`loop_signals` (the observation entry each loop reads, by the
    suspension its actuator acts across), :attr:`fallback` (untuned gains) and
    :meth:`_check_gains`. Gains default to the tuned ones shipped for the case.
    """

    loop_signals: ClassVar[dict[str, str]] = {}
    fallback: ClassVar[dict[str, Any]] = {}
    # Settings a gains file may hold beside the loops' gains (and force_loop_gain).
    extra_settings: ClassVar[tuple[str, ...]] = ()

    def __init__(
        self,
        config: EnvConfig,
        layout: ObservationLayout,
        gains: Any = None,
        force_loop_gain: float | Mapping[str, float] | None = None,
    ) -> None:
        super().__init__(config, layout)
        self.loops = loops(config.placement)
        self.signals = tuple(self.loop_signals[loop] for loop in self.loops)
        missing = [name for name in self.signals if name not in layout.names]
        if missing:
            raise ValueError(
                f"the {self.name} controller reads {missing}, measured by the sensors: make "
                f"the env with observation='sensors' (it has observation={config.observation!r})"
            )
        # How the env differs from the one the shipped gains were tuned on (they warn).
        self.tuned_elsewhere: list[str] = []
        self._given_settings: dict[str, Any] = {}  # of extra_settings, from the gains
        if gains is None:
            gains, self.tuned_elsewhere = default_gains(self.name, config, self.fallback)
        if isinstance(gains, dict):
            extra = ("force_loop_gain", *self.extra_settings)
            unknown = sorted(set(map(str, gains)) - {*self.loops, *extra})
            if unknown:  # a typo, or another placement's loop, would be ignored
                raise ValueError(
                    f"{self.name} gains for placement {config.placement!r} take the loops "
                    f"{list(self.loops)} (and {', '.join(extra)}); unknown {unknown}"
                )
            if force_loop_gain is None:
                force_loop_gain = gains.get("force_loop_gain")
            self._given_settings = {k: gains[k] for k in self.extra_settings if k in gains}
        self.force_loop_gain = self._check_force_loop_gain(
            FORCE_LOOP_GAIN if force_loop_gain is None else force_loop_gain
        )
        self.gains = self._check_gains(gains)

    def _check_force_loop_gain(self, value: Any) -> NDArray[np.float64]:
        """The hydraulic force loops' gains, one per loop: one number for all, or
        ``{loop: gain}`` (on ``both``, the primary and secondary cylinders differ)."""
        what = (
            "force_loop_gain (the hydraulic servo's force loop, spool per unit force "
            f"error) must be finite and > 0, one number or one per loop {list(self.loops)}"
        )
        if isinstance(value, Mapping):
            keys = sorted(map(str, value))
            if keys != sorted(self.loops):
                raise ValueError(f"{what}; got the loops {keys}")
            given = [value[loop] for loop in self.loops]
        else:
            given = [value] * len(self.loops)
        if not all(is_number(g) and g > 0 for g in given):
            # <= 0 feeds the measured force back with the wrong sign (or not at all)
            raise ValueError(f"{what}, got {value!r}")
        return np.array([float(g) for g in given])

    def force_loop_gain_dict(self) -> float | dict[str, float]:
        """:attr:`force_loop_gain` as a gains file keeps it: one number if the loops
        share it."""
        k = self.force_loop_gain
        if np.all(k == k[0]):
            return float(k[0])
        return {loop: float(g) for loop, g in zip(self.loops, k, strict=True)}

    def _check_gains(self, gains: Any) -> NDArray[np.float64]:
        raise NotImplementedError

    def measured(self, obs: NDArray[np.float64]) -> NDArray[np.float64]:
        """Each loop's signal in SI units, ``(N, n_loops)``."""
        return np.column_stack([self.signal(obs, s) for s in self.signals])


def gains_file(controller: str, placement: str, actuator: str) -> str:
    return f"{controller}-{placement}-{actuator}.json"


# The env settings that make the plant and the cost tuned gains were fitted to. The
# tracks, observation, episode length, drawn bogies, sensor noise and preview are the
# scenario the tuned controller is tested in, and may differ.
TUNED_FOR: tuple[str, ...] = (
    "dt",
    "weighting",
    "reward_weights",
    "params",
    "limits",
    "actuator_options",
    "bump_stops",
)


def _shown(value: Any) -> str:
    return f"{value:g}" if is_number(value) and not isinstance(value, bool) else repr(value)


def tuning_differences(
    tuned_env: Mapping[str, Any], config: EnvConfig, there: str = "tuned"
) -> list[str]:
    """Where ``config`` differs from the env tuned gains were fitted on (a gains file's
    ``env``, the arguments it was tuned with) in plant or cost (:data:`TUNED_FOR`), one
    ``"<setting> <here> here, <there's> <there>"`` each; [] if nowhere.

    Examples
    --------
    >>> from rail_env.envs.core import EnvConfig
    >>> heavy = EnvConfig.from_kwargs(params={"coach_mass": 12000.0}, dt=0.005)
    >>> tuning_differences({"track": "random", "observation": "sensors"}, heavy)
    ['dt 0.005 here, 0.01 tuned', 'params.coach_mass 12000 here, 8000 tuned']
    >>> tuning_differences({"track": "random"}, EnvConfig.from_kwargs(track="step"))
    []
    """
    kept = {key: tuned_env[key] for key in TUNED_FOR if key in tuned_env}
    tuned = EnvConfig.from_kwargs(actuator=tuned_env.get("actuator", config.actuator), **kept)
    return [
        f"{name} {_shown(a)} here, {_shown(b)} {there}"
        for name, a, b in config_differences(config, tuned, TUNED_FOR)
    ]


def _track_options(env_kwargs: Mapping[str, Any]) -> TrackOptions:
    """The track options of env arguments (the rest ignored), defaults where unset."""
    return TrackOptions().updated(
        **{k: v for k, v in env_kwargs.items() if k in TrackOptions.__dataclass_fields__}
    )


def tracks_description(env_kwargs: Mapping[str, Any]) -> str:
    """The tracks an env's episodes run on (its ``track`` and line), in words: what a
    run trained on, or what tuned gains were fitted to.

    Examples
    --------
    >>> tracks_description({"track": "random"})
    'random tracks, fra4 at 30 m/s'
    >>> tracks_description({"track": "step", "step_amplitude": 0.02})
    'steps of 20 mm'
    >>> tracks_description({"track": "line.csv", "speed": 40, "profile_start": "random"})
    'the profile line.csv at 40 m/s, from random starts'
    """
    track = str(env_kwargs.get("track", EnvConfig().track))
    options = _track_options(env_kwargs)
    if track == "random":
        return f"random tracks, {options.spectrum} at {options.speed:g} m/s"
    if track == "step":
        return f"steps of {1000 * options.step_amplitude:g} mm"
    if track == "bump":
        return f"bumps of {1000 * options.bump_height:g} mm over {options.bump_length:g} m"
    if track == "mixed":
        return "mixed tracks (steps, bumps and random ones of drawn size, spectrum and speed)"
    start = options.profile_start
    where = "from random starts" if start == "random" else f"from {start:g} m past its first sample"
    return f"the profile {track} at {options.speed:g} m/s" + (f", {where}" if start else "")


def tuned_on_other_tracks(
    tuned_env: Mapping[str, Any], trained_env: Mapping[str, Any]
) -> tuple[str, str] | None:
    """The tracks that gains were tuned on (a gains file's ``env``) and those a policy
    trained on (its run's env), in words (:func:`tracks_description`), as a pair if they
    differ; None if they are the same, or if the gains' env names no tracks (a file
    written by hand: its tracks are not known) or cannot be read (an edited file: not
    known either). A fair baseline is tuned on the tracks
    the policy learned on: on others, whichever of the two learned nearer the tracks of
    a comparison is favoured.

    Examples
    --------
    >>> tuned_on_other_tracks({"track": "random"}, {"track": "random", "speed": 30.0}) is None
    True
    >>> tuned_on_other_tracks({"track": "random"}, {"track": "random", "spectrum": "fra6"})
    ('random tracks, fra4 at 30 m/s', 'random tracks, fra6 at 30 m/s')
    >>> tuned_on_other_tracks({"params": {"coach_mass": 12000.0}}, {"track": "step"}) is None
    True
    >>> tuned_on_other_tracks({"track": "random", "spectrum": "fra9"}, {}) is None  # edited
    True

    Episodes of another length are other tracks too: each one starts at rest, so a
    short one weighs the start more.

    >>> tuned_on_other_tracks({"track": "step", "episode_seconds": 1.0}, {})  # doctest: +ELLIPSIS
    ('steps of 10 mm, in 1-s episodes', 'mixed tracks (...), in 10-s episodes')
    """

    def described(env: Mapping[str, Any]) -> str:
        track = str(env.get("track", EnvConfig().track))
        if is_profile(track):  # one file, however its path was written
            env = {**env, "track": str(Path(track).resolve())}
        return tracks_description(env)

    if "track" not in tuned_env:
        return None
    default = EnvConfig().episode_seconds
    try:
        tuned, tuned_length = described(tuned_env), float(tuned_env.get("episode_seconds", default))
    except (TypeError, ValueError):  # an edited file's record: its tracks are not known
        return None
    trained = described(trained_env)
    lengths = [tuned_length, float(trained_env.get("episode_seconds", default))]
    if lengths[0] != lengths[1]:
        tuned, trained = (
            f"{tuned}, in {lengths[0]:g}-s episodes",
            f"{trained}, in {lengths[1]:g}-s episodes",
        )
    return None if tuned == trained else (tuned, trained)


def tune_command(controller: str, trained_env: Mapping[str, Any], train_command: str = "") -> str:
    """The ``python -m agents.tune`` command that tunes ``controller`` on a run's tracks,
    weighting and episode length (its ``env``), with the ``--config`` file of its
    ``train_command`` if it had one, writing the gains to a folder ``DIR`` of their own.

    Examples
    --------
    >>> env = {"placement": "secondary", "track": "random", "spectrum": "german-high",
    ...        "speed": 40.0}
    >>> command = "python train.py --placement secondary --config my.yml"
    >>> import textwrap
    >>> print(textwrap.fill(tune_command("pid", env, command), 76, break_on_hyphens=False))
    python -m agents.tune --controller pid --placement secondary --actuator
    ideal --track random --spectrum german-high --speed 40 --config my.yml
    --write-gains --gains-dir DIR
    """
    track = str(trained_env.get("track", EnvConfig().track))
    options = _track_options(trained_env)
    flags = ["--controller", controller, "--placement", str(trained_env["placement"])]
    flags += ["--actuator", str(trained_env.get("actuator", "ideal")), "--track", track]
    if track == "random":
        flags += ["--spectrum", options.spectrum]
    if track in ("random", "bump") or is_profile(track):
        flags += ["--speed", f"{options.speed:g}"]
    if is_profile(track) and options.profile_start != "random":  # tune's default for one
        flags += ["--profile-start", f"{options.profile_start or 0:g}"]
    if trained_env.get("weighting", "Wk") != "Wk":
        flags += ["--weighting", str(trained_env["weighting"])]
    seconds = trained_env.get("episode_seconds")
    if seconds is not None and seconds != EnvConfig().episode_seconds:
        flags += ["--seconds", f"{seconds:g}"]
    try:
        words = shlex.split(train_command)
    except ValueError:  # a command line written by hand: its file cannot be named
        words = []
    for i, word in enumerate(words):
        if word == "--config" and i + 1 < len(words):
            flags += ["--config", words[i + 1]]
        elif word.startswith("--config="):
            flags += ["--config", word.partition("=")[2]]
    return "python -m agents.tune " + shlex.join([*flags, "--write-gains", "--gains-dir", "DIR"])


def other_tracks_note(
    records: Sequence[Mapping[str, Any]],
    trained_env: Mapping[str, Any],
    train_command: str,
    compare: str,
) -> tuple[str, list[str]]:
    """A note on the tuned gains among ``records`` (:func:`load_gains`) that were tuned
    on other tracks than a PPO run trained on (:func:`tuned_on_other_tracks`; its env
    ``trained_env`` and command line ``train_command``), with the commands that tune
    them on the run's tracks into a folder ``DIR``, and ``compare``, the one that then
    compares against those; and their controllers. ('', []) if all were tuned on the
    run's tracks. A file that records no env is left out (:func:`warn_if_tuned_elsewhere`
    says so).

    Examples
    --------
    >>> shipped = {"controller": "pid", "path": "pid.json", "env": {"track": "random"}}
    >>> run_env = {"placement": "secondary", "track": "random", "speed": 40.0}
    >>> compare = "evaluate.py --model runs/fast --gains-dir DIR"
    >>> note, names = other_tracks_note([shipped], run_env, "", compare)
    >>> names, note[:71]
    (['pid'], 'the gains of pid (pid.json) were tuned on random tracks, fra4 at 30 m/s')
    >>> note[-79:]
    'write-gains --gains-dir DIR, then evaluate.py --model runs/fast --gains-dir DIR'
    >>> other_tracks_note([shipped], {**run_env, "speed": 30.0}, "", compare)
    ('', [])
    """
    by_tracks: dict[str, list[str]] = {}
    names: list[str] = []
    trained = ""
    for record in records:
        tuned_env = record.get("env")
        if not isinstance(tuned_env, Mapping):
            continue
        try:
            other = tuned_on_other_tracks(tuned_env, trained_env)
        except (TypeError, ValueError):  # an edited file: warn_if_tuned_elsewhere says so
            continue
        if other is not None:
            controller = str(record.get("controller", "the controller"))
            by_tracks.setdefault(other[0], []).append(f"{controller} ({record.get('path')})")
            names.append(controller)
            trained = other[1]
    if not names:
        return "", []
    tuned = [
        f"{' and '.join(who)} {'on' if k else 'were tuned on'} {tracks}"
        for k, (tracks, who) in enumerate(by_tracks.items())
    ]
    commands = " and ".join(tune_command(name, trained_env, train_command) for name in names)
    return (
        f"the gains of {', those of '.join(tuned)}, and PPO trained on {trained}: not the "
        "same tracks, so the comparison favours the one that learned nearer the tracks it "
        f"runs on. For gains tuned on PPO's: {commands}, then {compare}",
        names,
    )


def warn_if_tuned_elsewhere(
    record: Mapping[str, Any], source: str | Path, config: EnvConfig
) -> list[str]:
    """Warn if the tuned gains ``record`` (read from ``source``) were fitted to another
    plant or cost than ``config``'s (:func:`tuning_differences`): a policy trained on
    ``config``'s env, compared against them, is not compared on equal terms. Returns the
    differences ([] if none)."""
    if not isinstance(record.get("env"), Mapping):  # written by hand: say so, do not guess
        differences = ["the file records no env they were tuned on ('env', as tune writes)"]
    else:
        try:
            differences = tuning_differences(record["env"], config)
        except (TypeError, ValueError) as exc:  # an edited file
            differences = [f"its env record is not readable ({exc})"]
    if not differences:
        return []
    controller = record.get("controller", "the controller")
    # agents.tune has a flag for the weighting; the rest of the env takes a --config file
    weighting = any(d.startswith("weighting ") for d in differences)
    in_file = any(not d.startswith("weighting ") for d in differences)
    flags = (f" --weighting {config.weighting}" if weighting else "") + (
        " --config FILE" if in_file else ""
    )
    warn_user(
        f"the {controller} gains of {source} were tuned for another env "
        f"({'; '.join(differences)}), not this one: a comparison against them is not on "
        "equal terms. For one, tune them on this env: python -m agents.tune --controller "
        f"{controller} --placement {config.placement} --actuator {config.actuator}{flags} "
        "--write-gains --gains-dir DIR"
        + (" (FILE: the env as train.py's --config takes it)" if in_file else "")
        + ", then evaluate.py --gains-dir DIR"
    )
    return differences


def load_gains(
    controller: str, placement: str, actuator: str, folder: str | Path | None = None
) -> dict[str, Any] | None:
    """The tuned gains of this case in ``folder`` (as ``python -m agents.tune
    --write-gains --gains-dir`` writes them), by default those shipped in
    ``agents/gains/``; None if there are none."""
    name = gains_file(controller, placement, actuator)
    path = (resources.files("agents") / "gains" if folder is None else Path(folder)) / name
    if not path.is_file():
        return None
    retune = (
        f"python -m agents.tune --controller {controller} --placement {placement} "
        f"--actuator {actuator} --write-gains"
    )
    if folder is None:  # a shipped file: the repository has it
        retune = f"restore it (git checkout agents/gains) or tune anew: {retune}"
    else:  # a folder of the user's own
        retune = f"tune anew: {retune} --gains-dir {shlex.quote(str(folder))}"
    try:
        record = json.loads(path.read_text(encoding="utf-8"), object_pairs_hook=_once_each)
    except OSError as exc:  # another user's folder, say
        raise ValueError(f"{path}: cannot read tuned gains ({exc.strerror})") from None
    except ValueError as exc:  # a hand edit gone wrong: name the file, not the JSON parser
        raise ValueError(f"{path}: not readable tuned gains ({exc}); {retune}") from None
    if not isinstance(record, dict) or record.get("gains") is None:
        # null would leave the controller its shipped gains, under this file's name
        got = ", got null" if isinstance(record, dict) and "gains" in record else ""
        raise ValueError(
            f"{path}: tuned gains need a 'gains' entry (as tune writes){got}; {retune}"
        )
    case = {"controller": controller, "placement": placement, "actuator": actuator}
    other = {k: record[k] for k in case if k in record and record[k] != case[k]}
    if other:  # a file renamed or copied in by hand
        raise ValueError(f"{path}: holds the gains of {other}, not of {case}; {retune}")
    record.setdefault("controller", controller)
    record["path"] = str(path)
    return record


def _once_each(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """A JSON object's pairs as a dict; ValueError for a key given twice (json keeps the
    later one unsaid: a hand-edited gains file's first value would be dropped)."""
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"the key {key!r} is given twice in one object")
        out[key] = value
    return out


def shipped_gains(controller: str, config: EnvConfig) -> dict[str, Any] | None:
    """The gains shipped for ``config``'s case (:func:`load_gains`), with a warning if
    they were tuned for another plant or cost (:func:`warn_if_tuned_elsewhere`)."""
    record = load_gains(controller, config.placement, config.actuator)
    if record is not None:
        record["tuned_elsewhere"] = warn_if_tuned_elsewhere(record, record["path"], config)
    return record


class TunedGains(NamedTuple):
    """A controller's gains from a folder of tuned gains (:func:`gains_from`)."""

    kwargs: dict[str, Any]  # for the controller's constructor; {} for none there
    tuned_elsewhere: list[str]  # how the env differs from the one they were tuned on
    path: Path | None  # the file they came from


def is_shipped_gains_folder(folder: str | Path) -> bool:
    """Whether ``folder`` is the shipped gains' own (``agents/gains``)."""
    shipped = resources.files("agents") / "gains"
    return isinstance(shipped, Path) and Path(folder).resolve() == shipped.resolve()


def gains_from(folder: str | Path | None, name: str, config: EnvConfig) -> TunedGains:
    """Controller ``name``'s keyword arguments for its tuned gains in ``folder`` (as
    ``python -m agents.tune --write-gains --gains-dir`` writes them), how ``config``
    differs from the env they were tuned on, and their file; no keyword arguments if it
    has none there or ``folder`` is None, and the controller then loads the shipped ones
    itself. Warns, as for the shipped ones, if they were tuned for another plant or cost,
    and if ``python -m agents.tune`` wrote them before its searches started from the
    gains already there (2026-12-23): such a search could end far from the optimum (a
    copy of the shipped gains, some of which predate it too, does not warn).
    ``folder`` naming the shipped gains' own (``agents/gains``) is the shipped gains."""
    if folder is None or name not in TUNABLE or is_shipped_gains_folder(folder):
        return TunedGains({}, [], None)
    record = load_gains(name, config.placement, config.actuator, folder)
    if record is None:
        return TunedGains({}, [], None)
    path = Path(record["path"])
    elsewhere = warn_if_tuned_elsewhere(record, path, config)
    tuner = str(record.get("command", "")).startswith("python -m agents.tune")
    if tuner and "started_from" not in record and not _shipped_gains(record, name, config):
        warn_user(
            f"the {name} gains of {path} were tuned before python -m agents.tune started "
            "from the gains already there and polished its best trial (2026-12-23): such a "
            "search could end far from the optimum (for a 24 kN actuator at -199.3 where "
            "the shipped gains give -129.4), and a comparison against them could flatter the "
            f"policy; tune again: {record['command']}"
        )
    if name != "lqr":
        return TunedGains({"gains": record["gains"]}, elsewhere, path)  # the controller checks
    lqr = record["gains"]
    if not isinstance(lqr, Mapping) or lqr.get("weight_scale") is None:  # None: the default
        raise ValueError(f"{path}: LQR's tuned gains are a 'weight_scale' (a number > 0)")
    return TunedGains({"weight_scale": lqr["weight_scale"]}, elsewhere, path)


def make_tuned_controller(name: str, env: Any, given: TunedGains, **kwargs: Any) -> Controller:
    """:func:`make_controller` with the gains ``given`` (:func:`gains_from`) and
    ``kwargs``; a ValueError names the gains file, whose values the controller checks.

    Examples
    --------
    >>> import gymnasium as gym
    >>> import rail_env
    >>> from agents.base import TunedGains, make_tuned_controller
    >>> env = gym.make("QuarterBogie-v0")
    >>> given = TunedGains({"gains": {"secondary": None}}, [], Path("sky.json"))
    >>> make_tuned_controller("skyhook", env, given)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    ValueError: sky.json: the skyhook gain of loop 'secondary' must be ... N s/m, got None
    """
    try:
        return make_controller(name, env, **given.kwargs, **kwargs)
    except ValueError as exc:
        if given.path is None:
            raise
        raise ValueError(f"{given.path}: {exc}") from None


def _shipped_gains(record: Mapping[str, Any], name: str, config: EnvConfig) -> bool:
    """Whether ``record`` holds the shipped gains of its case: a copy of the shipped
    file, which the docs say the later tuner did not beat (docs/results.md)."""
    shipped = load_gains(name, config.placement, config.actuator)
    return shipped is not None and shipped["gains"] == record["gains"]


def running_gains(name: str, config: EnvConfig, given: TunedGains) -> dict[str, Any] | None:
    """The gains file's record (:func:`load_gains`) that controller ``name``, built on
    ``config``'s env with ``given`` (:func:`gains_from`), runs: the folder's if it had
    them, else the shipped one; None for a controller without tuned gains."""
    if name not in TUNABLE:
        return None
    folder = given.path.parent if given.path is not None else None
    return load_gains(name, config.placement, config.actuator, folder)


def default_gains(
    controller: str, config: EnvConfig, fallback: dict[str, Any]
) -> tuple[Any, list[str]]:
    """Tuned gains if shipped, else ``fallback`` with a warning saying how to tune; and
    how ``config`` differs from the env they were tuned on (:func:`shipped_gains`)."""
    record = shipped_gains(controller, config)
    if record is not None:
        return record["gains"], record["tuned_elsewhere"]
    placement, actuator = config.placement, config.actuator
    warn_user(
        f"no tuned {controller} gains for {placement}/{actuator}; using untuned defaults. "
        f"Tune: python -m agents.tune --controller {controller} --placement {placement} "
        f"--actuator {actuator} --write-gains"
    )
    return fallback, []


def observation_for(name: str) -> str:
    """The env observation controller ``name`` reads: ``full`` for LQR, else ``sensors``."""
    return "full" if name in NEEDS_FULL_STATE else "sensors"


def make_controller(name: str, env: Any, **kwargs: Any) -> Controller:
    """Build controller ``name`` (one of :data:`CONTROLLERS`, or of
    :data:`PREVIEW_CONTROLLERS` for an env with a preview) for ``env``.

    Examples
    --------
    >>> import gymnasium as gym
    >>> import rail_env
    >>> from agents import make_controller
    >>> env = gym.make("QuarterBogie-v0")
    >>> obs, _ = env.reset(seed=0)
    >>> action, _ = make_controller("skyhook", env).predict(obs)
    >>> action.shape
    (1,)
    """
    from agents.lqg import LQGController
    from agents.lqr import LQRController
    from agents.mpc import MPCController, PreviewMPCController
    from agents.passive import PassiveController
    from agents.pid import PIDController
    from agents.skyhook import SkyhookController

    classes: dict[str, type[Controller]] = {
        "passive": PassiveController,
        "pid": PIDController,
        "skyhook": SkyhookController,
        "lqr": LQRController,
        "lqg": LQGController,
        "mpc": MPCController,
        "preview_mpc": PreviewMPCController,
    }
    if name not in classes:
        valid = [*CONTROLLERS, *PREVIEW_CONTROLLERS]
        raise ValueError(f"unknown controller {name!r}; valid controllers: {valid}")
    return classes[name].from_env(env, **kwargs)
