"""Compare controllers on the same held-out tracks: metrics, tables, figures, report.

Used by ``evaluate.py``. Every controller runs the same scenarios with the same seeds,
so it sees the same track realisations (checked by :func:`evaluate`), and every metric
is computed by :mod:`rail_env.comfort` / :mod:`rail_env.metrics` from the recorded infos.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import os
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agents.base import loops
from agents.provenance import code_version, describe
from agents.rollout import Episodes, check_spaces, run_episodes
from rail_env.comfort import (
    CREST_FACTOR_LIMIT,
    MTVV_RATIO_LIMIT,
    VDV_RATIO_LIMIT,
    WEIGHTING_NAMES,
    beyond_basic_method,
    sperling_scale,
    weighting_response,
)
from rail_env.envs.core import BogieBatch, EnvConfig, env_weighting
from rail_env.files import atomic_path, folder_locked, interrupts_deferred, write_text_atomic
from rail_env.metrics import mean_ci95, ratio_ci95, settling_time, transmissibility
from rail_env.model import QuarterBogieModel
from rail_env.scenarios import MAX_EPISODES, eval_seeds
from rail_env.track_spectrum import nearest_in_words
from rail_env.tracks import ProfileTrack, wavelength_band

# Random tracks of the evaluation: (spectrum, speed m/s), cycled over the episodes.
RANDOM_CASES: tuple[tuple[str, float], ...] = (
    ("fra4", 30.0),
    ("fra5", 40.0),
    ("german-low", 25.0),
    ("fra3", 20.0),
)
# Bumps: (height m, length m, speed m/s), cycled over the episodes.
BUMP_CASES: tuple[tuple[float, float, float], ...] = (
    (0.01, 2.0, 20.0),
    (-0.01, 5.0, 30.0),
    (0.02, 10.0, 40.0),
    (-0.015, 3.0, 25.0),
)
METRICS = (
    "weighted_rms_accel",
    "sperling_wz",
    "n_mv_vertical",
    "vdv",
    "mtvv",
    "crest_factor",
    "peak_accel",
    "settling_time",
    "max_secondary_stroke",
    "max_primary_stroke",
    "stop_contact_time",
    "max_wheel_load_change",
    "max_wheel_unloading",
    "rms_force",
    "max_force",
    "actuator_power",
    "net_actuator_power",
    "return",
)
# The units of the values themselves (metrics.json, metrics.csv)
SI_UNITS = {
    "weighted_rms_accel": "m/s²",
    "sperling_wz": "",
    "n_mv_vertical": "",
    "vdv": "m/s^1.75",
    "mtvv": "m/s²",
    "crest_factor": "",
    "peak_accel": "m/s²",
    "settling_time": "s",
    "max_secondary_stroke": "m",
    "max_primary_stroke": "m",
    "stop_contact_time": "s",
    "max_wheel_load_change": "fraction of static",
    "max_wheel_unloading": "fraction of static",
    "rms_force": "N",
    "max_force": "N",
    "actuator_power": "W",
    "net_actuator_power": "W",
    "return": "",
}
# What the report shows in another unit: that unit, and its factor on the value
SHOWN_IN = {
    "max_secondary_stroke": ("mm", 1e3),
    "max_primary_stroke": ("mm", 1e3),
    "max_wheel_load_change": ("% of static", 100.0),
    "max_wheel_unloading": ("% of static", 100.0),
    "rms_force": ("kN", 1e-3),
    "max_force": ("kN", 1e-3),
}
UNITS = SI_UNITS | {metric: unit for metric, (unit, _) in SHOWN_IN.items()}  # the report's
SCALE = {metric: factor for metric, (_, factor) in SHOWN_IN.items()}


PSD_TOP_FREQUENCY = 100.0  # Hz: the coach's PSD figure ends at Wk's band edge

# How the comfort figures are taken, under the summary of every report.
MEASURES_NOTE = (
    "How the comfort figures are taken: a_w (weighted_rms_accel), VDV, MTVV and the crest "
    "factor from the env's streaming weighting filter ({weighting}), run at the RK4 "
    "sub-step rate; sperling_wz and n_mv_vertical (EN 12299's "
    "mean comfort, its vertical term 6 a_zP95 of the worst 5-min zone, Wb; only for runs "
    "of 5 min or more) from the coach acceleration solved 10 times a control step "
    "(every 1 ms at 10 ms) between the control "
    "instants, the held commands' steps band-limited, as an accelerometer behind an ideal "
    "anti-aliasing filter would record it (the hydraulic servo's runs and those with "
    "bump-stop contact: the record at the control instants); peak_accel from the same "
    "solution. actuator_power is the mean power the actuators draw from their supply: "
    "for an ideal or lag actuator the mechanical power it puts into the bogie, its "
    "force times its stroke's rate, counted where positive (none recovered); for the "
    "hydraulic servo the supply pressure times its valve's flow. net_actuator_power is "
    "the net mechanical power they put into the bogie, the work they absorb counted "
    "against it (below zero they take more out of the bogie than they put in, as a "
    "damper does)."
)

# The longest profile run, s: an hour, 108 km at 30 m/s. Its whole history is kept, per
# controller: a run of 10,000 s (a million 10-ms steps) took 92 s and 0.46 GB (passive),
# before the 1-ms comfort record of 2026-12-23 added to both.
MAX_PROFILE_SECONDS = 3600.0


@dataclass
class Scenario:
    name: str
    seeds: list[int]
    options: list[dict[str, Any]]
    description: str
    env_overrides: dict[str, Any] = field(default_factory=dict)  # env kwargs it changes
    profile: ProfileTrack | None = None  # the measured track of a profile run


def profile_scenarios(
    profiles: Sequence[tuple[str | Path, float]], seed_offset: int = 0
) -> list[Scenario]:
    """One scenario per measured profile and speed: one episode over the whole profile.

    Parameters
    ----------
    profiles
        ``(CSV path, speed m/s)`` pairs; the CSV as :meth:`ProfileTrack.from_csv` reads it.
    seed_offset
        Offset into the held-out seeds (a profile is deterministic; the seed only fixes
        the env's other draws).

    Raises
    ------
    ValueError
        For a malformed file (naming its line), a speed that is not > 0, or a run
        longer than :data:`MAX_PROFILE_SECONDS`.
    """
    out: list[Scenario] = []
    for k, (path, speed) in enumerate(profiles):
        track = ProfileTrack.from_csv(path, speed)
        if track.duration > MAX_PROFILE_SECONDS:
            least = math.ceil(track.length / MAX_PROFILE_SECONDS * 1e3) / 1e3
            raise ValueError(
                f"{path} at {speed:g} m/s is a run of {track.duration:,.0f} s, more than the "
                f"{MAX_PROFILE_SECONDS:,.0f} s allowed (each controller's whole run is kept "
                f"in memory); give a higher --profile-speed (at least {least:g} m/s) or "
                "split the section"
            )
        name = f"profile:{Path(path).stem}@{speed:g}"
        if any(sc.name == name for sc in out):
            raise ValueError(
                f"two profile runs would be named {name!r} ({path} at {speed:g} m/s): give "
                "each speed once and the files different names"
            )
        out.append(
            Scenario(
                name,
                eval_seeds(1, seed_offset + 3000 + k),
                # from its first sample, whatever start the run's env gives profiles
                [{"track": str(path), "speed": float(speed), "profile_start": 0.0}],
                f"measured profile {path}: {track.length:.0f} m from chainage "
                f"{track.distance[0]:g} m at {speed:g} m/s, {track.duration:.1f} s (1 episode); "
                + nearest_in_words(track.distance, track.levels),
                {"episode_seconds": track.duration},
                track,
            )
        )
    return out


def scenarios(
    episodes: int,
    seed_offset: int,
    step_amplitude: float,
    profiles: Sequence[tuple[str | Path, float]] = (),
    random_cases: Sequence[tuple[str, float]] = RANDOM_CASES,
) -> list[Scenario]:
    """The evaluation scenarios, on held-out seeds; then any measured ``profiles``.
    The random tracks cycle through ``random_cases``, ``(spectrum, speed m/s)``."""
    if not random_cases:
        raise ValueError("random_cases is empty: give at least one (spectrum, speed m/s)")
    step_options = {"track": "step", "step_amplitude": step_amplitude, "step_time": 0.5}
    bumps = [BUMP_CASES[i % len(BUMP_CASES)] for i in range(episodes)]
    return [
        Scenario(
            "step",
            eval_seeds(1, seed_offset),
            [step_options],
            f"track step of {1e3 * step_amplitude:g} mm at t = 0.5 s (deterministic: 1 episode)",
        ),
        Scenario(
            "bump",
            eval_seeds(episodes, seed_offset + 1000),
            [
                {"track": "bump", "bump_height": h, "bump_length": length, "speed": v}
                for h, length, v in bumps
            ],
            "raised-cosine bumps/dips (height mm, length m, speed m/s): "
            + ", ".join(
                f"({1e3 * h:+g}, {length:g}, {v:g})" for h, length, v in BUMP_CASES[:episodes]
            ),
        ),
        Scenario(
            "random",
            eval_seeds(episodes, seed_offset + 2000),
            random_options(episodes, random_cases),
            "random irregularity (spectrum @ speed): "
            + ", ".join(f"{s} @ {v:g} m/s" for s, v in random_cases[:episodes])
            + "; held-out seeds",
        ),
        *profile_scenarios(profiles, seed_offset),
    ]


def random_options(
    episodes: int, cases: Sequence[tuple[str, float]] = RANDOM_CASES
) -> list[dict[str, Any]]:
    """The reset options of ``episodes`` random tracks, cycling through ``cases``,
    ``(spectrum, speed m/s)``.

    Examples
    --------
    >>> from agents.evaluation import random_options
    >>> [o["speed"] for o in random_options(3, [("fra4", 30.0), ("fra6", 50.0)])]
    [30.0, 50.0, 30.0]
    """
    chosen = [cases[i % len(cases)] for i in range(episodes)]
    return [{"track": "random", "spectrum": s, "speed": v} for s, v in chosen]


def check_random_case(spectrum: str, speed: float, env_kwargs: Mapping[str, Any]) -> None:
    """ValueError, naming the valid spectra or the limit, if an env of ``env_kwargs``
    cannot run random tracks of ``spectrum`` at ``speed`` m/s."""
    overrides = {"track": "random", "spectrum": spectrum, "speed": speed}
    EnvConfig.from_kwargs(**{**env_kwargs, **overrides})


def parse_random_case(text: str) -> tuple[str, float]:
    """``"fra6@50"`` as ``("fra6", 50.0)``: a spectrum of :data:`rail_env.tracks.SPECTRA`
    at a speed in m/s; ValueError saying what is valid.

    Examples
    --------
    >>> from agents.evaluation import parse_random_case
    >>> parse_random_case("german-low@ 41.7")
    ('german-low', 41.7)
    >>> parse_random_case("fra4@30 m/s")
    ('fra4', 30.0)
    """
    spectrum, at, speed_text = str(text).partition("@")
    spectrum = spectrum.strip().lower()
    number = speed_text.strip().lower().replace(" ", "")
    unit = next((u for u in ("km/h", "kph", "m/s") if number.endswith(u)), "")
    try:
        speed = float(number.removesuffix(unit))
    except ValueError:
        speed = math.nan
    if unit in ("km/h", "kph") and math.isfinite(speed) and speed > 0:  # m/s is the unit
        raise ValueError(
            f"a random track's speed is in m/s, got {text!r}: {speed:g} km/h is "
            f"{spectrum}@{speed / 3.6:.4g}"
        )
    if not at or not math.isfinite(speed) or speed <= 0:
        raise ValueError(
            f"a random track is SPECTRUM@SPEED, the speed in m/s and > 0 (fra6@50), got {text!r}"
        )
    check_random_case(spectrum, speed, {})
    return spectrum, speed


def episode_metrics(ep: Episodes, scenario: str, step_amplitude: float) -> dict[str, NDArray]:
    """Each metric for each episode of a batch."""
    force = ep.force
    out: dict[str, NDArray] = {
        "weighted_rms_accel": ep.weighted_rms_accel(),
        "sperling_wz": ep.sperling(),
        "n_mv_vertical": ep.n_mv_vertical(),  # EN 12299; runs of 5 min or more
        "vdv": ep.vdv(),
        "mtvv": ep.mtvv(),
        "crest_factor": ep.crest_factor(),
        "peak_accel": ep.peak_accel(),
        "max_secondary_stroke": ep.max_strokes()[:, 0],
        "max_primary_stroke": ep.max_strokes()[:, 1],
        "stop_contact_time": ep.stop_contact_time(),
        "max_wheel_load_change": ep.max_wheel_load_change(),
        "max_wheel_unloading": ep.max_wheel_unloading(),
        "rms_force": np.sqrt(np.mean(force**2, axis=(0, 2))),
        "max_force": np.abs(force).max(axis=(0, 2)),
        "actuator_power": ep.actuator_power(),
        "net_actuator_power": ep.net_actuator_power(),
        "return": ep.returns,
    }
    if scenario == "step":
        out["settling_time"] = np.array(
            [
                settling_time(ep.time[:, i], ep.state[:, i, 0], step_amplitude, 0.02, start=0.5)
                for i in range(ep.n)
            ]
        )
    else:
        out["settling_time"] = np.full(ep.n, math.nan)
    return out


# Paired comparisons of the report and metrics.json: (name, reference, metric, as a
# reduction 1 - ratio?). The return's ratio is that of the costs (both negative).
COMPARISONS = (
    ("a_w_vs_passive", "passive", "weighted_rms_accel", True),
    ("a_w_vs_pid", "pid", "weighted_rms_accel", True),
    # ISO 2631-1's worst 1-s window: on evaluate.py's tracks PPO's gain there is smaller
    ("mtvv_vs_pid", "pid", "mtvv", True),
    ("cost_over_lqg", "lqg", "return", False),
)
# The report's heading of each comparison's column.
COMPARISON_HEADINGS = {
    "a_w_vs_passive": "a_w vs passive",
    "a_w_vs_pid": "a_w vs PID",
    "mtvv_vs_pid": "MTVV vs PID",
    "cost_over_lqg": "cost / LQG",
}


@dataclass
class Evaluation:
    """Results: ``episodes[controller][scenario]`` and ``metrics[controller][scenario][metric]``."""

    placement: str
    scenarios: list[Scenario]
    episodes: dict[str, dict[str, Episodes]] = field(default_factory=dict)
    metrics: dict[str, dict[str, dict[str, NDArray]]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    env_kwargs: dict[str, dict[str, Any]] = field(default_factory=dict)  # per controller
    seed_offset: int = 0
    episodes_per_scenario: int = 0
    # where a policy came from, when not the defaults: a PPO model, a --gains-dir file
    sources: dict[str, str] = field(default_factory=dict)

    def paired_ratio(
        self, controller: str, reference: str, scenario: str, metric: str
    ) -> tuple[float, float, int]:
        """``controller``'s mean ``metric`` over ``reference``'s on the same episodes of
        ``scenario``, with its paired 95 % interval (:func:`rail_env.metrics.ratio_ci95`);
        NaN if either did not run. For the return, the ratio of the costs (minus it)."""
        runs = self.metrics.get(controller, {}).get(scenario)
        refs = self.metrics.get(reference, {}).get(scenario)
        if runs is None or refs is None:
            return math.nan, math.nan, 0
        return ratio_ci95(runs[metric], refs[metric])

    def comparisons(self) -> dict[str, dict[str, dict[str, list[float] | None]]]:
        """Per scenario and controller: a_w's reduction against the passive bogie and the
        PID, MTVV's against the PID, and the episode cost over LQG's, each ``[value,
        ci95]`` (paired)."""
        out: dict[str, dict[str, dict[str, list[float] | None]]] = {}
        for sc in self.scenarios:
            out[sc.name] = {}
            for name in self.metrics:
                entry: dict[str, list[float] | None] = {}
                for key, ref, metric, reduction in COMPARISONS:
                    ratio, half, _ = self.paired_ratio(name, ref, sc.name, metric)
                    value = 1.0 - ratio if reduction else ratio
                    ok = math.isfinite(value)
                    entry[key] = [value, half] if ok else None
                out[sc.name][name] = entry
        return out

    def rows(self) -> list[dict[str, Any]]:
        """Long form: one row per controller, scenario and metric."""
        rows = []
        for controller, by_scenario in self.metrics.items():
            for scenario, metrics in by_scenario.items():
                for metric in METRICS:
                    mean, ci, n = mean_ci95(metrics[metric])
                    rows.append(
                        {
                            "controller": controller,
                            "scenario": scenario,
                            "metric": metric,
                            "mean": mean,
                            "ci95": ci,
                            "n": n,
                        }
                    )
        return rows


def evaluate(
    policies: dict[str, tuple[Any, dict[str, Any]]],
    placement: str,
    episodes: int = 8,
    seed_offset: int = 0,
    step_amplitude: float = 0.01,
    progress: bool = True,
    profiles: Sequence[tuple[str | Path, float]] = (),
    random_cases: Sequence[tuple[str, float]] = RANDOM_CASES,
) -> Evaluation:
    """Run every ``(policy, env_kwargs)`` on every scenario; same seeds for all.

    ``profiles`` adds measured tracks, ``(CSV path, speed m/s)``: see
    :func:`profile_scenarios`. The random tracks cycle through ``random_cases``,
    ``(spectrum, speed m/s)`` (default :data:`RANDOM_CASES`).

    Examples
    --------
    The tuned PID against the passive bogie, one held-out track of each kind; on the
    random one the PID cuts the weighted coach acceleration by 72 %:

    >>> import gymnasium as gym
    >>> import rail_env
    >>> from agents import make_controller
    >>> from agents.evaluation import evaluate
    >>> kw = {"placement": "secondary"}
    >>> policies = {
    ...     name: (make_controller(name, gym.make("QuarterBogie-v0", **kw)), kw)
    ...     for name in ("passive", "pid")
    ... }
    >>> result = evaluate(policies, "secondary", episodes=1, progress=False)
    >>> [scenario.name for scenario in result.scenarios]
    ['step', 'bump', 'random']
    >>> ratio, _, n = result.paired_ratio("pid", "passive", "random", "weighted_rms_accel")
    >>> round(1.0 - ratio, 2), n
    (0.72, 1)
    """
    from tqdm import tqdm

    if not policies:
        raise ValueError("no policies to evaluate: give {name: (policy, env_kwargs)}")
    if not (isinstance(episodes, (int, np.integer)) and 1 <= episodes <= MAX_EPISODES):
        raise ValueError(
            f"episodes must be an integer in [1, {MAX_EPISODES}] (per random and bump "
            f"scenario), got {episodes!r}"
        )
    # A bad setting or a policy for another env fails now, not after hours of runs.
    for name, entry in policies.items():
        if not (isinstance(entry, tuple) and len(entry) == 2 and isinstance(entry[1], Mapping)):
            raise ValueError(
                f"policies[{name!r}] must be a pair (policy, env_kwargs: a dict of "
                f"QuarterBogie-v0 arguments), got {entry!r}"
            )
        policy, env_kwargs = entry
        if not callable(getattr(policy, "predict", None)):
            raise ValueError(
                f"policies[{name!r}]: {type(policy).__name__} has no predict(obs, ...), the "
                "method of SB3's policies that every controller here has"
            )
        config = EnvConfig.from_kwargs(**env_kwargs)
        if config.placement != placement:
            raise ValueError(
                f"policy {name!r} runs on placement={config.placement!r} (its env kwargs), "
                f"but the evaluation is of placement={placement!r}"
            )
        check_env = getattr(policy, "check_env", None)
        if callable(check_env):
            check_env(BogieBatch(config, 1))
        else:
            check_spaces(policy, BogieBatch(config, 1))
    result = Evaluation(
        placement,
        scenarios(episodes, seed_offset, step_amplitude, profiles, random_cases),
        env_kwargs={name: dict(kw) for name, (_, kw) in policies.items()},
        seed_offset=seed_offset,
        episodes_per_scenario=episodes,
    )
    for _, env_kwargs in policies.values():
        for sc in result.scenarios:
            EnvConfig.from_kwargs(**{**env_kwargs, **sc.env_overrides})
        for spectrum, speed in dict.fromkeys(random_cases):  # a track each env can run
            check_random_case(spectrum, speed, env_kwargs)
    total = len(policies) * sum(len(s.seeds) for s in result.scenarios)
    bar = tqdm(total=total, unit="episode", disable=not progress, desc="evaluating")
    for name, (policy, env_kwargs) in policies.items():
        result.episodes[name], result.metrics[name] = {}, {}
        for sc in result.scenarios:
            options = sc.options if len(sc.options) == len(sc.seeds) else sc.options * len(sc.seeds)
            ep = run_episodes(policy, {**env_kwargs, **sc.env_overrides}, sc.seeds, options)
            result.episodes[name][sc.name] = ep
            result.metrics[name][sc.name] = episode_metrics(ep, sc.name, step_amplitude)
            bar.update(len(sc.seeds))
    bar.close()
    first = next(iter(result.episodes.values()))
    for name, by_scenario in result.episodes.items():
        for sc in result.scenarios:
            if not np.array_equal(by_scenario[sc.name].track, first[sc.name].track):
                raise RuntimeError(f"{name} saw other {sc.name} tracks than the first controller")
    return result


# -- output -----------------------------------------------------------------------
def write_outputs(
    result: Evaluation, out: Path, histories: bool = False, figures: bool = True
) -> list[Path]:
    """metrics.json, metrics.csv, report.md and, with ``figures``, the figures in
    ``out``; with ``histories``, each episode's time histories too
    (:func:`write_histories`).

    They are made in a hidden folder inside ``out``, then moved into it together with
    Ctrl-C held off and the folder locked, so an interruption, or another evaluation
    finishing into the same folder, leaves the earlier evaluation's files or this one's,
    never a mix of the two. Files the earlier evaluation wrote that this one
    does not (a profile's figure, say) are removed with them; nothing else is.
    """
    out.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(dir=out, prefix=".writing-"))
    try:
        names = [path.name for path in _write_files(result, staging, histories, figures)]
        # Another evaluation finishing into this folder waits, so its files and these
        # do not interleave: the folder holds one whole evaluation, the last to move in.
        with folder_locked(out), interrupts_deferred():
            earlier = _written_before(out)
            check_folders_free(out, names, earlier)
            for name in names:
                if (out / name).is_dir():  # the last histories/: out of the way, removed below
                    os.replace(out / name, staging / f".earlier-{name}")
                os.replace(staging / name, out / name)
            for name in sorted(earlier - set(names)):  # the last evaluation's, not this one's
                if (out / name).is_dir():
                    shutil.rmtree(out / name)
                else:
                    (out / name).unlink(missing_ok=True)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return [out / name for name in names]


def _what_was_evaluated(result: Evaluation) -> dict[str, Any]:
    """The part of metrics.json's ``meta`` that makes two evaluations the same one."""
    return {
        "placement": result.placement,
        "scenarios": {s.name: s.description for s in result.scenarios},
        "seed_offset": result.seed_offset,  # into the held-out seeds (eval_seeds)
        "episodes_per_scenario": result.episodes_per_scenario,
        "env": result.env_kwargs,  # each controller's QuarterBogie-v0 arguments
        "sources": result.sources,
    }


def differences_from(out: Path, result: Evaluation) -> list[str] | None:
    """What differs between ``result`` and the evaluation whose files ``out`` holds (its
    metrics.json's ``meta``): [] for the same evaluation, None for none there. An
    unreadable metrics.json is ``["metrics.json"]``: not known to be the same."""
    path = out / "metrics.json"
    if not path.exists():
        return None
    try:
        earlier = json.loads(path.read_text(encoding="utf-8"))["meta"]
        assert isinstance(earlier, dict)
    except (OSError, ValueError, KeyError, TypeError, AssertionError):
        return ["metrics.json"]
    ours = json.loads(json.dumps(_what_was_evaluated(result), default=_json_value))
    if "sources" not in earlier:  # an evaluation from before 2026-12-23: judged on the rest
        del ours["sources"]
    return sorted(k for k, v in ours.items() if earlier.get(k) != v)


class ForeignFolder(ValueError):
    """A folder an evaluation would replace holds files no evaluation wrote."""


def check_folders_free(out: Path, names: Sequence[str], earlier: set[str] | None = None) -> None:
    """ForeignFolder if a folder among ``names`` (``histories``) is in ``out`` but was not
    written by the evaluation there before (``earlier``, default :func:`_written_before`):
    an evaluation replaces its own folders whole, never one of somebody else's."""
    earlier = _written_before(out) if earlier is None else earlier
    for name in names:
        if (out / name).is_dir() and name not in earlier:
            raise ForeignFolder(
                f"{out / name} is a folder of files no evaluation there wrote; move it away, "
                "or give --out another folder"
            )


def _written_before(out: Path) -> set[str]:
    """The files the last evaluation wrote into ``out``, as its metrics.json lists them
    (none if it lists none, or cannot be read): only those are ever removed."""
    try:
        listed = json.loads((out / "metrics.json").read_text(encoding="utf-8"))["meta"]["files"]
    except (OSError, ValueError, KeyError, TypeError):
        return set()
    if not isinstance(listed, list):
        return set()
    # plain names in this folder only: a damaged or foreign list removes nothing else
    return {
        n for n in listed if isinstance(n, str) and n == Path(n).name and n not in ("", ".", "..")
    }


def write_histories(result: Evaluation, folder: Path) -> Path:
    """Each episode's time histories as CSV files in ``folder`` (made here), for other
    tools; the units are in the headers, SI.

    ``<controller>-<scenario>-<episode>.csv`` holds, at the control instants: the time,
    the track's level, the three masses' absolute displacements, velocities and
    accelerations, both strokes (secondary ``u1 - u2``, primary ``u2 - u3``), the
    actuator force of each suspension with one, its work on the bogie and the energy it
    drew from its supply over the step that ends there (:attr:`~agents.rollout.Episodes.work`,
    :attr:`~agents.rollout.Episodes.drawn`), the weighted coach acceleration (the env's
    weighting) and the reward. ``...-accel.csv`` holds the
    coach acceleration as :meth:`~agents.rollout.Episodes.comfort_record` gives it,
    every 1 ms where the exact solution between the instants is known: ``python -m
    rail_env.comfort`` reads it as it is. Episode ``k`` is the scenario's ``k``-th
    (0-based), as in the metrics.
    """
    folder.mkdir()
    masses = ("coach", "frame", "wheel")
    forces = [f"{loop}_force (N)" for loop in loops(result.placement)]
    works = [f"{loop}_work (J)" for loop in loops(result.placement)]
    draws = [f"{loop}_drawn (J)" for loop in loops(result.placement)]
    for name, by_scenario in result.episodes.items():
        for sc in result.scenarios:
            ep = by_scenario[sc.name]
            stem = _profile_stem(f"{name}-{sc.name}")
            for k in range(ep.n):
                state, accel = ep.state[:, k], ep.accel[:, k]
                columns = {
                    "time (s)": ep.time[:, k],
                    "track (m)": ep.track[:, k],
                    **{f"{m}_displacement (m)": state[:, j] for j, m in enumerate(masses)},
                    **{f"{m}_velocity (m/s)": state[:, 3 + j] for j, m in enumerate(masses)},
                    **{f"{m}_accel (m/s²)": accel[:, j] for j, m in enumerate(masses)},
                    "secondary_stroke (m)": state[:, 0] - state[:, 1],
                    "primary_stroke (m)": state[:, 1] - state[:, 2],
                    **{f: ep.force[:, k, j] for j, f in enumerate(forces)},
                    **{w: ep.step_work()[:, k, j] for j, w in enumerate(works)},
                    **{d: ep.step_drawn()[:, k, j] for j, d in enumerate(draws)},
                    "weighted_coach_accel (m/s²)": ep.weighted_accel[:, k],
                    "reward": ep.reward[:, k],
                }
                _write_columns(folder / f"{stem}-{k}.csv", columns)
                record, fs = ep.comfort_record(k)
                times = np.arange(1, record.size + 1) / fs  # each sample at its instant's end
                _write_columns(
                    folder / f"{stem}-{k}-accel.csv", {"time (s)": times, "accel (m/s²)": record}
                )
    return folder


def _write_columns(path: Path, columns: dict[str, NDArray[np.float64]]) -> None:
    """A CSV of equal-length columns, named by the keys; 10 significant digits."""
    table = np.column_stack(list(columns.values()))
    buffer = io.StringIO()
    np.savetxt(buffer, table, fmt="%.10g", delimiter=",", header=",".join(columns), comments="")
    write_text_atomic(path, buffer.getvalue())


def _write_files(
    result: Evaluation, out: Path, histories: bool = False, figures: bool = True
) -> list[Path]:
    """What :func:`write_outputs` writes, into ``out`` directly."""
    rows = result.rows()
    comparisons = result.comparisons()
    pictures = (
        [
            *plot_step_responses(result, out),
            plot_psd(result, out),
            plot_transmissibility(result, out),
            plot_bars(result, out),
            plot_comfort_power(result, out),
            plot_forces(result, out),
            *plot_profiles(result, out),
        ]
        if figures
        else []
    )
    files = [out / "metrics.json", out / "metrics.csv", out / "report.md", *pictures]
    if histories:
        files.append(write_histories(result, out / "histories"))
    clean = [{**r, "mean": _finite(r["mean"]), "ci95": _finite(r["ci95"])} for r in rows]
    meta = {
        **_what_was_evaluated(result),
        # [value, paired ci95] per scenario and controller, as the report's last columns
        "comparisons": comparisons,
        "units": SI_UNITS,
        "notes": result.notes,
        # mean a_w per line of random tracks of several (the report's table by line)
        "a_w_by_line": {
            sc.name: by_line for sc in result.scenarios if (by_line := a_w_by_line(result, sc))
        },
        "code": code_version(),  # the commit and libraries that made these figures
        "files": [path.name for path in files],  # what the next evaluation here replaces
    }
    text = json.dumps({"meta": meta, "rows": clean}, indent=1, default=_json_value)
    write_text_atomic(out / "metrics.json", text + "\n")
    buffer = io.StringIO()
    writer = csv.DictWriter(
        buffer, fieldnames=["controller", "scenario", "metric", "mean", "ci95", "n"]
    )
    writer.writeheader()
    writer.writerows(rows)
    write_text_atomic(out / "metrics.csv", buffer.getvalue())
    write_text_atomic(out / "report.md", report(result, rows, comparisons, pictures))
    return files


def _finite(x: float) -> float | None:
    return None if not math.isfinite(x) else x


def _json_value(value: Any) -> Any:
    """What json cannot write itself, from env arguments: dataclasses (``params``),
    NumPy values, paths."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return dataclasses.asdict(value)
    if isinstance(value, np.ndarray | np.generic):
        return value.tolist()
    return str(value)


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    _pyplot().close(fig)
    return path


LINE_STYLES = ("-", "--", "-.", ":")


def line_style(k: int) -> dict[str, Any]:
    """The ``k``-th controller's colour (as in the bar chart) and dash, so curves that
    coincide (an untrained policy on the passive bogie's, MPC on LQG's) stay apart."""
    return {"color": f"C{k % 10}", "linestyle": LINE_STYLES[k % len(LINE_STYLES)], "lw": 1}


def plot_step_responses(result: Evaluation, out: Path) -> list[Path]:
    """The paper's Figs. 6-8: displacement, velocity, acceleration of the three masses."""
    plt = _pyplot()
    paths = []
    quantities = (
        ("displacement", "mm", lambda ep: 1e3 * ep.state[:, 0, :3]),
        ("velocity", "mm/s", lambda ep: 1e3 * ep.state[:, 0, 3:6]),
        ("acceleration", "m/s²", lambda ep: ep.accel[:, 0, :]),
    )
    for quantity, unit, get in quantities:
        fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
        for k, (name, by_scenario) in enumerate(result.episodes.items()):
            ep = by_scenario["step"]
            values = get(ep)
            for j, mass in enumerate(("coach", "frame", "wheel")):
                axes[j].plot(ep.time[:, 0], values[:, j], label=name, **line_style(k))
                axes[j].set_ylabel(f"{mass} {quantity}\n({unit})")
        for ax in axes:
            ax.grid(alpha=0.3)
            ax.set_xlim(0.3, 3.0)
        axes[0].legend(ncol=3, fontsize=8)
        axes[-1].set_xlabel("time (s)")
        axes[0].set_title(f"{result.placement}: step response, {quantity}")
        paths.append(_save(fig, out / f"step_{quantity}.png"))
    return paths


def plot_psd(result: Evaluation, out: Path) -> Path:
    from scipy import signal

    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for k, (name, by_scenario) in enumerate(result.episodes.items()):
        ep = by_scenario["random"]
        # the band-limited 1-ms records where every episode has one: at the control
        # instants alone an ideal actuator's held force folds back into the band
        records = [ep.comfort_record(i) for i in range(ep.n)]
        fs = records[0][1]
        if any(rate != fs for _, rate in records):
            records, fs = [(ep.accel[:, i, 0], 1.0 / ep.dt) for i in range(ep.n)], 1.0 / ep.dt
        nperseg = min(round(2.56 * fs), len(records[0][0]))  # 0.39 Hz lines, at any rate
        data = np.stack([record for record, _ in records])
        f, p = signal.welch(data, fs=fs, nperseg=nperseg, axis=-1)
        p = p.mean(axis=0)
        keep = (f > 0) & (f <= PSD_TOP_FREQUENCY)
        w2 = np.abs(weighting_response(f, env_weighting(result.env_kwargs.get(name, {})))) ** 2
        axes[0].loglog(f[keep], p[keep], label=name, **line_style(k))
        axes[1].loglog(f[keep], (w2 * p)[keep], label=name, **line_style(k))
    axes[0].set_title("coach acceleration PSD")
    axes[1].set_title(f"weighted: {weighting_name(result)}")
    for ax in axes:
        ax.set_xlabel("frequency (Hz)")
        ax.grid(alpha=0.3, which="both")
    axes[0].set_ylabel("(m/s²)²/Hz")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{result.placement}: random tracks")
    return _save(fig, out / "accel_psd.png")


def plot_transmissibility(result: Evaluation, out: Path) -> Path:
    """|coach displacement / track level| on the random tracks, estimated from the
    episodes (:func:`rail_env.metrics.transmissibility`), each controller's."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for k, (name, by_scenario) in enumerate(result.episodes.items()):
        ep = by_scenario["random"]
        f, h, _ = transmissibility(ep.track, ep.state[:, :, 0], 1.0 / ep.dt)
        band = (f >= 0.3) & (f <= 20.0)
        ax.loglog(f[band], np.abs(h[band]), label=name, **line_style(k))
    # the reference: the bogie without actuators, from equations (1)-(3)
    kwargs = result.env_kwargs.get("passive", next(iter(result.env_kwargs.values())))
    config = EnvConfig.from_kwargs(**kwargs)
    bogie = QuarterBogieModel(config.params).state_space()["coach_displacement", "track_level"]
    f = np.geomspace(0.3, 20.0, 400)
    exact = np.abs(np.asarray(bogie(2j * np.pi * f))).ravel()
    nominal = "the nominal bogie" if config.randomize_params else "the bogie"
    ax.loglog(f, exact, "k:", lw=1.0, label=f"{nominal} without actuators, exact")
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("|coach displacement / track level|")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    ax.set_title(f"{result.placement}: transmissibility, random tracks (H1, 0.2 Hz bins)")
    return _save(fig, out / "transmissibility.png")


def plot_bars(result: Evaluation, out: Path) -> Path:
    plt = _pyplot()
    names = list(result.metrics)
    metrics = ("weighted_rms_accel", "sperling_wz", "vdv")
    titles = {  # the measures' names, as the report's text gives them
        "weighted_rms_accel": f"a_w, {weighting_name(result)} (m/s²)",
        "sperling_wz": "Sperling's Wz",
        "vdv": "VDV (m/s^1.75)",
    }
    fig, axes = plt.subplots(1, 3, figsize=(12, 4))
    width = 0.8 / max(1, len(names))
    for ax, metric in zip(axes, metrics, strict=True):
        for k, name in enumerate(names):
            stats = [mean_ci95(result.metrics[name][s.name][metric]) for s in result.scenarios]
            x = np.arange(len(result.scenarios)) + k * width
            ax.bar(
                x,
                [s[0] for s in stats],
                width,
                yerr=[s[1] for s in stats],
                label=name,
                capsize=3,
                color=line_style(k)["color"],  # as in the line figures
            )
        ax.set_xticks(np.arange(len(result.scenarios)) + 0.4 - width / 2)
        labels = [s.name.removeprefix("profile:") for s in result.scenarios]
        tilt = len(labels) > 3  # the profiles' names would overlap
        ax.set_xticklabels(labels, rotation=25 if tilt else 0, ha="right" if tilt else "center")
        ax.set_title(titles[metric])
        ax.grid(alpha=0.3, axis="y")
        ax.set_ylim(bottom=0.0)  # no measure is < 0; a few episodes' interval may reach below
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{result.placement}: comfort, mean and 95 % interval")
    return _save(fig, out / "comfort_bars.png")


def plot_forces(result: Evaluation, out: Path) -> Path:
    plt = _pyplot()
    fig, axes = plt.subplots(2, 1, figsize=(8, 6))
    for k, (name, by_scenario) in enumerate(result.episodes.items()):
        for ax, scenario in zip(axes, ("step", "random"), strict=True):
            ep = by_scenario[scenario]
            for j in range(ep.force.shape[2]):  # a controller's actuators in its colour
                ax.plot(
                    ep.time[:, 0],
                    1e-3 * ep.force[:, 0, j],
                    "-" if j == 0 else "--",
                    color=line_style(k)["color"],
                    lw=1,
                    label=name if j == 0 else None,
                )
    dashed = " (dashed: primary actuator)" if result.placement == "both" else ""
    axes[0].set_title(f"actuator force, step{dashed}")
    axes[1].set_title("actuator force, first random track")
    for ax in axes:
        ax.set_ylabel("kN")
        ax.grid(alpha=0.3)
    axes[1].set_xlabel("time (s)")
    axes[0].legend(fontsize=8, ncol=3)
    return _save(fig, out / "force_history.png")


COMFORT_POWER_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "<", ">", "*")


def plot_comfort_power(result: Evaluation, out: Path) -> Path:
    """Each active controller's mean a_w against the mean power its actuators draw, on
    the random tracks, with 95 % intervals on both: the comfort each watt buys. The
    controllers that draw nothing (passive) are left out, so the others' differences
    show; hollow markers of their own, so points that coincide (MPC on LQG) stay
    apart."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4.5))
    drawn = 0
    for k, (name, by_scenario) in enumerate(result.metrics.items()):
        power, power_ci, _ = mean_ci95(by_scenario["random"]["actuator_power"])
        if not power > 0:
            continue
        drawn += 1
        a_w, a_w_ci, _ = mean_ci95(by_scenario["random"]["weighted_rms_accel"])
        colour = line_style(k)["color"]  # as in the bar chart
        marker = COMFORT_POWER_MARKERS[k % len(COMFORT_POWER_MARKERS)]
        ax.errorbar(power, a_w, a_w_ci, power_ci, marker, color=colour, capsize=3,
                    label=name, markerfacecolor="none", markersize=8)  # fmt: skip
    ax.set_xlabel("mean power the actuators draw (W)")
    ax.set_ylabel(f"a_w, {weighting_name(result)} (m/s²)")
    ax.set_xlim(left=0.0)
    ax.set_ylim(bottom=0.0)
    ax.grid(alpha=0.3)
    if drawn:
        ax.legend(fontsize=8)
    else:  # passive alone, say
        ax.text(0.5, 0.5, "no controller here draws power", ha="center", transform=ax.transAxes)
    ax.set_title(f"{result.placement}: comfort against power, random tracks")
    return _save(fig, out / "comfort_power.png")


def _profile_stem(scenario: str) -> str:
    """The file name, without .png, of a profile scenario's figure."""
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in scenario)


def plot_profiles(result: Evaluation, out: Path) -> list[Path]:
    """Per measured profile: its level and each controller's coach acceleration, over
    the profile's chainage."""
    plt = _pyplot()
    paths = []
    for sc in result.scenarios:
        if sc.profile is None:
            continue
        speed, start = sc.profile.speed, sc.profile.distance[0]
        fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
        for k, (name, by_scenario) in enumerate(result.episodes.items()):
            ep = by_scenario[sc.name]
            x = start + speed * ep.time[:, 0]  # where the wheel is at the end of each step
            if k == 0:
                axes[0].plot(x, 1e3 * ep.track[:, 0], color="k", lw=1)
            a_w = ep.weighted_rms_accel()[0]
            style = {**line_style(k), "lw": 0.8}
            axes[1].plot(x, ep.accel[:, 0, 0], label=f"{name} (a_w {a_w:.3f})", **style)
        axes[0].set_ylabel("track level (mm)")
        axes[1].set_ylabel("coach acceleration (m/s²)")
        axes[1].set_xlabel("chainage (m)")
        axes[1].legend(fontsize=8, ncol=2)
        for ax in axes:
            ax.grid(alpha=0.3)
        axes[0].set_title(f"{result.placement}: {sc.name.removeprefix('profile:')} m/s")
        paths.append(_save(fig, out / f"{_profile_stem(sc.name)}.png"))
    return paths


def _env_summary(env_kwargs: dict[str, dict[str, Any]]) -> str:
    """The QuarterBogie-v0 arguments of the controllers' envs: those all share, then
    those that differ, with the controllers of each value."""
    keys = list(dict.fromkeys(k for kw in env_kwargs.values() for k in kw))
    shared, differing = [], []
    for key in keys:
        values: dict[str, list[str]] = {}
        for name, kw in env_kwargs.items():
            values.setdefault(repr(kw.get(key, "default")), []).append(name)
        if len(values) == 1:
            shared.append(f"{key}={next(iter(values))}")
        else:
            per = "; ".join(f"{v} for {', '.join(names)}" for v, names in values.items())
            differing.append(f"{key}: {per}")
    return ", ".join(shared + differing) + " (QuarterBogie-v0 arguments; the rest at defaults)"


def shock_counts(result: Evaluation, scenario: str) -> dict[str, tuple[int, int]]:
    """Per controller, how many of its episodes of ``scenario`` pass ISO 2631-1's limits
    for the basic method (a crest factor above 9, MTVV / a_w above 1.5 or VDV / (a_w
    T^(1/4)) above 1.75, T the episode's duration), and of how many; only controllers
    with any."""
    counts = {}
    for name, by_scenario in result.metrics.items():
        m = by_scenario.get(scenario)
        if m is None or "mtvv" not in m or "crest_factor" not in m:
            continue
        ep = result.episodes[name][scenario]
        duration = ep.reward.shape[0] * ep.dt
        a_w = m["weighted_rms_accel"]
        over = beyond_basic_method(a_w, m["vdv"], m["mtvv"], m["crest_factor"], duration)
        if over.any():
            counts[name] = (int(over.sum()), int(over.size))
    return counts


def lifts_off(metrics: dict[str, NDArray]) -> bool:
    """Whether an episode's wheel load fell by the whole static load or more (the
    linear contact spring then pulls the wheel, where a real one would lift off)."""
    unloading = metrics.get("max_wheel_unloading")
    return unloading is not None and bool(np.any(np.asarray(unloading) >= 1.0))


def figure_caption(result: Evaluation, figure: Path) -> str:
    """What ``figure`` (one of :func:`_write_files`' figures) shows, for report.md."""
    step = next(sc for sc in result.scenarios if sc.name == "step").options[0]
    step_text = (
        f"the track step of {1e3 * step['step_amplitude']:g} mm at t = {step['step_time']:g} s"
    )
    quantity = figure.stem.removeprefix("step_")
    if figure.stem in ("step_displacement", "step_velocity", "step_acceleration"):
        fig = {"displacement": 6, "velocity": 7, "acceleration": 8}[quantity]
        dt = next(iter(result.episodes.values()))["step"].dt
        return (
            f"Absolute {quantity} of the coach, frame and wheel after {step_text} (the "
            f"paper's Fig. {fig}), each controller's, at the control instants (every "
            f"{1e3 * dt:g} ms): the wheel's mode on the contact spring, 42 Hz, gets "
            f"{1 / (42 * dt):.1f} points a cycle."
        )
    if figure.stem == "accel_psd":
        cases = next(sc for sc in result.scenarios if sc.name == "random").options
        # a synthesised track has no irregularity shorter than its spectrum's band
        edge = max(o["speed"] / wavelength_band(o["spectrum"])[0] for o in cases)
        return (
            "Power spectral density of the coach acceleration on the random tracks (Welch, "
            "averaged over the episodes; from the band-limited 1-ms records where every "
            "episode has one, to 100 Hz, else at the control instants, to half their rate), "
            f"as it is and weighted as its a_w is ({weighting_name(result)}). A "
            "track holds no wavelength shorter than its spectrum's band, so no frequency "
            f"above speed / that wavelength ({edge:.1f} Hz for the fastest here): the fall "
            "beyond comes from the tracks, not the suspension."
        )
    if figure.stem == "transmissibility":
        return (
            "Gain from track level to coach displacement on the random tracks, estimated "
            "from the episodes (H1: cross spectrum over the track's spectrum); below 1 the "
            "suspension attenuates the track. Dotted: the exact gain of the bogie without "
            "actuators (equations (1)-(3)), which the passive one follows with the ideal or "
            "lag actuator (the hydraulic one's closed valve locks the suspension)."
        )
    if figure.stem == "comfort_bars":
        return (
            f"a_w ({weighting_name(result)}), Sperling's Wz and VDV per scenario: mean "
            "over the episodes and 95 % interval."
        )
    if figure.stem == "comfort_power":
        return (
            f"Each controller's a_w ({weighting_name(result)}) against the power its "
            "actuators draw from their supply, on the random tracks: mean over the episodes "
            "and 95 % interval of each. Lower is smoother, left costs less. The passive "
            "bogie, which draws nothing, is left out."
        )
    if figure.stem == "force_history":
        return f"Actuator force after {step_text} and on the first random track."
    sc = next(sc for sc in result.scenarios if _profile_stem(sc.name) == figure.stem)
    name = sc.name.removeprefix("profile:").rsplit("@", 1)[0]
    speed = sc.options[0]["speed"]
    return (
        f"The measured profile {name} at {speed:g} m/s: its level, and each controller's "
        "coach acceleration along it (a_w in the legend)."
    )


def yardstick_line(result: Evaluation) -> str:
    """How optimal LQG is on ``result``'s tracks: near the optimum on a Gaussian track of
    the line (spectrum and speed) its env was made with, designed for it as PPO was
    trained on it; on the random tracks of other lines it runs that design, where a
    design for theirs does better."""
    kw = result.env_kwargs.get("lqg") or result.env_kwargs.get("mpc")
    if kw is None:
        return "the optimum of the linear model on a Gaussian track of its design line"
    opts = EnvConfig.from_kwargs(**kw).track_options
    line = (opts.spectrum, opts.speed)
    randoms = [o for sc in result.scenarios if sc.name == "random" for o in sc.options]
    run = dict.fromkeys((o["spectrum"], o["speed"]) for o in randoms)
    others = [f"{spectrum} @ {speed:g} m/s" for spectrum, speed in run if (spectrum, speed) != line]
    text = f"designed for {line[0]} at {line[1]:g} m/s (the env's line) and near-optimal on it"
    if others:
        text += (
            f"; on the random tracks of {', '.join(others)} it runs that design, as PPO runs "
            "the policy trained on its line: a design for theirs would do better there "
            "(`benchmarks/comfort_floor.py`'s per-line columns)"
        )
    return text


# A zero spool command closes the servo's valve: the cylinder then holds its oil and
# locks the suspension it spans, so "passive" there is not Table I's bogie.
HYDRAULIC_PASSIVE_NOTE = (
    "The passive row here is the hydraulic servo with its valve closed: a cylinder so "
    "closed locks the suspension it spans, so it is a stiffer bogie than the passive one of "
    "the paper's Table I (the ideal and lag actuators' passive rows). A controller's "
    "gain over it is a gain over the locked cylinder, not over the passive bogie "
    "(README, Physics notes)."
)


def weighting_name(result: Evaluation) -> str:
    """The standard whose weighting the a_w of ``result`` is taken with: its envs'
    ``weighting`` (``"ISO 2631-1 Wk"`` by default; several, if the envs differ)."""
    used = {env_weighting(kw) for kw in result.env_kwargs.values()} or {EnvConfig.weighting}
    return " / ".join(WEIGHTING_NAMES[w] for w in sorted(used))


def comparison_cell(value: list[float] | None, reduction: bool, interval: bool) -> str:
    """A comparison's table cell (:meth:`Evaluation.comparisons`): a reduction in %, or a
    ratio, with its paired interval if ``interval``; "–" where there is none."""
    if value is None:
        return "–"
    k, fmt, unit = (100.0, "+.1f", " %") if reduction else (1.0, ".2f", "")
    return f"{k * value[0]:{fmt}}{unit}" + (f" ± {k * value[1]:.2g}" if interval else "")


def summary_table(
    result: Evaluation,
    table: dict[tuple[str, str, str], dict[str, Any]],
    comparisons: dict[str, dict[str, dict[str, list[float] | None]]],
) -> list[str]:
    """The report's first table: each controller's a_w per scenario and its reduction
    against the PID's (paired), and its episode cost over LQG's, so the comparison
    reads at a glance before the full tables, which controllers touched a bump stop
    (the strokes' limit) where, and where each one's mean Sperling Wz on the random
    tracks and profiles lies on Sperling's scale."""
    # a column against a controller that did not run would be dashes only
    pid, lqg = "pid" in result.metrics, "lqg" in result.metrics
    header = ["controller"]
    for sc in result.scenarios:
        header += [f"{sc.name}: a_w (m/s²)", *(["vs PID"] * pid), *(["cost / LQG"] * lqg)]
    against = [
        *(["its reduction against the PID's"] * pid),
        *(["the episode cost over LQG's"] * lqg),
    ]
    intro = (
        f"Mean a_w ({weighting_name(result)} weighted RMS coach acceleration) of each "
        "scenario's episodes"
        + (
            f", {' and '.join(against)}, on the same tracks (paired 95 % intervals; the "
            "full tables below)."
            if against
            else " (the full tables below)."
        )
    )
    lines = [
        "## Summary",
        "",
        intro,
        "",
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
    ]

    for name in result.metrics:
        cells = [name]
        for sc in result.scenarios:
            a_w = table[(name, sc.name, "weighted_rms_accel")]
            several = a_w["n"] > 1
            compared = comparisons[sc.name][name]
            cells.append(f"{a_w['mean']:.4g}" if math.isfinite(a_w["mean"]) else "–")
            if pid:
                interval = several and name != "pid"
                cells.append(comparison_cell(compared["a_w_vs_pid"], True, interval))
            if lqg:
                interval = several and name != "lqg"
                cells.append(comparison_cell(compared["cost_over_lqg"], False, interval))
        lines.append("| " + " | ".join(cells) + " |")
    touched = {
        name: [
            f"{sc.name} {int(np.count_nonzero(contact > 0))} of {contact.size}"
            for sc in result.scenarios
            if (contact := by_scenario.get(sc.name, {}).get("stop_contact_time")) is not None
            and np.any(contact > 0)
        ]
        for name, by_scenario in result.metrics.items()
    }
    said = [f"{name} ({', '.join(where)} episodes)" for name, where in touched.items() if where]
    lines += [
        "",
        f"On the bump stops (the strokes' limits): {'; '.join(said)}."
        if said
        else "No controller touched a bump stop (the strokes' limits).",
    ]
    if result.env_kwargs.get("passive", {}).get("actuator") == "hydraulic":
        lines += ["", HYDRAULIC_PASSIVE_NOTE]
    for sc in result.scenarios:  # the running ride, not a step's or a bump's transient
        if sc.name != "random" and sc.profile is None:
            continue
        means = {name: table[(name, sc.name, "sperling_wz")]["mean"] for name in result.metrics}
        bands: dict[str, list[str]] = {}  # each place on the scale, its controllers
        for name, wz in sorted(means.items(), key=lambda item: item[1]):
            if (place := sperling_scale(wz)) is not None:
                bands.setdefault(place, []).append(f"{name} {wz:.2f}")  # 2.00, not 2
        if bands:
            placed = "; ".join(f"{place}: {', '.join(names)}" for place, names in bands.items())
            lines += ["", f"Mean Sperling Wz ({sc.name}) on Sperling's scale: {placed}."]
        power = {name: table[(name, sc.name, "actuator_power")]["mean"] for name in result.metrics}
        active = sorted(((w, name) for name, w in power.items() if w > 0), reverse=True)
        if active:  # what each ride costs: the passive bogie's is nothing
            spent = ", ".join(f"{name} {w:.3g}" for w, name in active)
            lines += ["", f"Mean power the actuators draw ({sc.name}), W: {spent}."]
    return [*lines, ""]


def a_w_by_line(result: Evaluation, sc: Scenario) -> dict[str, dict[str, float]]:
    """Each controller's mean a_w (m/s²) on the episodes of each line of scenario
    ``sc``, ``{controller: {"fra4@30": a_w, ...}}``, the lines in their first episode's
    order and named as ``--random-track`` takes them; {} unless ``sc`` runs random
    tracks of two lines or more."""
    cases = [(o.get("spectrum"), o.get("speed")) for o in sc.options]
    lines_run = list(dict.fromkeys(cases))
    if len(lines_run) < 2 or any(None in case for case in lines_run):
        return {}
    out: dict[str, dict[str, float]] = {}
    for name in result.metrics:
        a_w = np.asarray(result.metrics[name][sc.name]["weighted_rms_accel"])
        out[name] = {
            f"{s}@{v:g}": float(a_w[[c == (s, v) for c in cases]].mean()) for s, v in lines_run
        }
    return out


def by_line_table(result: Evaluation, sc: Scenario) -> list[str]:
    """For random tracks of several lines (``--random-track``): each controller's mean
    a_w on each line's episodes and its reduction against the PID's there, as report
    lines; [] for one line. With one spectrum at several speeds, a speed sweep."""
    by_line = a_w_by_line(result, sc)
    if not by_line:
        return []
    cases = [f"{o['spectrum']}@{o['speed']:g}" for o in sc.options]
    lines_run = list(next(iter(by_line.values())))
    heading = [f"{line.replace('@', ' @ ')} m/s ({cases.count(line)})" for line in lines_run]
    pid = by_line.get("pid")
    out = [
        "",
        f"By line: mean a_w ({weighting_name(result)}, m/s²) over each line's episodes "
        "(their count in brackets)"
        + (", and its reduction against the PID's there" if pid else ""),
        "",
        "| controller | " + " | ".join(heading) + " |",
        "|" + "---|" * (len(heading) + 1),
    ]
    for name, means in by_line.items():
        cells = [
            f"{m:.4g}" + (f" ({100 * (1 - m / pid[line]):+.1f} %)" if pid and name != "pid" else "")
            for line, m in means.items()
        ]
        out.append(f"| {name} | " + " | ".join(cells) + " |")
    return out


def footnote(result: Evaluation, ran: Sequence[tuple[str, str, str, bool]]) -> str:
    """The report's closing paragraph: what its intervals are, and what each comparison column
    of ``ran`` (those of :data:`COMPARISONS` whose reference ran) means."""
    headings = {key: f'"{COMPARISON_HEADINGS[key]}"' for key, *_ in ran}
    said = ["Intervals are 95 % Student-t intervals over episodes"]
    reductions = [headings[k] for k in ("a_w_vs_passive", "a_w_vs_pid") if k in headings]
    if reductions:
        verb = "are the reductions" if len(reductions) > 1 else "is the reduction"
        said.append(
            f"{' and '.join(reductions)} {verb} of the weighted RMS coach acceleration "
            f"({weighting_name(result)})"
            + (
                f", {headings['mtvv_vs_pid']} that of its worst 1-s running RMS (ISO 2631-1's MTVV)"
                if "mtvv_vs_pid" in headings
                else ""
            )
        )
    if "cost_over_lqg" in headings:
        said.append(
            f"{headings['cost_over_lqg']} is the episode cost (minus the return) over the "
            f"LQG's, the linear controller for the reward (`agents.lqg`), {yardstick_line(result)}"
        )
    if "mpc" in result.metrics:
        said.append("MPC is LQG with the force limit in its optimisation (`agents.mpc`)")
    text = "; ".join(said) + "."
    if ran:
        columns = "this column" if len(ran) == 1 else f"these {len(ran)} columns"
        text += (
            f" The intervals of {columns} are paired: every controller runs the same tracks, so "
            "they are those of the ratio of means over the same episodes (delta method), "
            "narrower than the two means' own intervals would suggest."
        )
    return text


def report(
    result: Evaluation,
    rows: list[dict[str, Any]],
    comparisons: dict[str, dict[str, dict[str, list[float] | None]]],
    figures: list[Path],
) -> str:
    table = {(r["controller"], r["scenario"], r["metric"]): r for r in rows}
    lines = [f"# Evaluation: {result.placement} placement", ""]
    lines += [f"- **{s.name}**: {s.description}" for s in result.scenarios]
    if result.env_kwargs:
        lines.append(f"- **env**: {_env_summary(result.env_kwargs)}")
    code = code_version()
    libraries = ", ".join(f"{k} {v}" for k, v in code["packages"].items() if v)
    lines.append(
        f"- **code**: rail-suspension-rl, {describe(code)}"
        + (f"; {libraries}" if libraries else "")
    )
    lines += ["", *[f"> {note}" for note in result.notes], ""]
    names = list(result.metrics)
    lines += summary_table(result, table, comparisons)
    lines += [MEASURES_NOTE.format(weighting=weighting_name(result)), ""]
    ran = [c for c in COMPARISONS if c[1] in result.metrics]  # the others: dashes only
    for sc in result.scenarios:
        lines += [f"## {sc.name}", ""]
        header = [
            "controller",
            *[f"{m} ({UNITS[m]})" if UNITS[m] else m for m in METRICS],
            *(COMPARISON_HEADINGS[key] for key, *_ in ran),
        ]
        lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        compared = comparisons[sc.name]
        for name in names:
            cells = [name]
            for metric in METRICS:
                r = table[(name, sc.name, metric)]
                k = SCALE.get(metric, 1.0)
                if not math.isfinite(r["mean"]):
                    cells.append("–")
                elif r["n"] > 1:
                    cells.append(f"{k * r['mean']:.4g} ± {k * r['ci95']:.2g}")
                else:
                    cells.append(f"{k * r['mean']:.4g}")
            # (a step after the episode's end leaves a reference's a_w at 0: no ratio)
            several = table[(name, sc.name, "return")]["n"] > 1
            for key, reference, _, reduction in ran:
                interval = several and name != reference
                cells.append(comparison_cell(compared[name][key], reduction, interval))
            lines.append("| " + " | ".join(cells) + " |")
        shocks = shock_counts(result, sc.name)
        if shocks:
            counted = ", ".join(f"{n} {k} of {m}" for n, (k, m) in shocks.items())
            lines += [
                "",
                f"ISO 2631-1 (6.2.1, 6.3.3) calls for its additional methods here: a crest "
                f"factor > {CREST_FACTOR_LIMIT:g}, MTVV / a_w > {MTVV_RATIO_LIMIT} or VDV / "
                f"(a_w T^¼) > {VDV_RATIO_LIMIT} in {counted} episodes. a_w alone "
                "understates such shocks: compare MTVV and VDV too.",
            ]
        lines += by_line_table(result, sc)
        lifted = [n for n in names if lifts_off(result.metrics[n].get(sc.name, {}))]
        if lifted:
            lines += [
                "",
                f"The wheel unloads by its whole static load or more here ({', '.join(lifted)}:"
                " max_wheel_unloading ≥ 100 %). A real wheel would lift off the rail; the"
                " paper's linear contact spring pulls it back instead, so these rows are"
                " beyond the model (README, Physics notes).",
            ]
        lines.append("")
    lines += [footnote(result, ran), ""]
    for p in figures:
        lines += [f"![{p.stem}]({p.name})", "", figure_caption(result, p), ""]
    return "\n".join(lines).rstrip("\n") + "\n"
