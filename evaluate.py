"""Evaluate a learned policy against the passive bogie, PID, skyhook, LQR, LQG and MPC.

    python evaluate.py --placement secondary [--model RUN_DIR_OR_ZIP]
    python evaluate.py --model RUN_DIR_OR_ZIP       # the placement is the run's
    python evaluate.py RUN_DIR_OR_ZIP               # the same
    python evaluate.py --model RUN --also ZOO_RUN   # and another learned policy beside it
        [--controllers passive,pid,skyhook,lqr,lqg,mpc,ppo] [--episodes 8] [--seed 0] [--out DIR]
        [--profile MEASURED.csv [--profile-speed 30 ...]] [--histories] [--no-figures]

A model trained with a preview of the track (``train.py --preview``) is evaluated in its
env, preview included; the classical controllers ignore the preview, and the preview
MPC (``preview_mpc``), which uses it, joins them.

Every controller runs the same held-out tracks: the paper's step, bumps and random
irregularity over several spectra and speeds, and any measured profiles given
(``--profile``: one episode over each, per ``--profile-speed``). Writes
``metrics.json`` and ``metrics.csv`` (long form: controller, scenario, metric, mean,
ci95, n), ``report.md`` (each figure with a caption) and figures (step responses as
in the paper's Figs. 6-8, acceleration PSDs, the coach's transmissibility on the random
tracks, comfort bars, actuator forces, and each profile's level and coach acceleration;
not with ``--no-figures``) to ``--out`` (default: ``<run>/eval``, or
``runs/eval-<placement>`` when no PPO model is evaluated; ``...-2``, ``...-3``, ... when
that folder holds another evaluation, of other tracks, seeds, controllers, env or gains:
a default folder is never overwritten by a different evaluation, only by the same one
run again). With ``--model`` the placement, actuator and every other env setting are
the run's, whether or not ``ppo`` is among the controllers.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import shlex
import sys
import warnings
from pathlib import Path
from typing import Any

from agents.base import (
    CONTROLLERS,
    PREVIEW_CONTROLLERS,
    TUNABLE,
    env_description,
    gains_file,
    gains_from,
    make_tuned_controller,
    observation_for,
    other_tracks_note,
    running_gains,
    tracks_description,
)
from agents.cli import (
    HelpFormatter,
    add_random_track_argument,
    check_gains_dir,
    check_out_folder,
    check_rms_flags,
    disk_failures_exit,
    interrupt_exits,
    random_cases,
    writable_or_exit,
)
from agents.evaluation import (
    ForeignFolder,
    check_folders_free,
    check_random_case,
    differences_from,
    evaluate,
    profile_scenarios,
    write_outputs,
)
from agents.ppo import PPOAgent, run_files, trained_steps
from agents.provenance import trained_by_other_code
from agents.zoo import ZooRun
from rail_env.actuators import ACTUATORS
from rail_env.envs.core import PREVIEW_ERROR_SPACING, EnvConfig
from rail_env.files import run_command
from rail_env.model import PLACEMENTS
from rail_env.scenarios import MAX_EPISODES, TrackOptions, is_profile
from rail_env.user_warnings import RailEnvWarning, warnings_said_once

ALL = (*CONTROLLERS, *PREVIEW_CONTROLLERS, "ppo")
DEFAULT_SPEED = TrackOptions().speed  # m/s
# The preview's measurement errors an evaluation may set (flag: what it is).
PREVIEW_ERRORS = {
    "preview-error": "a level error fixed along the track of this RMS, m, white on a "
    f"{PREVIEW_ERROR_SPACING:g} m grid",
    "preview-offset": "a position error of this RMS, m, drawn once an episode",
}
REFERENCES = {"lqg": "LQG", "preview_mpc": "preview MPC"}  # in evaluate.py's last line


def newest_run(
    placement: str, actuator: str | None = None, root: Path = Path("runs")
) -> Path | None:
    """The most recently modified ``runs/ppo-<placement>-*`` folder with a model (and,
    given an ``actuator``, trained for it)."""
    runs = [p for p in root.glob(f"ppo-{placement}-*") if (p / "model.zip").is_file()]
    if actuator is not None:
        runs = [p for p in runs if _trained_actuator(p) == actuator]
    return max(runs, key=lambda p: (p / "model.zip").stat().st_mtime) if runs else None


def _trained_actuator(run_dir: Path) -> str | None:
    try:
        return run_env(run_dir)[1]
    except ValueError:  # a damaged config: not a run to pick
        return None


def run_env(model: Path) -> tuple[str, str]:
    """The placement and actuator a run folder (or a ``.zip`` in one or in its
    checkpoints) was trained for; ValueError if ``model`` is not in a run folder."""
    config = run_files(model)[2]
    env = (config.get("env") or {}) if isinstance(config, dict) else {}
    placement, actuator = env.get("placement"), env.get("actuator", "ideal")
    if placement not in PLACEMENTS:
        raise ValueError(f"{model}: its env arguments name no valid placement (got {placement!r})")
    if actuator not in ACTUATORS:
        raise ValueError(f"{model}: its env arguments name no valid actuator (got {actuator!r})")
    return str(placement), str(actuator)


def eval_folder(model: Path) -> Path:
    """Where an evaluation of ``model`` goes: ``<run>/eval`` for a run folder, and
    ``<run>/eval-<name>`` for a given ``.zip`` (``eval-model``, ``eval-ppo_400000_steps``),
    so evaluating another model of the run does not overwrite it."""
    run_dir, model_path, _ = run_files(model)
    return run_dir / ("eval" if model.suffix != ".zip" else f"eval-{model_path.stem}")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="evaluate.py",
        description=__doc__.split("\n\n")[0],
        formatter_class=HelpFormatter,
    )
    parser.add_argument(
        "--placement",
        choices=PLACEMENTS,
        default=None,
        help="placement (default: the --model run's; required without --model)",
    )
    parser.add_argument(
        "--actuator",
        choices=ACTUATORS,
        default=None,
        help="actuator (default: the model's, or ideal)",
    )
    parser.add_argument(
        "run",
        type=Path,
        nargs="?",
        default=None,
        metavar="RUN",
        help="the same as --model RUN",
    )
    parser.add_argument(
        "--model",
        type=Path,
        default=None,
        help=(
            "PPO run folder (its best model) or a .zip in it or in its checkpoints/; or an "
            "RL Zoo log folder (logs/sac/QuarterBogie-v0_1) or a .zip in one (default: "
            "newest runs/ppo-<placement>-*, trained for --actuator if given)"
        ),
    )
    parser.add_argument(
        "--also",
        type=Path,
        action="append",
        default=[],
        metavar="RUN",
        help="another learned policy to evaluate beside --model's, on the same tracks: a run "
        "folder of train.py's or the RL Zoo's, or a .zip in one, trained for the same env "
        "(its observation may differ); its rows are named by its algorithm (sac, ppo-2); "
        "repeat for several",
    )
    parser.add_argument(
        "--controllers",
        default=None,
        help=f"comma-separated, from {list(ALL)} (default: all; the preview MPC only if the "
        "PPO model was trained with a preview)",
    )
    parser.add_argument("--episodes", type=int, default=8, help="episodes per random/bump scenario")
    parser.add_argument("--seed", type=int, default=0, help="offset into the held-out seeds")
    parser.add_argument(
        "--step-amplitude",
        type=float,
        default=0.01,
        help="step height, m (1.0: the paper's unit step)",
    )
    add_random_track_argument(parser)
    parser.add_argument(
        "--profile",
        action="append",
        default=[],
        metavar="CSV",
        help="also run a measured track profile (columns distance,level in m; the run "
        "covers it from its first sample to its last); repeat for several",
    )
    parser.add_argument(
        "--profile-speed",
        action="append",
        type=float,
        default=None,
        metavar="M_PER_S",
        help=f"speed of the --profile runs; repeat for several (default: {DEFAULT_SPEED:g})",
    )
    parser.add_argument(
        "--randomize-params",
        action="store_true",
        help="draw the bogie of each episode (coach mass tare to laden, ±10 %% on every spring "
        "and damper; the same draws for every controller) instead of the nominal one",
    )
    parser.add_argument(
        "--sensor-noise",
        type=float,
        default=None,
        metavar="RMS",
        help="white noise on every measured observation entry, its RMS in the entry's scale "
        "(0.02: 0.01 m/s² on the coach accelerometer, 0.08 mm on the secondary stroke); the "
        "same draws for every controller; LQG and MPC design their filter for it (default: "
        "the run's, else none)",
    )
    for flag, what in PREVIEW_ERRORS.items():
        parser.add_argument(
            f"--{flag}",
            type=float,
            default=None,
            metavar="M",
            help=f"for a run trained with a preview: measure the preview with {what} (env "
            f"{flag.replace('-', '_')}; the same draws for every controller; default: the "
            "run's, else exact)",
        )
    parser.add_argument(
        "--gains-dir",
        type=Path,
        default=None,
        metavar="DIR",
        help="tuned gains of the PID, skyhook and LQR from DIR (as python -m agents.tune "
        "--write-gains --gains-dir DIR writes them: tuned on a run's own bogie or cost) in "
        "place of those shipped in agents/gains/; a controller with no file there keeps "
        "the shipped ones (default: the --model run's train.py --gains-dir, else none)",
    )
    parser.add_argument("--out", type=Path, default=None, help="output folder")
    parser.add_argument(
        "--histories",
        action="store_true",
        help="also write each episode's time histories as CSV files in <out>/histories/ "
        "(SI units in the headers: displacements, velocities, accelerations, strokes, "
        "forces, the actuators' work and the energy they drew over each step, reward at the "
        "control instants; and "
        "the coach acceleration every 1 ms, "
        "which python -m rail_env.comfort reads)",
    )
    parser.add_argument(
        "--no-figures",
        action="store_true",
        help="leave out the figures (PNG files): metrics.json, metrics.csv and report.md "
        "only, in a fraction of the time an evaluation of few episodes takes (the figures "
        "of the evaluation it replaces go with it)",
    )
    parser.add_argument(
        "--no-progress", action="store_true", help="no progress bar (for logs and batch jobs)"
    )
    args = parser.parse_args(argv)
    check_gains_dir(parser, args)
    check_rms_flags(parser, args)
    check_out_folder(parser, args)
    listed = ",".join(ALL) if args.controllers is None else args.controllers
    # PID is pid; a name given twice runs once
    names = list(dict.fromkeys(c.strip().lower() for c in listed.split(",") if c.strip()))
    unknown = [c for c in names if c not in ALL]
    if unknown:
        parser.error(f"unknown controller(s) {unknown}; valid controllers: {list(ALL)}")
    if not names:
        parser.error(f"--controllers names none; give some of {list(ALL)}, comma-separated")
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")
    if args.episodes > MAX_EPISODES:
        parser.error(
            f"--episodes must be at most {MAX_EPISODES}, got {args.episodes}: every "
            "controller's episodes are kept whole in memory (1000 of one controller: 0.66 GB)"
        )
    if args.seed < 0:
        parser.error(f"--seed must be >= 0 (an offset into the held-out seeds), got {args.seed}")
    if not (math.isfinite(args.step_amplitude) and args.step_amplitude != 0):
        parser.error(
            f"--step-amplitude must be a finite height other than 0, m (0.01 by default, 1.0 "
            f"the paper's unit step, < 0 a step down), got {args.step_amplitude}"
        )
    args.names = names
    if args.run is not None:
        if args.model is not None:
            parser.error(f"give the run once: {args.run} or --model {args.model}, not both")
        args.model = args.run
    if args.model is not None:
        try:  # the run's env; a bad folder is a usage error, before any run
            trained_for = dict(zip(("placement", "actuator"), run_env(args.model), strict=True))
        except ValueError as exc:
            parser.error(str(exc))
        for key, value in trained_for.items():
            given = getattr(args, key)
            if given is not None and given != value:
                parser.error(
                    f"{args.model} was trained for {key} {value!r}, not {given!r}; leave out "
                    f"--{key} to use the run's"
                )
        args.placement = trained_for["placement"]
        for also in args.also:
            try:
                also_for = dict(zip(("placement", "actuator"), run_env(also), strict=True))
            except ValueError as exc:
                parser.error(f"--also {also}: {exc}")
            if also_for != trained_for:
                parser.error(
                    f"--also {also} was trained for {also_for['placement']}/"
                    f"{also_for['actuator']}, the --model run for {trained_for['placement']}/"
                    f"{trained_for['actuator']}: policies compared on the same tracks share the env"
                )
        if len({Path(p).resolve() for p in [args.model, *args.also]}) < 1 + len(args.also):
            parser.error("--also names the --model run (or another --also) again")
    elif args.also:
        parser.error("--also evaluates a policy beside --model's: give --model RUN too")
    elif args.placement is None:
        parser.error(
            "give --placement (its newest run under runs/ is evaluated) or --model RUN_DIR_OR_ZIP"
        )
    args.random_cases = random_cases(parser, args)
    speeds = args.profile_speed or [DEFAULT_SPEED]
    if args.profile_speed and not args.profile:
        parser.error("--profile-speed needs a --profile")
    bad = [v for v in speeds if not (math.isfinite(v) and v > 0)]
    if bad:
        parser.error(f"--profile-speed must be a speed > 0 m/s, got {bad[0]:g}")
    for v in speeds:
        try:
            TrackOptions(speed=v)  # its limit too: a speed in km/h, most likely
        except ValueError as exc:
            parser.error(f"--profile-speed {v:g}: {exc}")
    args.profiles = [(path, v) for path in args.profile for v in speeds]
    try:
        profile_scenarios(args.profiles)  # a bad file or speed: a usage error, before any run
    except ValueError as exc:
        parser.error(str(exc))
    return args


def trained_line(config: EnvConfig) -> tuple[str, float] | None:
    """``(spectrum, speed m/s)`` of a run's env (``PPOAgent.config``) that trains on
    random tracks, else None.

    Examples
    --------
    >>> trained_line(EnvConfig.from_kwargs(track="random", spectrum="german-high", speed=40))
    ('german-high', 40.0)
    >>> trained_line(EnvConfig.from_kwargs(track="mixed")) is None
    True
    """
    if config.track != "random":
        return None
    return config.track_options.spectrum, float(config.track_options.speed)


def stopped_short(model: Path) -> str:
    """A note if the run of ``model`` stopped short of its budget (Ctrl-C saves a
    ``model.zip`` too), else ''."""
    run_dir, _, config = run_files(model)
    zoo: ZooRun | None = config.get("zoo")
    budget = config.get("timesteps")
    final = zoo.final_model if zoo else run_dir / "model.zip"
    try:
        steps = trained_steps(final) if final.is_file() else None
    except ValueError:  # a damaged final model: the model evaluated was read
        return ""
    if not isinstance(budget, int) or steps is None or steps >= budget:
        return ""
    finish = (
        f"the RL Zoo's train -i {shlex.quote(str(final))} (--trained-agent) goes on from an "
        "interrupted one"
        if zoo
        else f"python train.py --resume {shlex.quote(str(run_dir))} finishes an interrupted one"
    )
    return (
        f"The run {run_dir} is at {steps:,} of its {budget:,} steps (interrupted, or still "
        f"training); {finish}"
    )


def _said_and_noted(
    caught: list[warnings.WarningMessage], notes: list[str], everyone: bool = False
) -> None:
    """Each warning said once (:func:`~rail_env.user_warnings.warnings_said_once`), and
    this project's (or with ``everyone``, all) in the report's notes once each."""
    for w in caught:
        warnings.showwarning(w.message, w.category, w.filename, w.lineno)
        ours = everyone or issubclass(w.category, RailEnvWarning)
        if ours and str(w.message) not in notes:
            notes.append(str(w.message))


@warnings_said_once("evaluate.py")
def main(argv: list[str] | None = None) -> Path:
    args = parse_args(argv)
    notes: list[str] = []
    gains_source = "--gains-dir"
    agent, model = None, None
    run_config: dict[str, Any] = {}  # the --model run's config.yaml
    sources: dict[str, str] = {}  # where a policy came from: the model, a --gains-dir file
    if "ppo" in args.names or args.model is not None:  # a --model sets the env in any case
        model = args.model or newest_run(args.placement, args.actuator)
        if model is None:
            which = f"placement {args.placement!r}"
            train_it = f"python train.py --placement {args.placement}"
            if args.actuator is not None:
                which += f", actuator {args.actuator!r}"
                train_it += f" --actuator {args.actuator}"
            notes.append(
                f"PPO skipped: no trained model for {which} under runs/. Train one with: "
                + train_it
            )
            print(notes[-1], file=sys.stderr)
        else:
            try:
                agent = PPOAgent.load(model)
            except ValueError as exc:
                print(f"evaluate.py: error: {exc}", file=sys.stderr)
                raise SystemExit(2) from None
            if agent.config.placement != args.placement:
                print(
                    f"evaluate.py: error: {model} was trained for placement "
                    f"{agent.config.placement!r}, not {args.placement!r}",
                    file=sys.stderr,
                )
                raise SystemExit(2)
            model_file, _ = agent.files
            if "ppo" in args.names:
                sources["ppo"] = str(Path(str(model_file)).resolve())
            notes.append(
                model_note(agent, "ppo")
                if "ppo" in args.names
                else f"Env of the PPO run {model} (PPO itself not evaluated)"
            )
            if "ppo" in args.names:
                notes += learned_notes(agent, model, agent.kind, args)
            else:
                notes += learned_notes(agent, model, agent.kind, args, rows=False)
            run_config = run_files(model)[2]
            own_gains = (run_config.get("validation") or {}).get("pid_gains_dir")
            if args.gains_dir is None and isinstance(own_gains, str):
                if Path(own_gains).is_dir():
                    args.gains_dir = Path(own_gains)  # the run's, as its PID reference had them
                    gains_source = "the run's train.py --gains-dir"
                else:
                    notes.append(
                        f"The run was trained with --gains-dir {own_gains}, which is gone: the "
                        "shipped gains run (give --gains-dir for others)"
                    )
                    print(f"note: {notes[-1]}", file=sys.stderr)
    # a run's own (parse_args refuses a --model of another --actuator; newest_run picks one
    # trained for it)
    actuator = agent.config.actuator if agent else (args.actuator or "ideal")
    base = {"placement": args.placement, "actuator": actuator}
    if agent is not None:
        base = {k: v for k, v in agent.env_kwargs.items() if k != "track"}
    if args.randomize_params:
        base["randomize_params"] = True
    if base.get("randomize_params"):  # asked, or the run's own (trained on drawn bogies)
        drawn_in_training = agent is not None and agent.env_kwargs.get("randomize_params")
        notes.append(
            "Bogie parameters drawn per episode (randomize_params: coach mass tare to laden, "
            "±10 % on every spring and damper), the same for every controller"
            + ("; PPO trained on bogies drawn so" if drawn_in_training else "")
        )
    if args.sensor_noise is not None:
        base["sensor_noise"] = args.sensor_noise
    if base.get("sensor_noise"):
        trained = agent.env_kwargs.get("sensor_noise", 0.0) if agent is not None else None
        noise = base["sensor_noise"]
        rms = (
            f"RMS {noise:g} of each measured entry's scale"
            if not isinstance(noise, dict)
            else ("RMS in each entry's scale " + ", ".join(f"{k} {v:g}" for k, v in noise.items()))
        )
        notes.append(
            f"Sensor noise: {rms}, the same draws for every controller; LQG's and MPC's "
            "filters are designed for it"
            + ("" if trained is None else f", and PPO trained with sensor_noise={trained}")
        )
    for flag in PREVIEW_ERRORS:
        value = getattr(args, flag.replace("-", "_"))
        if value is None:
            continue
        if not base.get("preview_seconds"):
            print(
                f"evaluate.py: error: --{flag} measures a preview of the track; give --model "
                "a run trained with --preview",
                file=sys.stderr,
            )
            raise SystemExit(2)
        base[flag.replace("-", "_")] = value
    for key in ("sensor_noise", "preview_error", "preview_offset"):
        if isinstance(base.get(key), int | float) and base[key] == 0:  # the env's default:
            del base[key]  # --sensor-noise 0 is the evaluation without it (its folder too)
    if base.get("preview_error") or base.get("preview_offset"):
        assert agent is not None  # only a run's env has a preview
        trained = [
            f"{k}={agent.env_kwargs.get(k, 0.0)}" for k in ("preview_error", "preview_offset")
        ]
        notes.append(
            f"Preview measured: level error RMS {base.get('preview_error', 0.0):g} m fixed along "
            f"the track (white on a {PREVIEW_ERROR_SPACING:g} m grid), position error RMS "
            f"{base.get('preview_offset', 0.0):g} m an episode, the same draws for every "
            f"controller; the preview MPC weighs the preview against them; PPO trained with "
            + ", ".join(trained)
        )
    if not base.get("preview_seconds"):
        asked = [n for n in args.names if n in PREVIEW_CONTROLLERS]
        if asked and args.controllers is not None:
            print(
                f"evaluate.py: error: {asked} need(s) an env with a preview of the track; "
                "give --model a run trained with --preview",
                file=sys.stderr,
            )
            raise SystemExit(2)
        args.names = [n for n in args.names if n not in PREVIEW_CONTROLLERS]
    for spectrum, speed in args.random_cases:  # on the run's env: its episode's length, say
        try:
            check_random_case(spectrum, speed, base)
        except ValueError as exc:
            print(
                f"evaluate.py: error: --random-track {spectrum}@{speed:g}: {exc}", file=sys.stderr
            )
            raise SystemExit(2) from None
    policies: dict[str, tuple[Any, dict[str, Any]]] = {}
    extras: dict[str, str] = {}  # the --also policies' row names: their algorithms
    from_gains_dir = []  # the controllers whose gains came from --gains-dir
    tuned_records: list[dict[str, Any]] = []  # the gains files of the tuned controllers
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for name in args.names:
            if name == "ppo":
                if agent is not None:
                    policies["ppo"] = (agent, base)
                continue
            kw = {**base, "observation": observation_for(name)}
            import gymnasium as gym

            try:
                env = gym.make("QuarterBogie-v0", **kw)
                config = env_description(env)[0]
                given = gains_from(args.gains_dir, name, config)
                policies[name] = (make_tuned_controller(name, env, given), kw)
                if given.path is not None:
                    from_gains_dir.append(name)
                    sources[name] = str(Path(given.path).resolve())
                    notes.append(
                        f"{name}: gains of {given.path} ({gains_source}), not the shipped ones"
                    )
                    print(f"note: {notes[-1]}", file=sys.stderr)
                record = running_gains(name, config, given)  # tuned on PPO's tracks? noise?
                if record is not None:
                    tuned_records.append(record)
            except ValueError as exc:  # e.g. a damaged file of tuned gains
                print(f"evaluate.py: error: {name}: {exc}", file=sys.stderr)
                raise SystemExit(2) from None
        for also in args.also:  # other learned policies, on the same env and tracks
            name, extra, kw = learned_beside(also, base, [*ALL, *policies])
            policies[name] = (extra, kw)
            extras[name] = extra.kind
            sources[name] = str(Path(str(extra.files[0])).resolve())
            notes.append(f"{name}: " + model_note(extra))
            label = extra.kind if name == extra.kind.lower() else f"{extra.kind} ({name})"
            notes += learned_notes(extra, also, label, args)
    if base.get("sensor_noise") and tuned_records:  # which gains know of the noise
        tuned_with = {
            str(r.get("controller")): (r.get("env") or {}).get("sensor_noise") or 0.0
            for r in tuned_records
        }
        notes.append(
            "Gains of "
            + ", ".join(
                f"{name} tuned with sensor_noise={value}"
                if value
                else f"{name} tuned without sensor noise"
                for name, value in tuned_with.items()
            )
        )
    other, other_tracks = other_tracks_note(  # only where PPO is compared with them
        tuned_records if agent is not None and "ppo" in args.names else [],
        agent.env_kwargs if agent is not None else {},
        str(run_config.get("command", "")),
        f"evaluate.py --model {shlex.quote(str(model))} --gains-dir DIR",
    )
    if other:
        notes.append(other[0].upper() + other[1:])
        print(f"note: {other}", file=sys.stderr)
    tuned = [n for n in args.names if n in TUNABLE]
    if args.gains_dir is not None and tuned and not from_gains_dir:
        wanted = ", ".join(gains_file(n, args.placement, actuator) for n in tuned)
        print(  # another case's folder, say: the shipped gains are what runs
            f"evaluate.py: warning: --gains-dir {args.gains_dir} holds none of {wanted}; "
            "the shipped gains are used",
            file=sys.stderr,
        )
    _said_and_noted(caught, notes, everyone=True)
    if not policies:  # only ppo asked, and no run to load (a traceback, before)
        print(
            "evaluate.py: error: nothing to evaluate once PPO is skipped; name other "
            "--controllers too, or train a run first",
            file=sys.stderr,
        )
        raise SystemExit(2)
    if args.out is not None:
        out = args.out
    elif "ppo" in policies and model is not None:  # beside the model
        out = eval_folder(model)
    else:
        out = Path("runs") / f"eval-{args.placement}"
    made = not out.exists()
    # before the episodes, which a folder that cannot be written would lose
    if args.out is not None:
        writable_or_exit("evaluate.py", out, "--out")
        if args.histories:  # before the episodes: a folder of the user's own is kept
            try:
                check_folders_free(out, ["histories"])
            except ForeignFolder as exc:
                print(f"evaluate.py: error: {exc}", file=sys.stderr)
                raise SystemExit(2) from None
    else:  # beside a run on a read-only disk, say
        hint = "; give --out a folder that can be written"
        writable_or_exit("evaluate.py", out, "the evaluation folder", hint)
    try:  # the warnings of the run: a profile short of a preview, say
        with warnings.catch_warnings(record=True) as during_run:
            warnings.simplefilter("always")
            result = evaluate(
                policies,
                args.placement,
                args.episodes,
                args.seed,
                args.step_amplitude,
                progress=not args.no_progress,
                profiles=args.profiles,
                random_cases=args.random_cases,
            )
    except BaseException:  # Ctrl-C, say: no empty folder left where there was none
        if made:
            with contextlib.suppress(OSError):
                out.rmdir()
        raise
    _said_and_noted(during_run, notes)
    if base.get("randomize_params") and result.episodes:
        drawn = [p for ep in next(iter(result.episodes.values())).values() for p in ep.params]
        masses = [p["coach_mass"] for p in drawn]
        nominal = EnvConfig.from_kwargs(**base).params.coach_mass
        notes.append(
            f"Coach masses drawn: {min(masses):,.0f} to {max(masses):,.0f} kg over "
            f"{len(masses)} episodes (nominal {nominal:,.0f} kg)"
        )
    result.notes = notes
    result.sources = sources
    if args.out is None:  # the default folder: another evaluation's files there are kept
        out = free_folder(out, result)
    elif differ := differences_from(out, result):  # the folder asked for: replaced, and said
        print(
            f"note: {out} holds another evaluation ({what_differs(differ)}); this one replaces it",
            file=sys.stderr,
        )
    nothing = (  # its files move in together (write_outputs): none of them is there
        f"nothing of this evaluation was written to {out}; free some space, or give --out "
        "a folder on another disk, and evaluate again"
    )
    if args.histories:
        result.notes.append(
            "Each episode's time histories are in histories/ (CSV, SI units in the "
            "headers): <controller>-<scenario>-<episode>.csv at the control instants, and "
            "...-accel.csv, the coach acceleration for python -m rail_env.comfort"
        )
    with disk_failures_exit("evaluate.py", out, lambda: nothing):
        try:
            write_outputs(result, out, histories=args.histories, figures=not args.no_figures)
        except ForeignFolder as exc:  # a folder of somebody else's where histories/ goes
            print(
                f"evaluate.py: error: {exc}; nothing of this evaluation was written to {out}",
                file=sys.stderr,
            )
            raise SystemExit(2) from None
    print((out / "report.md").read_text(encoding="utf-8"))
    print(f"wrote {out}")
    pid = policies.get("pid", (None,))[0]
    learned = {"ppo": agent.kind if agent is not None else "PPO", **extras}
    for name, kind in learned.items():
        summary = headline(
            result,
            bool(getattr(pid, "tuned_elsewhere", False)),
            "pid" in other_tracks,
            kind if name == "ppo" else f"{kind} ({name})",
            name,
        )
        if summary:
            print(summary)
    return out


def model_note(agent: PPOAgent, rows: str = "") -> str:
    """Where a learned policy came from: its model file, steps, statistics and tracks;
    ``rows``, the name of its rows if not its algorithm's (an RL Zoo SAC run's, ppo)."""
    model_file, stats_file = agent.files
    return (
        f"{agent.kind} model"
        + (f" (its rows are named {rows})" if rows and rows != agent.kind.lower() else "")
        + f": {model_file} ({agent.model.num_timesteps:,} steps"
        + (f"; statistics {stats_file.name}" if stats_file else "; not normalised")
        + f"; trained on {tracks_description(agent.env_kwargs)})"
    )


def learned_notes(
    agent: PPOAgent, path: Path, label: str, args: argparse.Namespace, rows: bool = True
) -> list[str]:
    """What the report says of the learned policy of run ``path`` (named ``label``: PPO,
    or an ``--also`` run's SAC), each printed as a note too: a training stopped short or
    run by other code and, if its rows are evaluated (``rows``), a line it trained on
    that is not among the random tracks here, or a profile it trained on that is."""
    notes = []
    line = trained_line(agent.config)
    if rows and line is not None and line not in args.random_cases:
        spectrum, speed = line
        notes.append(
            f"{label} trained on random tracks of {spectrum} at {speed:g} m/s, which are "
            f"not among the random tracks here: --random-track {spectrum}@{speed:g} "
            "evaluates it on its own line"
        )
    notes.append(stopped_short(path))
    notes.append(trained_by_other_code(run_files(path)[0], f"The {label} run"))
    trained_on = str(agent.env_kwargs.get("track", ""))
    for profile in dict.fromkeys(profile for profile, _ in args.profiles) if rows else ():
        if is_profile(trained_on) and Path(profile).resolve() == Path(trained_on).resolve():
            notes.append(
                f"{label} trained on {profile}: its rows on that profile are on its "
                "training track, not held-out"
            )
    for note in filter(None, notes):
        print(f"note: {note}", file=sys.stderr)
    return [note for note in notes if note]


def learned_beside(
    path: Path, base: dict[str, Any], taken: list[str]
) -> tuple[str, PPOAgent, dict[str, Any]]:
    """The learned policy of ``path`` (an ``--also`` run), the name of its rows (its
    algorithm's, ``sac``; ``ppo-2`` where that is ``taken``) and its env arguments: the
    evaluation's ``base`` env with its own observation. Exit 2 with a message if it
    cannot run that env (another preview, control period, weighting...)."""
    import gymnasium as gym

    try:
        extra = PPOAgent.load(path)
        kw = {**base, "observation": extra.config.observation}
        extra.check_env(gym.make("QuarterBogie-v0", **kw))
    except ValueError as exc:
        print(f"evaluate.py: error: --also {path}: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    stem = extra.kind.lower()
    name, k = stem, 2
    while name in taken:
        name, k = f"{stem}-{k}", k + 1
    return name, extra, kw


# What differences_from names, in a note's words: (words, whether they are plural).
DIFFERENCES = {
    "placement": ("placement", False),
    "scenarios": ("scenarios", True),
    "seed_offset": ("seeds (--seed)", True),
    "episodes_per_scenario": ("episodes per scenario", True),
    "env": ("env", False),
    "sources": ("models or gains", True),
}


def what_differs(names: list[str]) -> str:
    """How a note says what differs from the evaluation a folder holds
    (:func:`agents.evaluation.differences_from`'s names).

    Examples
    --------
    >>> from evaluate import what_differs
    >>> what_differs(["env"]), what_differs(["scenarios"])
    ('its env differs', 'its scenarios differ')
    >>> what_differs(["env", "seed_offset", "sources"])
    'its env, seeds (--seed) and models or gains differ'
    """
    if names == ["metrics.json"]:
        return "its metrics.json is not readable"
    words = [DIFFERENCES.get(name, (name, False)) for name in names]
    if len(words) == 1:
        return f"its {words[0][0]} {'differ' if words[0][1] else 'differs'}"
    return f"its {', '.join(w for w, _ in words[:-1])} and {words[-1][0]} differ"


def free_folder(out: Path, result: Any) -> Path:
    """``out``, or ``out-2``, ``out-3``, ... : the first folder that holds no evaluation
    or this same one (:func:`agents.evaluation.differences_from`), so a default folder
    keeps an evaluation of other tracks, seeds, controllers or gains; says so."""
    differ = found = differences_from(out, result)
    folder, k = out, 1
    while found:  # another evaluation's files: kept
        k += 1
        folder = out.with_name(f"{out.name}-{k}")
        found = differences_from(folder, result)
    if folder != out:
        print(
            f"note: {out} holds another evaluation ({what_differs(differ or [])}); this one "
            f"goes to {folder}",
            file=sys.stderr,
        )
    return folder


def headline(
    result: Any,
    pid_tuned_elsewhere: bool = False,
    pid_other_tracks: bool = False,
    kind: str = "PPO",
    name: str = "ppo",
) -> str:
    """One line: the learned policy's a_w on the held-out random tracks against the
    tuned PID's (and LQG's and the preview MPC's, if run), or '' without both.
    ``pid_tuned_elsewhere``: the PID's gains were tuned for another env (another
    weighting, say), ``pid_other_tracks``: on other tracks than PPO trained on, as the
    report's notes say; the line says so too. ``kind`` names the learned policy's
    algorithm (PPO, or an RL Zoo run's SAC, say) in the line, ``name`` its rows."""
    a_w = {  # the means of the report's tables and metrics.json
        r["controller"]: r["mean"]
        for r in result.rows()
        if r["scenario"] == "random" and r["metric"] == "weighted_rms_accel"
    }
    if name not in a_w or "pid" not in a_w:
        return ""
    ratio, half, n = result.paired_ratio(name, "pid", "random", "weighted_rms_accel")
    change = 100 * (1 - ratio)
    pid = "tuned PID"
    if pid_tuned_elsewhere:
        pid = "PID (tuned for another env)"
    elif pid_other_tracks:
        pid = "PID (tuned on other tracks)"
    spread = f"± {100 * half:.1f}, paired 95 %" if n > 1 else "one track: no interval"
    line = (
        f"held-out random tracks: {kind} a_w {a_w[name]:.4f} m/s², {abs(change):.1f} % "
        f"({spread}) {'below' if change >= 0 else 'above'} the "
        f"{pid}'s "
        f"{a_w['pid']:.4f}"
    )
    others = [f"{label} {a_w[name]:.4f}" for name, label in REFERENCES.items() if name in a_w]
    return line + (f" ({', '.join(others)})" if others else "")


if __name__ == "__main__":
    with interrupt_exits(
        "evaluate.py",
        "an evaluation writes its files only once every episode has run, all together, so "
        "none is half written",
    ):
        run_command(main)
