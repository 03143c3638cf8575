"""Train a PPO agent for the quarter-bogie active suspension.

    python train.py --placement secondary [--actuator ideal] [--timesteps N] [--seed S]

Hyperparameters and env arguments per placement and actuator come from
``agents/hyperparams/ppo.yml``; ``--config FILE`` (same layout) overrides it key by key,
so a file may hold only what it changes, e.g. ``default: {learning_rate: 3.0e-4}``. The run
folder (default ``runs/ppo-<placement>-<actuator>[-preview<s>[-err<m>][-off<m>]]``
``[-noise<rms>][-wb|-sperling][-<spectrum>][-<profile>][-v<speed>]-s<seed>/``, the
comfort weighting when not Wk, the spectrum and speed when not FRA 4 at 30 m/s, the
profile CSV's name when trained on one) receives the
model and its VecNormalize statistics, the best model on validation tracks with the
statistics it was validated with, the resolved ``config.yaml``, the command,
``provenance.yaml`` (the code's git commit and the libraries' versions of each training
session), checkpoints (each with its statistics), TensorBoard logs and
``learning_curve.png``:
the episode return and the a_w (ISO 2631-1, or the run's weighting) of training and
validation episodes, with the
tuned PID on the validation tracks for reference (``eval/weighted_rms_accel`` and
``rollout/ep_weighted_rms_accel_mean`` in TensorBoard).
Ctrl-C (or a SIGTERM) saves the current model and statistics and prints how to resume;
``--resume RUN_DIR`` continues a run with its step counter and statistics intact, from
its newest checkpoint if it was killed before it could save.
A run folder is locked while a train.py writes it: another one started meanwhile takes
the next default folder, or is refused the same ``--out`` or ``--resume``. The default
folder is never one where a run started, even one that crashed.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import math
import os
import shlex
import signal
import sys
import threading
import time
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, NoReturn

import numpy as np
import yaml

from agents.cli import (
    HelpFormatter,
    add_profile_start_flag,
    add_weighting_flag,
    check_env_of,
    check_gains_dir,
    check_out_folder,
    disk_failure,
    disk_failures_exit,
    interrupted_by,
    line_flags_unused,
    lost_stops_unsaid,
    set_profile_start,
    step_count,
    writable_or_exit,
)
from agents.ppo import (
    UNPICKLING_ERRORS,
    VALIDATION_SEED,
    checkpoint_steps,
    load_hyperparams,
    load_ppo,
    make_vec_env,
    newest_checkpoint,
    read_config,
    resolve_schedules,
    save_model_and_stats,
    stats_path,
    trained_steps,
    unreadable_stats,
)
from agents.provenance import record_session
from agents.zoo import is_zoo_run
from rail_env.actuators import ACTUATORS
from rail_env.comfort import WEIGHTING_NAMES
from rail_env.envs.core import (
    OBSERVATIONS,
    PREVIEW_ERROR_SPACING,
    check_env_kwargs,
    env_weighting,
)
from rail_env.files import STOP_SIGNALS, atomic_path, run_command, write_text_atomic
from rail_env.model import PLACEMENTS
from rail_env.scenarios import (
    EVAL_SEED_BASE,
    MAX_EPISODES,
    TRACK_KINDS,
    TrackOptions,
    is_profile,
)
from rail_env.tracks import SPECTRA
from rail_env.user_warnings import warnings_said_once

COMFORT_KEY = "episode_weighted_rms_accel"  # a_w over an episode, m/s² (the env's info)
EVERY_CORE = max(1, os.cpu_count() or 1)  # torch threads unless --threads says otherwise
# Options that are the env argument of their name, as given
ENV_AS_GIVEN = ("preview_error", "preview_offset", "sensor_noise", "weighting", "spectrum", "speed")
# Options that define a run (a resumed run takes them from its config.yaml), and the
# defaults of those that have one.
RUN_DEFINING = (
    "placement",
    "actuator",
    "track",
    "observation",
    "preview",
    *ENV_AS_GIVEN,
    "profile_start",
    "n_envs",
    "seed",
    "out",
    "config",
    "eval_episodes",
    "evaluations",
    "gains_dir",
)
NEW_RUN_DEFAULTS = {"actuator": "ideal", "seed": 0, "eval_episodes": 8, "evaluations": 10}


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="train.py",
        description=__doc__.split("\n\n")[0],
        formatter_class=HelpFormatter,
    )
    parser.add_argument(
        "--placement", choices=PLACEMENTS, help="where the actuators act (required unless --resume)"
    )
    parser.add_argument(
        "--actuator", choices=ACTUATORS, default=None, help="actuator model (default: ideal)"
    )
    parser.add_argument(
        "--track",
        default=None,
        help=f"training tracks: one of {list(TRACK_KINDS)} or a profile CSV "
        "(default from the hyperparameter file: random)",
    )
    parser.add_argument(
        "--spectrum",
        choices=SPECTRA,
        default=None,
        help="the random training tracks' spectrum (env spectrum; default from the "
        "hyperparameter file: fra4; refused with other tracks)",
    )
    parser.add_argument(
        "--speed",
        type=float,
        default=None,
        metavar="M_PER_S",
        help="speed over the random, bump and profile training tracks, m/s, at most 160 (env "
        "speed; default 30; refused with mixed tracks, which draw their own, and steps)",
    )
    add_profile_start_flag(parser, "training episode")
    parser.add_argument(
        "--observation", choices=OBSERVATIONS, default=None, help="observation (default sensors)"
    )
    parser.add_argument(
        "--preview",
        type=float,
        default=None,
        metavar="SECONDS",
        help="observe the track this far ahead (env preview_seconds; default 0: no preview)",
    )
    parser.add_argument(
        "--preview-error",
        type=float,
        default=None,
        metavar="M",
        help="the preview as measured: RMS, m, of a level error fixed along the track, white "
        f"on a {PREVIEW_ERROR_SPACING:g} m grid (env preview_error; e.g. 0.0005; default 0: "
        "exact)",
    )
    parser.add_argument(
        "--preview-offset",
        type=float,
        default=None,
        metavar="M",
        help="the preview as measured: RMS, m, of a position error drawn once an episode "
        "(env preview_offset; e.g. 0.5; default 0: exact)",
    )
    parser.add_argument(
        "--sensor-noise",
        type=float,
        default=None,
        metavar="RMS",
        help="train with white noise on the measured observation entries, its RMS in each "
        "entry's scale (env sensor_noise; 0.02: 0.01 m/s² on the coach accelerometer; "
        "default 0: ideal sensors)",
    )
    add_weighting_flag(parser, "")
    parser.add_argument(
        "--timesteps",
        type=step_count,
        default=None,
        help="total env steps (default from the hyperparameter file); PPO trains whole "
        "rollouts of n_envs x n_steps, so it rounds up to the next one",
    )
    parser.add_argument(
        "--n-envs",
        type=int,
        default=None,
        help="envs in the batch (default from the hyperparameter file)",
    )
    parser.add_argument(
        "--seed", type=int, default=None, help="seed of PPO and of the training tracks (default: 0)"
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="run folder (default runs/ppo-<placement>-<actuator>-s<seed>)",
    )
    parser.add_argument(
        "--config",
        type=Path,
        default=None,
        help="YAML hyperparameter file, Zoo-style, overriding agents/hyperparams/ppo.yml key "
        "by key (same sections: default, <placement>, <placement>-<actuator>)",
    )
    parser.add_argument(
        "--resume",
        type=Path,
        default=None,
        help="continue the run in this folder, with its configuration (--timesteps: the new "
        "total; --device, --threads and --no-progress may change too; any other option "
        "only with the run's own value), from its model.zip or, for a run killed before "
        "it could save, its newest checkpoint",
    )
    parser.add_argument(
        "--device",
        default=None,
        help="torch device: cpu, cuda, cuda:1, ... or auto (CUDA where torch has it, else "
        "the CPU, as SB3's auto; config.yaml keeps the device it chose) (default: cpu)",
    )
    parser.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch threads (default: every core; kept in config.yaml, since the count "
        "changes the trained policy). Give each of several trainings run at once its share "
        "(e.g. 1 on 2 cores): oversubscribed, they run many times slower",
    )
    parser.add_argument(
        "--eval-episodes",
        type=int,
        default=None,
        help="validation episodes per evaluation (default: 8)",
    )
    parser.add_argument(
        "--evaluations", type=int, default=None, help="evaluations over the run (default: 10)"
    )
    parser.add_argument(
        "--gains-dir",
        type=Path,
        default=None,
        metavar="DIR",
        help="the PID reference on the validation tracks (learning curve, last line) with "
        "the gains in DIR (python -m agents.tune --config FILE --write-gains --gains-dir "
        "DIR: tuned for a --config of your own bogie or cost) instead of the shipped ones",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    check_out_folder(parser, args)
    check_gains_dir(parser, args)
    # A resumed run is the same experiment: what defines it comes from its config.yaml,
    # and main() checks these against it.
    args.run_defining_given = {
        name: getattr(args, name) for name in RUN_DEFINING if getattr(args, name) is not None
    }
    if args.resume is not None:
        if not (args.resume / "config.yaml").is_file() or resume_point(args.resume) is None:
            # A run's model.zip, checkpoint or checkpoints/ given: name the run folder
            runs = [f for f in args.resume.parents[:2] if (f / "config.yaml").is_file()]
            hint = f"; give its run folder, {runs[0]}" if args.resume.exists() and runs else ""
            if not runs and is_zoo_run(args.resume):
                hint = (
                    ": an RL Zoo log folder, which the Zoo continues (its train -i "
                    "MODEL.zip); evaluate.py --model reads it"
                )
            parser.error(
                f"--resume {args.resume}: not a run folder (it needs config.yaml, and model.zip "
                f"or a checkpoint in checkpoints/){hint}"
            )
    elif args.placement is None:
        parser.error("--placement is required (or --resume RUN_DIR)")
    for name, value in NEW_RUN_DEFAULTS.items():
        if getattr(args, name) is None:
            setattr(args, name, value)
    for name in ("timesteps", "n_envs", "eval_episodes", "evaluations", "threads"):
        value = getattr(args, name)
        if value is not None and value < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {value}")
    if args.eval_episodes > MAX_EPISODES:  # validation envs, one batch
        parser.error(f"--eval-episodes must be at most {MAX_EPISODES}, got {args.eval_episodes}")
    return args


def changes_to_run(given: dict[str, Any], config: dict[str, Any], run_dir: Path) -> list[str]:
    """What each run-defining option in ``given`` (its name, its value) would change in
    a resumed run of ``config``: ``"--placement primary (the run's: 'secondary')"``, and
    nothing for an option that repeats the run's own value, as its command gave it.

    Examples
    --------
    >>> config = {"env": {"placement": "secondary", "actuator": "ideal"}, "seed": 0}
    >>> changes_to_run({"placement": "secondary", "seed": 0}, config, Path("run"))
    []
    >>> changes_to_run({"placement": "both", "n_envs": 8}, config, Path("run"))
    ["--placement both (the run's: 'secondary')", "--n-envs 8 (the run's: not set)"]
    """
    env, validation = config.get("env", {}), config.get("validation", {})
    paths = {"gains_dir": validation.get("pid_gains_dir"), "out": str(run_dir)}
    found = {
        **{name: env.get(name) for name in ("placement", "actuator", "observation")},
        **{name: env.get(name) for name in ENV_AS_GIVEN},
        "track": env.get("track"),
        "preview": env.get("preview_seconds"),
        "profile_start": env.get("profile_start"),
        "n_envs": config.get("n_envs"),
        "seed": config.get("seed"),
        "eval_episodes": validation.get("episodes"),
        "evaluations": validation.get("evaluations"),
        **paths,
    }
    changes = []
    for name, value in given.items():
        flag = f"--{name.replace('_', '-')} {value}"
        if name == "config":  # merged into config.yaml when the run began: not comparable
            changes.append(f"--config {value} (the run's hyperparameters are in its config.yaml)")
            continue
        theirs = found.get(name)
        if name in paths or (name == "track" and is_profile(str(value))):
            same = theirs is not None and Path(value).resolve() == Path(theirs).resolve()
        else:
            same = theirs is not None and value == theirs
        if not same:
            changes.append(f"{flag} (the run's: {'not set' if theirs is None else repr(theirs)})")
    return changes


def resolve(args: argparse.Namespace, command: str) -> dict[str, Any]:
    """The full run configuration from the CLI and the hyperparameter file."""
    hp = load_hyperparams(args.placement, args.actuator, args.config)
    given: dict[str, Any] = {"placement": args.placement, "actuator": args.actuator}
    if args.track is not None:
        given["track"] = args.track
    if args.observation is not None:
        given["observation"] = args.observation
    if args.preview is not None:
        given["preview_seconds"] = args.preview
    for name in ENV_AS_GIVEN:
        if getattr(args, name) is not None:
            given[name] = getattr(args, name)
    env = {**hp.pop("env", {}), **given}
    unused = line_flags_unused(args, str(env.get("track", "mixed")))
    if unused:
        raise ValueError(unused)
    set_profile_start(env, args.profile_start)

    def without_file() -> dict[str, Any]:
        shipped = {**load_hyperparams(args.placement, args.actuator, None).get("env", {})}
        shipped.update(given)
        set_profile_start(shipped, args.profile_start)
        return shipped

    # before any run folder exists, with the env's own messages
    check_env_of(env, args.config, without_file)
    if is_profile(env.get("track", "")):  # found from any folder later
        env["track"] = str(Path(env["track"]).resolve())
    timesteps = args.timesteps or int(hp.pop("n_timesteps", 400_000))
    hp.pop("n_timesteps", None)
    n_envs = args.n_envs or int(hp.pop("n_envs", 16))
    hp.pop("n_envs", None)
    # Env i's tracks come from seed + i: keep them off the validation and evaluation seeds.
    if args.seed < 0 or args.seed + n_envs > VALIDATION_SEED:
        raise ValueError(
            f"--seed {args.seed} with {n_envs} envs would train on track seeds "
            f"{args.seed} to {args.seed + n_envs - 1}; they must lie in [0, {VALIDATION_SEED}) "
            f"(validation tracks use seeds from {VALIDATION_SEED}, evaluation from "
            f"{EVAL_SEED_BASE})"
        )
    config = {
        "algo": "ppo",
        "env": env,
        "n_envs": n_envs,
        "timesteps": timesteps,
        "seed": args.seed,
        "device": args.device or "cpu",
        "threads": args.threads or EVERY_CORE,
        "hyperparams": hp,
        "validation": {
            "seed": VALIDATION_SEED,
            "episodes": args.eval_episodes,
            "evaluations": args.evaluations,
            # the PID reference's gains, if not the shipped ones
            **({"pid_gains_dir": str(args.gains_dir.resolve())} if args.gains_dir else {}),
        },
        "command": command,
    }
    rollout = rollout_steps(config)
    if rollout < 2:  # SB3 asserts it; advantages are normalised over the rollout
        raise ValueError(
            f"a rollout of {n_envs} env x {rollout // n_envs} step is too short: "
            "n_envs x n_steps must be at least 2"
        )
    if rollout > MAX_ROLLOUT_STEPS:  # PPO's buffer holds a whole rollout
        raise ValueError(
            f"a rollout of {n_envs} envs x {rollout // n_envs} steps is {rollout:,} steps, "
            f"more than the {MAX_ROLLOUT_STEPS:,} allowed (PPO keeps a whole rollout in "
            "memory); use fewer --n-envs or a smaller n_steps"
        )
    return config


def check_resumed(config: dict[str, Any]) -> None:
    """ValueError naming the key if a resumed run's config.yaml (edited by hand, say) holds
    a count, seed or validation setting that train.py would not have written."""

    def count(where: dict[str, Any], key: str, label: str, least: int, most: int | None) -> int:
        value = where.get(key)
        if (
            isinstance(value, bool)
            or not isinstance(value, int)
            or value < least
            or (most is not None and value > most)
        ):
            bound = f"from {least:,} to {most:,}" if most is not None else f">= {least}"
            raise ValueError(f"its config.yaml's {label} must be an integer {bound}, got {value!r}")
        return value

    n_envs = count(config, "n_envs", "n_envs", 1, None)
    count(config, "seed", "seed", 0, VALIDATION_SEED - n_envs)  # training tracks below it
    count(config, "timesteps", "timesteps", 1, None)
    if "threads" in config:  # runs from before it was kept have none
        count(config, "threads", "threads", 1, None)
    if not isinstance(config.get("device", "cpu"), str):
        raise ValueError(f"its config.yaml's device must be a name, got {config['device']!r}")
    val = config.get("validation")
    if not isinstance(val, dict):
        raise ValueError(
            "its config.yaml's validation must be the mapping of seed, episodes and "
            f"evaluations that train.py writes, got {val!r}"
        )
    episodes = count(val, "episodes", "validation episodes", 1, MAX_EPISODES)
    # held out from the training tracks (below VALIDATION_SEED) and evaluation's (from
    # EVAL_SEED_BASE), which a hand-edited seed would validate on
    count(val, "seed", "validation seed", VALIDATION_SEED, EVAL_SEED_BASE - episodes)
    count(val, "evaluations", "validation evaluations", 1, None)
    if not isinstance(val.get("pid_gains_dir", ""), str):
        raise ValueError(
            f"its config.yaml's validation pid_gains_dir must be a folder's path, got "
            f"{val['pid_gains_dir']!r}"
        )


def monitor_writer(path: Path, resume: bool, keep_steps: int | None = None) -> Any:
    """SB3's writer of monitor.csv; a resumed run appends to its file (SB3's VecMonitor
    would start it anew), keeping only its first ``keep_steps`` steps' episodes if given
    (a resume from a checkpoint trains the rest again). A file of another layout is kept
    beside, not overwritten."""
    from stable_baselines3.common.monitor import ResultsWriter

    columns = ["r", "l", "t", COMFORT_KEY]
    append = False
    if resume and path.is_file():
        lines = path.read_text(encoding="utf-8").splitlines()
        append = len(lines) >= 2 and lines[1].split(",") == columns
        if not append:
            path.replace(path.with_name("monitor.before-resume.csv"))
        elif keep_steps is not None:
            kept, steps = lines[:2], 0
            for line in lines[2:]:
                try:
                    steps += int(line.split(",")[1])
                except (IndexError, ValueError):  # a line cut short by the kill
                    break
                if steps > keep_steps:
                    break
                kept.append(line)
            write_text_atomic(path, "\n".join(kept) + "\n")
    return ResultsWriter(
        str(path),
        header={"t_start": time.time(), "env_id": "None"},
        extra_keys=tuple(columns[3:]),
        override_existing=not append,
    )


def step_timer(venv: Any) -> Any:
    """Wrap ``venv`` so the seconds spent in its ``step_wait`` are counted (``.seconds``)."""
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class StepTimer(VecEnvWrapper):
        def __init__(self, inner: Any) -> None:
            super().__init__(inner)
            self.seconds = 0.0
            self.steps = 0

        def reset(self) -> Any:
            return self.venv.reset()

        def step_wait(self) -> Any:
            start = time.perf_counter()
            out = self.venv.step_wait()
            self.seconds += time.perf_counter() - start
            self.steps += self.num_envs
            return out

    return StepTimer(venv)


class HyperparameterError(ValueError):
    """PPO could not be built from a run's hyperparameters."""


