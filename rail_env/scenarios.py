"""Scenarios: which track an episode runs on, drawn from the env's own random generator.

A scenario is named by ``kind``: ``step``, ``bump``, ``random``, ``mixed`` (a draw of one of
the first three with randomised amplitude, spectrum and speed; the training default) or
the path of a profile CSV. :class:`TrackOptions` holds the fixed settings; ``mixed``
ignores the amplitude and speed settings and draws its own within documented ranges.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from rail_env.params import is_number, loose_match, near_choice, plain_fields
from rail_env.tracks import (
    SPECTRA,
    BumpTrack,
    ProfileTrack,
    RandomTrack,
    StepTrack,
    Track,
    check_spectrum,
)
from rail_env.user_warnings import UnitWarning, warn_user

TRACK_KINDS: tuple[str, ...] = ("step", "bump", "random", "mixed")

# mixed: probabilities of step, bump, random and the ranges drawn from.
MIXED_PROBABILITIES = (0.2, 0.2, 0.6)
MIXED_STEP_AMPLITUDE = (0.002, 0.015)  # m, either sign
MIXED_BUMP_HEIGHT = (0.005, 0.02)  # m, bump or dip
MIXED_BUMP_LENGTH = (1.0, 10.0)  # m
MIXED_SPEED = (15.0, 45.0)  # m/s
MIXED_SPECTRA = ("fra3", "fra4", "fra5", "fra6", "german-low", "german-high")
PROFILE_START_RANDOM = "random"  # a measured profile's start, drawn per episode


# The fastest speed a track is run at, m/s: the wheel-rail record is 574.8 km/h (TGV,
# 2007), 159.7 m/s. Above it a speed is most likely in km/h, 300 for 83.3 m/s.
MAX_SPEED = 160.0
# Above this, m/s, a speed is warned of: 250 km/h is more than the ICF coach's 160 km/h
# and most lines' limits, and 100 km/h typed for m/s would run 3.6 times too fast.
LIKELY_KMH_SPEED = 250.0 / 3.6
# Heights above these, m, are mm given as m, most likely: the paper's unit step is 1 m
# (the linear bogie's response scales with it), and no bump or dip of a track is 10 cm.
LARGEST_STEP = 1.0
LARGEST_BUMP = 0.1


@dataclass(frozen=True)
class TrackOptions:
    """Settings of the fixed scenarios.

    Parameters
    ----------
    step_amplitude : float
        Height of the ``step``, m. Default 10 mm, a severe rail joint; 1.0 is the paper's
        unit step (the model is linear, so every response scales with it).
    step_time : float
        When the step happens, s. Default 0.5 s, so an episode starts on a level track.
    bump_height : float
        Peak of the raised-cosine ``bump``, m (negative: a dip). Default 10 mm.
    bump_length : float
        Length of the bump, m. Default 2 m.
    spectrum : str
        Spectrum of the ``random`` track (see :data:`rail_env.tracks.SPECTRA`).
        Default ``fra4``, an average main line.
    speed : float
        Vehicle speed, m/s, of the spatial tracks, at most :data:`MAX_SPEED` (160 m/s).
        Default 30 m/s (108 km/h), a typical speed for ICF coaches.
    profile_start : float or "random"
        Where on a measured profile an episode starts, m past its first sample. Default
        0: every episode runs the section's first ``episode_seconds``. ``"random"``
        draws the start per episode, uniform over the starts whose episode (and preview)
        the section covers, so training sees the whole section.
    """

    step_amplitude: float = 0.01
    step_time: float = 0.5
    bump_height: float = 0.01
    bump_length: float = 2.0
    spectrum: str = "fra4"
    speed: float = 30.0
    profile_start: float | str = 0.0

    def __post_init__(self) -> None:
        plain_fields(self)  # NumPy scalars: their numbers
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "spectrum":
                check_spectrum(value)
            elif f.name == "profile_start":
                if not (value == PROFILE_START_RANDOM or (is_number(value) and value >= 0)):
                    raise ValueError(
                        f"profile_start must be a distance >= 0 m past the profile's first "
                        f"sample or {PROFILE_START_RANDOM!r}, got {value!r}"
                    )
            elif not is_number(value):
                raise ValueError(f"{f.name} must be a finite number, got {value!r}")
        if self.speed <= 0:
            raise ValueError(f"speed must be > 0 m/s, got {self.speed!r}")
        if self.speed > MAX_SPEED:  # km/h given for m/s, most likely
            raise ValueError(
                f"speed is in m/s, at most {MAX_SPEED:g} ({MAX_SPEED * 3.6:g} km/h, about the "
                f"wheel-rail speed record); got {self.speed:g} m/s ({self.speed * 3.6:g} km/h); "
                f"{self.speed:g} km/h is {self.speed / 3.6:.4g} m/s"
            )
        if self.speed > LIKELY_KMH_SPEED:
            warn_user(
                f"speed {self.speed:g} m/s is {self.speed * 3.6:g} km/h, above any ICF coach's "
                f"160 km/h: the speed is in m/s, and {self.speed:g} km/h would be "
                f"{self.speed / 3.6:.4g} m/s",
                UnitWarning,
            )
        for name, limit, why in (
            ("step_amplitude", LARGEST_STEP, "the paper's unit step is 1 m"),
            ("bump_height", LARGEST_BUMP, "a dip at a joint or a crossing is millimetres"),
        ):
            value = getattr(self, name)
            if abs(value) > limit:  # 10 meant as mm, most likely
                warn_user(
                    f"{name} {value:g} m: it is in m, and {why}; {value:g} mm would be "
                    f"{value / 1000:g}",
                    UnitWarning,
                )
        if self.step_time < 0:
            raise ValueError(f"step_time must be >= 0 s, got {self.step_time!r}")
        if self.bump_length <= 0:
            raise ValueError(f"bump_length must be > 0 m, got {self.bump_length!r}")

    def updated(self, **changes: Any) -> TrackOptions:
        """A copy with some settings changed; unknown names raise ValueError."""
        valid = [f.name for f in fields(self)]
        unknown = sorted(set(changes) - set(valid))
        if unknown:
            raise ValueError(f"unknown track option(s) {unknown}; valid options: {valid}")
        return replace(self, **changes)


# Episodes of a scenario, at most, in an evaluation, a tuning trial or validation: each
# runs in one batch with its whole history kept (evaluate.py with 1000, the passive
# bogie alone: 9 s and 0.66 GB at its peak, 2026-12-18).
MAX_EPISODES = 1000


def is_profile(track: str | Path) -> bool:
    """Whether ``track`` names a profile CSV (``.csv`` in any case), not a track kind.

    Examples
    --------
    >>> from rail_env.scenarios import is_profile
    >>> is_profile("line.CSV"), is_profile("random")
    (True, False)
    """
    return str(track).lower().endswith(".csv")


def check_track_kind(kind: str | Path) -> str:
    """Return a valid track kind or an existing CSV path; raise ValueError otherwise."""
    kind = str(kind)
    if kind in TRACK_KINDS:
        return kind
    if is_profile(kind):
        if not Path(kind).is_file():
            where = "" if Path(kind).is_absolute() else f" in the current folder, {Path.cwd()}"
            raise ValueError(f"track profile file {kind!r} does not exist{where}")
        return kind
    # a spectrum given for the track: the random track of that spectrum, most likely
    spectrum = loose_match(kind, SPECTRA)
    hint = (
        f" ({kind!r} is a spectrum: a random track of it is track='random', spectrum={spectrum!r})"
        if spectrum
        else near_choice(kind, TRACK_KINDS)
    )
    raise ValueError(
        f"unknown track {kind!r}; valid tracks: {list(TRACK_KINDS)} or the path of a "
        f"profile CSV (columns distance,level in m){hint}"
    )


def check_track_size(kind: str, options: TrackOptions, duration: float) -> None:
    """Raise ValueError if an episode of ``duration`` s on ``kind`` tracks could need a
    random track too long to synthesise, so a run fails at its start, not at the first
    reset that draws one (a `mixed` track does a third of the time)."""
    if kind == "random":
        RandomTrack.check_size(options.spectrum, options.speed, duration)
    elif kind == "mixed":
        for spectrum in MIXED_SPECTRA:
            RandomTrack.check_size(spectrum, MIXED_SPEED[1], duration)


def _set_away_from_defaults(options: TrackOptions, names: Iterable[str]) -> list[str]:
    """``"name=value"`` of each of ``names`` that ``options`` sets away from its default."""
    default = TrackOptions()
    return [
        f"{name}={getattr(options, name)!r}"
        for name in names
        if getattr(options, name) != getattr(default, name)
    ]


def warn_if_mixed_overrides(options: TrackOptions) -> None:
    """Warn of track options set away from their defaults that a ``mixed`` track's draw
    replaces (all but ``profile_start``): given to run every episode on them, most likely,
    they apply only to the tracks a reset asks for."""
    drawn = (f.name for f in fields(TrackOptions) if f.name != "profile_start")
    given = _set_away_from_defaults(options, drawn)
    if given:
        warn_user(
            f"{', '.join(given)} with track='mixed' (the env's default): a mixed track draws each "
            "episode's step, bump or random track with its own amplitude, spectrum and "
            "speed, so these apply only to a track a reset asks for "
            "(reset(options={'track': 'random'})); give track='random', 'step' or 'bump' "
            "for every episode on them"
        )


# The options only one kind of track reads (spectrum and speed also set the LQG's and
# MPC's track model, whatever the track).
SHAPING_OPTIONS = {
    "step": ("step_amplitude", "step_time"),
    "bump": ("bump_height", "bump_length"),
}


def warn_if_unused_options(kind: str, options: TrackOptions) -> None:
    """Warn of a step's or a bump's options set away from their defaults in an env whose
    ``kind`` of track is another (not ``mixed``, which :func:`warn_if_mixed_overrides`
    covers): only a reset asking for that kind of track reads them.

    Examples
    --------
    >>> import warnings
    >>> from rail_env.scenarios import TrackOptions, warn_if_unused_options
    >>> with warnings.catch_warnings(record=True) as caught:
    ...     warnings.simplefilter("always")
    ...     warn_if_unused_options("random", TrackOptions(bump_height=0.02))
    >>> print(caught[0].message)  # doctest: +ELLIPSIS
    bump_height=0.02 with track='random': it shapes the bump tracks, and only a reset ...
    """
    if kind == "mixed":
        return
    for shaped, names in SHAPING_OPTIONS.items():
        given = _set_away_from_defaults(options, names) if kind != shaped else []
        if given:
            they_shape, them = ("they shape", "them") if len(given) > 1 else ("it shapes", "it")
            warn_user(
                f"{', '.join(given)} with track={kind!r}: {they_shape} the {shaped} tracks, "
                f"and only a reset asking for one uses {them} "
                f"(reset(options={{'track': {shaped!r}}}))"
            )


def warn_if_unused_reset_options(kind: str, asked: Mapping[str, Any]) -> None:
    """Warn of the track options a reset asked for (``reset(options=...)``) that its
    ``kind`` of track does not read: a step's or bump's on another track,
    ``profile_start`` on a track that is not a profile, ``spectrum`` off a random track
    and ``speed`` with a step. A ``mixed`` track's draw replaces them all
    (:func:`warn_if_mixed_overrides` says so).

    Examples
    --------
    >>> import warnings
    >>> from rail_env.scenarios import warn_if_unused_reset_options
    >>> with warnings.catch_warnings(record=True) as caught:
    ...     warnings.simplefilter("always")
    ...     warn_if_unused_reset_options("random", {"bump_height": 0.02, "speed": 30.0})
    >>> print(caught[0].message)  # doctest: +ELLIPSIS
    reset option bump_height=0.02 (of bump tracks) with track='random': this reset's ...
    """
    if kind == "mixed":
        return
    unused = {
        name: shaped
        for shaped, names in SHAPING_OPTIONS.items()
        if kind != shaped
        for name in names
        if name in asked
    }
    if "profile_start" in asked and not is_profile(kind):
        unused["profile_start"] = "measured profile (track='section.csv')"
    if "spectrum" in asked and kind != "random":  # LQG's model is the env's, not a reset's
        unused["spectrum"] = "random"
    if "speed" in asked and kind == "step":  # a step is in time
        unused["speed"] = "random, bump and measured profile"
    if unused:
        given = ", ".join(f"{k}={asked[k]!r} (of {shaped} tracks)" for k, shaped in unused.items())
        option, them = ("options", "them") if len(unused) > 1 else ("option", "it")
        warn_user(
            f"reset {option} {given} with track={kind!r}: this reset's track does not use {them}"
        )


def make_track(
    kind: str,
    options: TrackOptions,
    rng: np.random.Generator,
    duration: float,
    ahead_seconds: float = 0.0,
    ahead_metres: float = 0.0,
    run_seconds: float | None = None,
) -> tuple[Track, dict[str, object]]:
    """Build the track of one episode; returns the track and a description of it.

    ``duration`` s are built; a preview reads ``ahead_seconds`` (at the episode's speed)
    plus ``ahead_metres`` further, so a random track covers that too. Step and bump
    tracks are defined everywhere; a measured profile holds its last level. A step or
    bump the user chose that comes after the episode's end, ``run_seconds`` (default
    ``duration``: an env builds a step more than its whole control steps run), warns.

    Examples
    --------
    >>> import numpy as np
    >>> from rail_env.scenarios import TrackOptions, make_track
    >>> track, description = make_track("step", TrackOptions(), np.random.default_rng(0), 10.0)
    >>> description
    {'kind': 'step', 'amplitude': 0.01, 'step_time': 0.5}
    >>> track.level([0.4, 0.6]).tolist()
    [0.0, 0.01]
    >>> make_track("random", TrackOptions(), np.random.default_rng(0), 10.0)[1]
    {'kind': 'random', 'spectrum': 'fra4', 'speed': 30.0}
    """
    kind = check_track_kind(kind)
    asked = kind != "mixed"  # a track the user chose, not one drawn for them
    end = duration if run_seconds is None else run_seconds
    if kind == "mixed":
        kind = ("step", "bump", "random")[rng.choice(3, p=MIXED_PROBABILITIES)]
        sign = 1.0 if rng.random() < 0.5 else -1.0
        speed = float(rng.uniform(*MIXED_SPEED))
        if kind == "step":
            options = replace(
                options,
                step_amplitude=sign * float(rng.uniform(*MIXED_STEP_AMPLITUDE)),
                step_time=float(rng.uniform(0.05, 0.4) * duration),
            )
        elif kind == "bump":
            options = replace(
                options,
                bump_height=sign * float(rng.uniform(*MIXED_BUMP_HEIGHT)),
                bump_length=float(rng.uniform(*MIXED_BUMP_LENGTH)),
                speed=speed,
            )
        else:
            spectrum = MIXED_SPECTRA[rng.integers(len(MIXED_SPECTRA))]
            options = replace(options, spectrum=spectrum, speed=speed)
    track: Track
    if kind == "step":
        track = StepTrack(options.step_amplitude, options.step_time)
        info = {"kind": "step", "amplitude": options.step_amplitude, "step_time": options.step_time}
        if asked and options.step_time >= end:  # step_time=500 meant as ms, say
            warn_user(
                f"the step at step_time={options.step_time:g} s comes after the episode's "
                f"end ({end:.3g} s): the episode runs on a level track (step_time is in s)",
                UnitWarning,
            )
    elif kind == "bump":
        # Start the bump after 0.5 s of level track.
        track = BumpTrack(
            options.bump_height, options.bump_length, options.speed, 0.5 * options.speed
        )
        ends = 0.5 + options.bump_length / options.speed
        if asked and ends > end:
            warn_user(
                f"the bump of {options.bump_length:g} m at {options.speed:g} m/s ends at "
                f"{ends:.3g} s, after the episode's end ({end:.3g} s): the episode runs on "
                "part of it"
            )
        info = {
            "kind": "bump",
            "height": options.bump_height,
            "length": options.bump_length,
            "speed": options.speed,
        }
    elif kind == "random":
        ahead = ahead_seconds * options.speed + ahead_metres
        track = RandomTrack(options.spectrum, options.speed, duration, rng, ahead=ahead)
        info = {"kind": "random", "spectrum": options.spectrum, "speed": options.speed}
    else:
        track = ProfileTrack.from_csv(kind, options.speed, keep_gradient=False)
        info = {"kind": "profile", "path": kind, "speed": options.speed}
    return track, info


__all__ = [
    "EVAL_SEED_BASE",
    "SPECTRA",
    "TRACK_KINDS",
    "TrackOptions",
    "check_track_kind",
    "eval_seeds",
    "is_profile",
    "make_track",
    "train_seeds",
]


# Track seeds: training (and tuning) draws from [0, EVAL_SEED_BASE); evaluation uses seeds
# from EVAL_SEED_BASE up, so no evaluation track was ever seen in training.
EVAL_SEED_BASE = 1_000_000


def eval_seeds(n: int, offset: int = 0) -> list[int]:
    """``n`` held-out evaluation seeds (never used for training or tuning).

    Examples
    --------
    >>> from rail_env.scenarios import eval_seeds, train_seeds
    >>> eval_seeds(3), eval_seeds(2, offset=10)
    ([1000000, 1000001, 1000002], [1000010, 1000011])
    >>> max(train_seeds(16)) < min(eval_seeds(1))
    True
    """
    if offset < 0:
        raise ValueError(f"evaluation seed offsets must be >= 0 (held-out seeds), got {offset}")
    return [EVAL_SEED_BASE + offset + i for i in range(n)]


def train_seeds(n: int, offset: int = 0) -> list[int]:
    """``n`` training seeds starting at ``offset``; raises if they would reach the held-out ones."""
    if offset < 0 or offset + n > EVAL_SEED_BASE:
        raise ValueError(f"training seeds must lie in [0, {EVAL_SEED_BASE}), got offset {offset}")
    return [offset + i for i in range(n)]