class DamagedRunError(ValueError):
    """A resumed run's model or statistics file that cannot be read (it is kept)."""


def build(config: dict[str, Any], run_dir: Path, resume: Path | None) -> tuple[Any, Any, Any]:
    """Model, training env and validation env for a run configuration; ``resume``, the
    saved model (with its statistics) a resumed run goes on from.

    Raises
    ------
    HyperparameterError
        If PPO (or torch, building the policy) refuses a hyperparameter's value.
    """
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecEnv, VecMonitor, VecNormalize

    hp = resolve_schedules(copy.deepcopy(config["hyperparams"]))
    normalize = hp.pop("normalize", None)
    monitor = VecMonitor(
        step_timer(make_vec_env(config["env"], config["n_envs"], config["seed"])),
        info_keywords=(COMFORT_KEY,),
    )
    venv: VecEnv = monitor
    val = config["validation"]
    # wrapped like the training env: EvalCallback syncs VecNormalize through the same chain
    eval_venv: VecEnv = VecMonitor(
        step_timer(make_vec_env(config["env"], val["episodes"], val["seed"])),
        info_keywords=(COMFORT_KEY,),
    )
    if normalize:
        norm = normalize if isinstance(normalize, dict) else {}
        if resume is not None and not stats_path(resume).is_file():  # fresh ones would misread
            raise DamagedRunError(
                f"{stats_path(resume)} is missing: the statistics {resume} was trained with "
                "(a resume needs both)"
            )
        if resume is not None:
            stats = stats_path(resume)
            try:
                normalized = VecNormalize.load(str(stats), venv)
            except UNPICKLING_ERRORS as exc:
                raise DamagedRunError(unreadable_stats(stats, exc)) from None
            normalized.training = True
        else:
            normalized = VecNormalize(venv, **norm)
        venv = normalized
        eval_venv = VecNormalize(
            eval_venv,
            training=False,
            norm_reward=False,
            **{k: v for k, v in norm.items() if k not in ("norm_reward",)},
        )
    if resume is not None:
        history = run_dir / "evaluations.npz"
        if history.is_file():
            validation_history(history)  # before anything of the run is rewritten
        try:
            model = load_ppo(
                resume,
                env=venv,
                device=config["device"],
                tensorboard_log=str(run_dir / "tb"),
            )
        except ValueError as exc:
            raise DamagedRunError(str(exc)) from None
    else:
        policy = hp.pop("policy", "MlpPolicy")
        try:
            model = PPO(
                policy,
                venv,
                seed=config["seed"],
                device=config["device"],
                tensorboard_log=str(run_dir / "tb"),
                verbose=0,
                **hp,
            )
        except (ValueError, TypeError, RuntimeError, KeyError, AssertionError) as exc:
            # SB3 checks some combinations with assert (squash_output without use_sde)
            given = {"policy": policy, **config["hyperparams"]}
            raise HyperparameterError(
                f"PPO could not be built from the hyperparameters {given}: "
                f"{type(exc).__name__}: {exc}"
            ) from exc
    # opened last: a run refused above leaves no monitor.csv, and no file open
    monitor.results_writer = monitor_writer(
        run_dir / "monitor.csv",
        resume is not None,
        None if resume is None else checkpoint_steps(resume),  # None for model.zip
    )
    return model, venv, eval_venv


HISTORY_KEYS = ("timesteps", "results", "ep_lengths")


def validation_history(path: Path) -> dict[str, np.ndarray]:
    """A run's ``evaluations.npz`` (its validations so far, which pick the best model);
    :class:`DamagedRunError` if it cannot be read."""
    try:
        if not zipfile.is_zipfile(path):
            raise ValueError("not an .npz archive")
        with np.load(path) as archive:
            history = {key: archive[key] for key in archive.files}
        missing = [key for key in HISTORY_KEYS if key not in history]
        if missing:
            raise ValueError(f"it has no {missing}")
        lengths = {
            len(history[key]) for key in (*HISTORY_KEYS, "weighted_rms_accel") if key in history
        }
        if len(lengths) != 1:
            raise ValueError("its records differ in length")
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise DamagedRunError(
            f"{path}: not a readable validation history ({exc}); it holds the validations "
            "that pick best_model.zip: restore it, or move it away to resume with a new "
            "history (the best model may then be replaced by a later, worse one)"
        ) from None
    return history


def callbacks(
    config: dict[str, Any],
    run_dir: Path,
    eval_venv: Any,
    resume: bool,
    on_evaluation: Callable[[int, float], bool] | None = None,
) -> list[Any]:
    """Validation (best model kept), checkpoints and the training episodes' a_w.
    ``on_evaluation(steps, mean_return)``, if given, is called after each validation;
    training stops when it returns False (a hyperparameter search's pruner)."""
    from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback, EvalCallback

    val = config["validation"]
    # The policy changes only at PPO's updates: no point evaluating or checkpointing
    # more often than once a rollout (a tiny --timesteps would otherwise evaluate at
    # every step of the first rollout, for minutes).
    rollout = rollout_steps(config)
    every = max(rollout, config["timesteps"] // val["evaluations"])  # env steps apart

    class SeededEvalCallback(EvalCallback):
        """Evaluate every ``every`` steps of the whole run (a resumed run keeps the
        schedule), always on the same validation tracks (fair model selection). Also
        keeps each validation episode's a_w (``weighted_rms_accel`` in evaluations.npz,
        ``eval/weighted_rms_accel`` in TensorBoard). The episodes are recorded here and
        evaluations.npz written atomically: SB3's own ``log_path`` writes it in place."""

        next_at: int | None = None
        comfort: list[list[float]]
        _episodes: list[tuple[float, int, float]]  # return, length, a_w

        def _log_success_callback(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
            super()._log_success_callback(locals_, globals_)
            info = locals_["info"]
            if locals_["done"] and "episode" in info:  # VecMonitor's record of the episode
                a_w = float(info.get(COMFORT_KEY, math.nan))
                self._episodes.append((info["episode"]["r"], info["episode"]["l"], a_w))
                if len(self._episodes) == self.n_eval_episodes:  # before SB3's dump
                    comfort = [e[2] for e in self._episodes]
                    self.logger.record("eval/weighted_rms_accel", np.mean(comfort))

        def _on_step(self) -> bool:
            if self.next_at is None:
                self.next_at = (self.num_timesteps // every + 1) * every
            if self.num_timesteps < self.next_at:
                return True
            self.next_at += every
            self.eval_env.seed(val["seed"])
            self._episodes = []
            going_on = super()._on_step()  # eval_freq = 1: evaluates now
            self.evaluations_timesteps.append(self.num_timesteps)
            self.evaluations_results.append([e[0] for e in self._episodes])
            self.evaluations_length.append([e[1] for e in self._episodes])
            self.comfort.append([e[2] for e in self._episodes])
            save_evaluations(
                run_dir / "evaluations.npz",
                timesteps=self.evaluations_timesteps,
                results=self.evaluations_results,
                ep_lengths=self.evaluations_length,
                weighted_rms_accel=self.comfort,
            )
            if on_evaluation is not None:
                mean_return = float(np.mean(self.evaluations_results[-1]))
                going_on = on_evaluation(self.num_timesteps, mean_return) and going_on
            return going_on

    class TrainingComfort(BaseCallback):
        """The training episodes' a_w in TensorBoard (``rollout/ep_weighted_rms_accel_mean``,
        over the last 100 episodes, as SB3's ``ep_rew_mean``)."""

        def _on_step(self) -> bool:
            return True

        def _on_rollout_end(self) -> None:
            buffer = self.model.ep_info_buffer or ()
            values = [ep[COMFORT_KEY] for ep in buffer if COMFORT_KEY in ep]
            if values:
                self.logger.record("rollout/ep_weighted_rms_accel_mean", float(np.mean(values)))

    class SaveBest(BaseCallback):
        """The new best model with the statistics it was just validated with (SB3's own
        save keeps the model only, and not atomically)."""

        def _on_step(self) -> bool:
            save_model_and_stats(self.model, self.model.get_env(), run_dir / "best_model.zip")
            return True

    class PairedCheckpoints(CheckpointCallback):
        """SB3's checkpoints (same names and schedule), each model renamed into place
        together with its statistics."""

        def _on_step(self) -> bool:
            if self.n_calls % self.save_freq == 0:
                path = Path(self._checkpoint_path(extension="zip"))
                save_model_and_stats(self.model, self.model.get_env(), path)
            return True

    evaluation = SeededEvalCallback(
        eval_venv,
        callback_on_new_best=SaveBest(),
        n_eval_episodes=val["episodes"],
        eval_freq=1,
        deterministic=True,
        verbose=0,
    )
    evaluation.comfort = []
    per_env = max(rollout, config["timesteps"]) // config["n_envs"]
    previous = run_dir / "evaluations.npz"
    if resume and previous.is_file():  # a resumed run keeps its history and best score
        ev = validation_history(previous)
        evaluation.evaluations_timesteps = list(ev["timesteps"])
        evaluation.evaluations_results = [list(r) for r in ev["results"]]
        evaluation.evaluations_length = [list(r) for r in ev["ep_lengths"]]
        if "weighted_rms_accel" in ev:
            evaluation.comfort = [list(r) for r in ev["weighted_rms_accel"]]
        else:  # a run from before a_w was kept
            evaluation.comfort = [[math.nan] * val["episodes"] for _ in ev["timesteps"]]
        if len(ev["results"]):
            evaluation.best_mean_reward = float(np.max(np.mean(ev["results"], axis=1)))
    checkpoint = PairedCheckpoints(
        save_freq=max(rollout // config["n_envs"], per_env // 5),
        save_path=str(run_dir / "checkpoints"),
        name_prefix="ppo",
    )
    return [evaluation, checkpoint, TrainingComfort()]


def rollout_steps(config: dict[str, Any]) -> int:
    """Env steps in one PPO rollout (``n_steps`` per env, SB3's default if unset)."""
    import inspect

    from stable_baselines3 import PPO

    default = inspect.signature(PPO).parameters["n_steps"].default
    return int(config["hyperparams"].get("n_steps", default)) * config["n_envs"]


def save_evaluations(path: Path, **arrays: Any) -> None:
    """evaluations.npz with our keys beside SB3's, written atomically."""
    with atomic_path(path) as tmp:
        with tmp.open("wb") as handle:
            stored: dict[str, Any] = {k: np.asarray(v) for k, v in arrays.items()}
            np.savez(handle, **stored)


def _raised_by_interrupt(exc: BaseException) -> bool:
    """Whether ``exc`` came of a KeyboardInterrupt: one in its chain of causes."""
    seen: set[int] = set()
    link: BaseException | None = exc
    while link is not None and id(link) not in seen:
        if isinstance(link, KeyboardInterrupt):
            return True
        seen.add(id(link))
        link = link.__cause__ or link.__context__
    return False


class _Interrupt:
    """Ctrl-C, or a SIGTERM (``kill``, ``timeout``, a batch scheduler's stop), that cannot
    be lost: the handler records the request before raising KeyboardInterrupt, and
    :meth:`callback` stops ``learn`` at the next step if the exception was swallowed on
    the way (e.g. raised inside a C callback). Either way the run is saved."""

    def __init__(self) -> None:
        self.requested = False
        self.signum = int(signal.SIGINT)  # a KeyboardInterrupt raised elsewhere is Ctrl-C

    def _handler(self, signum: int, frame: Any) -> None:
        self.requested, self.signum = True, signum
        raise KeyboardInterrupt

    @contextlib.contextmanager
    def installed(self) -> Iterator[None]:
        """Our handler while training (main thread only), then the previous ones."""
        if threading.current_thread() is not threading.main_thread():
            yield
            return
        previous = {signum: signal.signal(signum, self._handler) for signum in STOP_SIGNALS}
        try:
            with lost_stops_unsaid(lambda: self.requested):  # kept: callback() stops
                yield
        finally:
            for signum, handler in previous.items():
                signal.signal(signum, handler)

    def callback(self) -> Any:
        from stable_baselines3.common.callbacks import BaseCallback

        owner = self

        class StopOnInterrupt(BaseCallback):
            def _on_step(self) -> bool:
                return not owner.requested

        return StopOnInterrupt()


def validation_reference(config: dict[str, Any], run_dir: Path) -> dict[str, Any] | None:
    """The tuned PID (the paper's proposal; with ``--gains-dir``'s gains if the run has
    one) on the validation tracks: its mean a_w and return, the learning curve's
    reference lines. Kept in the run folder (``validation_reference.json``) with the
    PID's gains and how the run's env differs from the one they were tuned on, and run
    again when the gains have changed since (re-tuned); None if no PID can be made for
    the env."""
    import json
    import warnings

    import gymnasium as gym

    from agents.base import (
        env_description,
        gains_from,
        make_tuned_controller,
        observation_for,
        other_tracks_note,
        running_gains,
        tuned_on_other_tracks,
    )
    from agents.pid import PIDController
    from agents.rollout import run_episodes
    from rail_env.user_warnings import UnitWarning

    val = config["validation"]
    kw = {**config["env"], "observation": observation_for("pid")}
    with warnings.catch_warnings(record=True) as caught:  # e.g. gains tuned for other weights
        warnings.simplefilter("always")
        try:
            env = gym.make("QuarterBogie-v0", **kw)
            folder = val.get("pid_gains_dir")
            given = gains_from(folder, "pid", env_description(env)[0])
            if folder and given.path is None:
                warnings.warn(  # caught: a note below, kept with the reference
                    f"no PID gains for the case in {folder}; the shipped ones run", stacklevel=2
                )
            pid = make_tuned_controller("pid", env, given)
            assert isinstance(pid, PIDController)
            if given.path is not None:  # from --gains-dir: whether they fit is in their file
                pid.tuned_elsewhere = given.tuned_elsewhere
        except ValueError as exc:  # the run trains on; it only lacks the reference line
            print(
                f"train.py: note: no PID reference on the validation tracks: {exc}", file=sys.stderr
            )
            return None
    gains = json.loads(json.dumps(pid.gains_dict()))  # as the file keeps them
    # the tracks the gains were tuned on, if not the run's: the line would flatter PPO
    record = running_gains("pid", pid.config, given)
    tuned_env = (record or {}).get("env")
    other = tuned_on_other_tracks(tuned_env, config["env"]) if isinstance(tuned_env, dict) else None
    other_tracks = other[0] if other else None
    path = run_dir / "validation_reference.json"
    if path.is_file():
        try:
            kept = json.loads(path.read_text(encoding="utf-8"))
            figures = kept["pid"]
            if (
                all(isinstance(figures[k], int | float) for k in ("weighted_rms_accel", "return"))
                and figures.get("gains") == gains
                and figures.get("tuned_elsewhere") == pid.tuned_elsewhere
                and figures.get("tuned_on_other_tracks") == other_tracks
            ):
                return dict(kept)
        except (ValueError, KeyError, TypeError):
            pass  # damaged: it is only a cache of the PID's run below, so run it again
    for w in [w for w in caught if issubclass(w.category, UnitWarning)]:  # the run's, not the PID's
        caught.remove(w)
        warnings.showwarning(w.message, w.category, w.filename, w.lineno)
    for note in caught:  # gains tuned for another bogie or cost, say: the line misleads
        print(f"train.py: note: the PID reference: {note.message}", file=sys.stderr)
    if record is not None and other_tracks:
        compare = f"evaluate.py --model {shlex.quote(str(run_dir))} --gains-dir DIR"
        told, _ = other_tracks_note([record], config["env"], config["command"], compare)
        print(f"train.py: note: the PID reference: {told}", file=sys.stderr)
    # the validation env's first episodes: env i seeded seed + i, as EvalCallback seeds it
    ep = run_episodes(pid, kw, [val["seed"] + i for i in range(val["episodes"])], dense=False)
    reference = {
        "pid": {
            "weighted_rms_accel": float(ep.weighted_rms_accel().mean()),
            "return": float(ep.returns.mean()),
            "notes": [str(w.message) for w in caught],
            "gains": gains,
            "tuned_elsewhere": pid.tuned_elsewhere,
            "tuned_on_other_tracks": other_tracks,
        }
    }
    write_text_atomic(path, json.dumps(reference, indent=1) + "\n")
    return reference


def plot_learning_curve(run_dir: Path) -> None:
    """Episode return and a_w over training: training episodes, validation tracks and
    the tuned PID on those tracks."""
    import json

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax_aw) = plt.subplots(2, 1, figsize=(7, 7), sharex=True)
    monitor = run_dir / "monitor.csv"
    lines = monitor.read_text(encoding="utf-8").splitlines() if monitor.is_file() else []
    if len(lines) > 2:  # header + episodes
        data = np.genfromtxt(monitor, delimiter=",", skip_header=1, names=True)
        data = np.atleast_1d(data)
        steps = np.cumsum(data["l"])
        ax.plot(steps, data["r"], ".", ms=2, alpha=0.4, label="training episodes (exploring)")
        if COMFORT_KEY in (data.dtype.names or ()):
            ax_aw.plot(
                steps,
                data[COMFORT_KEY],
                ".",
                ms=2,
                alpha=0.4,
                label="training episodes (exploring)",
            )
    evaluations = run_dir / "evaluations.npz"
    if evaluations.is_file():
        ev = dict(np.load(evaluations))
        # in step order: a resume from a checkpoint validates some steps' models again
        order = np.argsort(ev["timesteps"], kind="stable")
        ev = {key: value[order] for key, value in ev.items()}
        mean, std = ev["results"].mean(axis=1), ev["results"].std(axis=1)
        ax.errorbar(
            ev["timesteps"], mean, yerr=std, marker="o", label="validation tracks (deterministic)"
        )
        if "weighted_rms_accel" in ev and np.isfinite(ev["weighted_rms_accel"]).any():
            a_w = ev["weighted_rms_accel"]
            ax_aw.errorbar(
                ev["timesteps"],
                a_w.mean(axis=1),
                yerr=a_w.std(axis=1),
                marker="o",
                label="validation tracks (deterministic)",
            )
    reference = run_dir / "validation_reference.json"
    if reference.is_file():
        pid = json.loads(reference.read_text(encoding="utf-8"))["pid"]
        label = f"{pid_label(pid)}, validation tracks"
        ax.axhline(pid["return"], color="k", ls="--", lw=1, label=label)
        ax_aw.axhline(pid["weighted_rms_accel"], color="k", ls="--", lw=1, label=label)
    ax.set_ylabel("episode return")
    weighting = env_weighting(read_run_env(run_dir))
    ax_aw.set_ylabel(f"a_w, {WEIGHTING_NAMES[weighting]} (m/s²)")
    ax_aw.set_xlabel("env steps")
    ax.set_title(run_dir.name)
    for a in (ax, ax_aw):
        a.grid(alpha=0.3)
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(run_dir / "learning_curve.png") as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


# Steps in one rollout, at most: PPO's buffer holds them all (observations, actions,
# values, returns, in float32). The defaults are 16 x 1024.
MAX_ROLLOUT_STEPS = 16 * 1024 * 1024

LOCK_NAME = ".train.lock"  # held by the train.py that writes the folder
# What a run writes into its folder: a new run must not overwrite or mix with them.
RUN_FILES = (
    "config.yaml",
    "command.txt",
    "provenance.yaml",
    "monitor.csv",
    "validation_reference.json",
    "evaluations.npz",
    "best_model.zip",
    "best_vecnormalize.pkl",
    "checkpoints",
    "tb",
    "learning_curve.png",
    "timing.yaml",
    "model.zip",
    "vecnormalize.pkl",
)


def resume_point(run_dir: Path) -> Path | None:
    """The model a resume of ``run_dir`` goes on from: its ``model.zip`` (saved when a
    session ends or is stopped), or its newest checkpoint where that is further on: a
    run killed before it could save (SIGKILL, the out-of-memory killer, a power cut, a
    machine's time limit) has only its checkpoints. None if it has neither."""
    final, newest = run_dir / "model.zip", newest_checkpoint(run_dir)
    if newest is None:
        return final if final.is_file() else None
    if final.is_file():
        try:
            if trained_steps(final) >= (checkpoint_steps(newest) or 0):
                return final
        except ValueError:  # an unreadable model.zip: build() says so when it loads it
            return final
    return newest


def earlier_run_files(folder: Path) -> list[str]:
    """The files (and folders) of :data:`RUN_FILES` that ``folder`` holds already."""
    return [name for name in RUN_FILES if (folder / name).exists()]


def claim(run_dir: Path, held: contextlib.ExitStack) -> bool:
    """Lock ``run_dir`` for this process until ``held`` closes; False if another
    train.py holds it. The operating system drops the lock when a process ends, however
    it ends, so a crashed run leaves none behind, only its empty lock file; a run that
    ends removes its own. (No locking where fcntl is missing.)"""
    try:
        import fcntl
    except ImportError:
        return True
    path = run_dir / LOCK_NAME
    with contextlib.ExitStack() as attempt:
        handle = attempt.enter_context(path.open("a", encoding="utf-8"))
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return False
        attempt.callback(path.unlink, missing_ok=True)  # before the handle closes
        held.push(attempt.pop_all())
    return True


def in_use(run_dir: Path, instead: str) -> NoReturn:
    print(
        f"train.py: error: {run_dir} is in use: another train.py is writing it; wait for it "
        f"to end, or {instead}",
        file=sys.stderr,
    )
    raise SystemExit(2)


def new_run_dir(
    args: argparse.Namespace, env: dict[str, Any], held: contextlib.ExitStack
) -> tuple[Path, bool]:
    """The folder of a new run, claimed (:func:`claim`), and whether it is new. Never one
    that holds a trained model, or that another train.py is writing (a run writes its
    model.zip only at the end); by default not one where a run started either (its
    config.yaml: a run that crashed leaves its checkpoints there), and not, with
    ``--out``, one that holds any other run's files (:data:`RUN_FILES`)."""
    if args.out is not None:
        if (args.out / "model.zip").exists():
            print(
                f"train.py: error: {args.out} already holds a trained model; continue it with "
                f"--resume {shlex.quote(str(args.out))} or choose another --out",
                file=sys.stderr,
            )
            raise SystemExit(2)
        created = not args.out.exists()
        writable_or_exit("train.py", args.out, "--out")
        if not claim(args.out, held):
            in_use(args.out, "choose another --out")
        earlier = earlier_run_files(args.out)
        if earlier:  # a run that crashed, say: its config and checkpoints would mix with ours
            print(
                f"train.py: error: {args.out} holds an earlier run's files ({', '.join(earlier)})"
                " that a new run would overwrite or mix with; choose another --out, or move "
                "them away",
                file=sys.stderr,
            )
            raise SystemExit(2)
        return args.out, created
    preview = env.get("preview_seconds") or 0
    noise = env.get("sensor_noise") or 0
    name = f"ppo-{env['placement']}-{env['actuator']}" + (f"-preview{preview:g}" if preview else "")
    for key, label in (("preview_error", "err"), ("preview_offset", "off")):
        if env.get(key):
            name += f"-{label}{env[key]:g}"
    if noise:  # a dict of RMS by entry (from a --config) is named by its largest
        name += f"-noise{max(noise.values()) if isinstance(noise, dict) else noise:g}"
    if env_weighting(env) != env_weighting({}):  # another comfort term than the default
        name += f"-{env['weighting'].lower()}"
    line = TrackOptions()  # another line than the default's: FRA 4 at 30 m/s
    if env.get("spectrum", line.spectrum) != line.spectrum:
        name += f"-{env['spectrum']}"
    if is_profile(env.get("track", "")):
        name += f"-{Path(env['track']).stem}"
    if env.get("speed", line.speed) != line.speed:
        name += f"-v{env['speed']:g}"
    base = Path("runs") / f"{name}-s{args.seed}"
    run_dir, k = base, 1
    while True:  # keep earlier runs, crashed ones and running ones: base-2, base-3, ...
        if not earlier_run_files(run_dir):
            created = not run_dir.exists()
            writable_or_exit("train.py", run_dir, "the run folder")
            if claim(run_dir, held):
                return run_dir, created
        k += 1
        run_dir = base.with_name(f"{base.name}-{k}")


def check_device(device: str, what: str = "--device") -> str:
    """``device``, or for ``auto`` the device SB3 would choose; a usage error (exit 2)
    unless torch can compute on it here: SB3 would fall back to the CPU without a word
    where CUDA is missing, and config.yaml would say cuda."""
    import torch

    if device == "auto":  # named in config.yaml as the device it chose
        from stable_baselines3.common.utils import get_device

        device = str(get_device("auto"))

    try:
        torch.device(device)
    except RuntimeError:
        print(
            f"train.py: error: unknown {what} {device!r}; e.g. cpu, cuda, cuda:1 or auto",
            file=sys.stderr,
        )
        raise SystemExit(2) from None
    try:
        (torch.zeros(1, device=device) + 1).cpu()
    except (RuntimeError, AssertionError, NotImplementedError) as exc:
        reason = str(exc).splitlines()[0][:120]
        print(
            f"train.py: error: {what} {device!r} cannot run here ({reason}); "
            "use --device cpu (everything here runs on the CPU)",
            file=sys.stderr,
        )
        raise SystemExit(2) from None
    return device


def main(
    argv: list[str] | None = None, on_evaluation: Callable[[int, float], bool] | None = None
) -> Path:
    """Train as the command line says and return the run folder; ``on_evaluation``, for
    callers in Python, as in :func:`callbacks`. The run folder is locked while it runs."""
    with warnings_said_once("train.py"), contextlib.ExitStack() as held:
        return _train(argv, on_evaluation, held)


def _train(
    argv: list[str] | None,
    on_evaluation: Callable[[int, float], bool] | None,
    held: contextlib.ExitStack,
) -> Path:
    args = parse_args(argv)
    import torch

    if args.device is not None:
        args.device = check_device(args.device)

    command = "python train.py " + shlex.join(sys.argv[1:] if argv is None else argv)
    new_folder = False
    if args.resume is not None:
        run_dir = args.resume
        try:
            config = read_config(run_dir)
            check_env_kwargs(**config["env"])  # a training profile moved away, say
            check_resumed(config)
        except (ValueError, TypeError) as exc:
            print(f"train.py: error: --resume {run_dir}: {exc}", file=sys.stderr)
            raise SystemExit(2) from None
        changed = changes_to_run(args.run_defining_given, config, run_dir)
        if changed:
            print(
                f"train.py: error: --resume continues {run_dir} with its own configuration, "
                f"which {'; '.join(changed)} would change (start a new run for that)",
                file=sys.stderr,
            )
            raise SystemExit(2)
        writable_or_exit("train.py", run_dir, "--resume")  # before the lock file is made
        if not claim(run_dir, held):
            in_use(run_dir, "stop it first (it saves on Ctrl-C)")
        if args.timesteps is not None:
            config["timesteps"] = args.timesteps
        if args.device is not None:
            config["device"] = args.device
        else:  # the run's own device, which this machine may not have
            config["device"] = check_device(str(config["device"]), "the run's device")
        if args.threads is not None:
            config["threads"] = args.threads
        config.setdefault("resumed", []).append(command)
    else:
        try:
            config = resolve(args, command)
        except (ValueError, TypeError) as exc:  # bad track, config file, env argument
            print(f"train.py: error: {exc}", file=sys.stderr)
            raise SystemExit(2) from None
        run_dir, new_folder = new_run_dir(args, config["env"], held)
    # The thread count changes torch's floating-point order, hence the policy: it is kept
    # with the run (a resume goes on with it; runs from before it was kept: every core).
    config.setdefault("threads", EVERY_CORE)
    if config["threads"] > EVERY_CORE:
        print(
            f"train.py: note: {config['threads']} torch threads on {EVERY_CORE} "
            f"core{'s' if EVERY_CORE > 1 else ''}: oversubscribed, they run slower than one "
            "a core",
            file=sys.stderr,
        )
    torch.set_num_threads(config["threads"])
    try:
        # Found again, now under the run's lock: a train.py that held the run until the
        # argument check may have saved since.
        start_from = None if args.resume is None else resume_point(run_dir)
        if start_from is not None and start_from.name != "model.zip":
            print(
                f"train.py: note: {run_dir} did not save when it last stopped (killed, say): "
                f"it goes on from its newest checkpoint, {start_from} "
                f"({checkpoint_steps(start_from):,} steps); what it trained after it is trained "
                "again",
                file=sys.stderr,
            )
        model, venv, eval_venv = build(config, run_dir, resume=start_from)
    except (HyperparameterError, DamagedRunError) as exc:  # a new run's settings, a resume's files
        if args.resume is None:
            (run_dir / "monitor.csv").unlink(missing_ok=True)  # nothing else is written yet
            if new_folder and {p.name for p in run_dir.iterdir()} <= {LOCK_NAME}:
                (run_dir / LOCK_NAME).unlink(missing_ok=True)
                run_dir.rmdir()
        print(f"train.py: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    # monitor.csv's file closed however this ends (tune_ppo.py runs many in one process)
    held.callback(eval_venv.close)
    held.callback(venv.close)
    remaining = config["timesteps"] - model.num_timesteps
    if remaining <= 0:  # a resumed run at its total: leave the folder as it is
        print(
            f"{run_dir} is already at {model.num_timesteps} of {config['timesteps']} steps: "
            "nothing to train (--timesteps sets a new total)",
            file=sys.stderr,
        )
        return run_dir

    def kept_on_disk() -> str:  # after a disk failure: what the run can go on from
        point = resume_point(run_dir)
        if point is None:
            return (  # its other files make --out refuse it: a new run mixes with none
                f"no model of {run_dir} was saved yet: once there is room, remove it and "
                "train again, or train with another --out"
            )
        return (
            f"{point} is kept: once there is room, python train.py --resume "
            f"{shlex.quote(str(run_dir))} goes on from it"
        )

    # From here on a full or read-only disk is one line, not a traceback (the lock is
    # released after it: the stack unwinds in reverse)
    held.enter_context(disk_failures_exit("train.py", run_dir, kept_on_disk))
    write_text_atomic(run_dir / "config.yaml", yaml.safe_dump(config, sort_keys=False))
    write_text_atomic(
        run_dir / "command.txt", "\n".join([config["command"], *config.get("resumed", [])]) + "\n"
    )
    record_session(run_dir / "provenance.yaml", command)  # which code trains it, this time
    validation_reference(config, run_dir)
    rollout = rollout_steps(config)
    whole = -(-remaining // rollout) * rollout  # SB3 stops only at the end of a rollout
    if whole != remaining:
        short = " (less than one rollout)" if remaining < rollout else ""
        print(
            f"PPO trains in whole rollouts ({config['n_envs']} envs x "
            f"{rollout // config['n_envs']} steps): {whole:,} steps for the "
            f"{remaining:,} asked{short}",
            file=sys.stderr,
        )
    rollouts = -(-config["timesteps"] // rollout)
    if config["validation"]["evaluations"] > rollouts:  # callbacks() validates once a rollout
        print(
            f"train.py: note: {config['validation']['evaluations']:,} evaluations asked, but "
            f"the run has {rollouts:,} rollout{'s' if rollouts > 1 else ''} and validates "
            "once a rollout at most, since the policy changes only at PPO's updates",
            file=sys.stderr,
        )
    start, start_steps = time.perf_counter(), model.num_timesteps
    interrupt = _Interrupt()
    try:
        try:
            with interrupt.installed():
                model.learn(
                    # what will run: the progress bar's total and a "lin_" schedule's end
                    total_timesteps=whole,
                    callback=[
                        *callbacks(
                            config, run_dir, eval_venv, args.resume is not None, on_evaluation
                        ),
                        interrupt.callback(),
                    ],
                    reset_num_timesteps=args.resume is None,
                    progress_bar=not args.no_progress,
                    tb_log_name="ppo",
                )
        except Exception as exc:
            if not (interrupt.requested and _raised_by_interrupt(exc)):
                raise
            # The stop's KeyboardInterrupt, raised inside a compiled (numba) call, came
            # out as the error it caused (a SystemError): a stop still, to be saved.
            raise KeyboardInterrupt from exc
        if interrupt.requested:
            raise KeyboardInterrupt
    except KeyboardInterrupt:
        save_model_and_stats(model, venv, run_dir / "model.zip")
        plot_learning_curve(run_dir)
        by = interrupted_by(interrupt.signum)
        print(
            f"\ninterrupted{by} at {model.num_timesteps} steps; saved {run_dir / 'model.zip'} and "
            f"its statistics. Resume with:\n  python train.py --resume {shlex.quote(str(run_dir))}",
            file=sys.stderr,
        )
        raise SystemExit(128 + interrupt.signum) from None  # 130 for Ctrl-C, as shells say
    except Exception as exc:  # the traceback follows; say what is kept
        if disk_failure(exc) is not None:  # one line instead, from disk_failures_exit
            raise
        kept = resume_point(run_dir)
        then = (
            f"python train.py --resume {shlex.quote(str(run_dir))} goes on from {kept}, once "
            "the cause is mended"
            if kept is not None
            else "no model of it was saved yet"
        )
        print(
            f"\ntrain.py: the training stopped on an error at {model.num_timesteps:,} steps; "
            f"{then}",
            file=sys.stderr,
        )
        raise
    save_model_and_stats(model, venv, run_dir / "model.zip")
    plot_learning_curve(run_dir)
    seconds = time.perf_counter() - start
    trained = model.num_timesteps - start_steps
    timer = _timer(venv)
    timing = {
        "seconds": round(seconds, 2),
        "steps": trained,
        "steps_per_second": round(trained / max(seconds, 1e-9), 1),
        "env_step_seconds": round(timer.seconds, 2),
        "env_steps_per_second": round(timer.steps / max(timer.seconds, 1e-9), 1),
    }
    write_text_atomic(run_dir / "timing.yaml", yaml.safe_dump(timing, sort_keys=False))
    print(
        f"trained {trained} steps in {seconds:.0f} s "
        f"({timing['steps_per_second']:.0f} steps/s; {timer.seconds:.1f} s = "
        f"{100 * timer.seconds / max(seconds, 1e-9):.0f} % in the env's step); "
        f"run folder: {run_dir}" + (f" ({model.num_timesteps} steps in all)" if start_steps else "")
    )
    comfort = validation_summary(run_dir)
    if comfort:
        print(comfort)
    print(
        f"to compare it with the baselines on held-out tracks: python evaluate.py "
        f"{shlex.quote(str(run_dir))}"
    )
    return run_dir


def validation_summary(run_dir: Path) -> str:
    """The validation a_w of the last evaluation and of the best model (best in return,
    as EvalCallback keeps it) against the tuned PID's on the same tracks, or ''."""
    import json

    evaluations, reference = run_dir / "evaluations.npz", run_dir / "validation_reference.json"
    if not (evaluations.is_file() and reference.is_file()):
        return ""
    ev = np.load(evaluations)
    if "weighted_rms_accel" not in ev or not len(ev["weighted_rms_accel"]):
        return ""
    last = float(np.mean(ev["weighted_rms_accel"][-1]))
    best = int(np.argmax(np.mean(ev["results"], axis=1)))  # the first of equals, as SB3
    best_a_w = float(np.mean(ev["weighted_rms_accel"][best]))
    figures = json.loads(reference.read_text(encoding="utf-8"))["pid"]
    pid = figures["weighted_rms_accel"]
    elsewhere = list(figures.get("tuned_elsewhere") or [])
    tracks = figures.get("tuned_on_other_tracks")
    if tracks:  # after the label "PID tuned on other tracks", or another env's differences
        elsewhere.append(f"and on {tracks}" if elsewhere else str(tracks))
    caveat = f" ({'; '.join(elsewhere)})" if elsewhere else ""
    change = 100 * (best_a_w / pid - 1)
    weighting = env_weighting(read_run_env(run_dir))
    # a_w on B(f) or Wb is not ISO's a_w: said, as the learning curve's axis says it
    named = "" if weighting == env_weighting({}) else f" ({WEIGHTING_NAMES[weighting]})"
    return (
        f"validation tracks: a_w{named} {last:.4f} m/s² at the last evaluation, {best_a_w:.4f} for "
        f"the best model ({int(ev['timesteps'][best]):,} steps; the one evaluate.py loads), "
        f"the {pid_label(figures)}{caveat} {pid:.4f} (the best {abs(change):.1f} % "
        f"{'above' if change > 0 else 'below'} it)"
    )


def read_run_env(run_dir: Path) -> dict[str, Any]:
    """The env kwargs of ``run_dir``'s config.yaml, or {} where it has none yet."""
    config_file = run_dir / "config.yaml"
    if not config_file.is_file():
        return {}
    return dict(yaml.safe_load(config_file.read_text(encoding="utf-8")).get("env") or {})


def pid_label(figures: dict[str, Any]) -> str:
    """What the PID of ``validation_reference.json``'s ``figures`` is: tuned, or tuned
    for another env than the run's (another bogie or cost, say), or on other tracks."""
    if figures.get("tuned_elsewhere"):
        return "PID tuned for another env"
    return "PID tuned on other tracks" if figures.get("tuned_on_other_tracks") else "tuned PID"


def _timer(venv: Any) -> Any:
    while type(venv).__name__ != "StepTimer":
        venv = venv.venv
    return venv


if __name__ == "__main__":
    run_command(main)
