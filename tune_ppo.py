"""Search PPO's hyperparameters for one case with Optuna, as the RL Zoo's ``--optimize``.

    python tune_ppo.py --placement secondary [--actuator ideal] [--trials 20]
        [--timesteps 500000] [--config FILE] [--seed 0] [--threads N]
        [--objective return|a_w] [--out DIR] [--storage URL] [--study NAME]

Each trial is a train.py run (its own run folder under ``--out``) with sampled
hyperparameters on top of the case's in ``agents/hyperparams/ppo.yml`` (and
``--config``'s). Every trial trains with the same seed, so on the same training tracks,
and is scored on train.py's validation tracks (seeds from ``VALIDATION_SEED``) by the
model train.py keeps (the best in mean validation return): by that return, or with
``--objective a_w`` by that model's ISO 2631-1 weighted RMS coach acceleration. PPO
still learns the env's reward either way; the two disagree, since a lower a_w costs
force. The held-out evaluation seeds are never used, so ``evaluate.py`` still compares
on tracks the search has not seen. A median pruner stops a trial whose score falls
below the median of the earlier trials' at the same evaluation.

The case's own settings are the study's first trial, so the search shows whether
it beat them (where the space holds them; a note names those it lacks).
``<out>/best.yml`` receives the best trial's full hyperparameters as a ``--config``
file, the budget left at the case's default:
``python train.py --placement secondary --config <out>/best.yml``. ``<out>/trials.csv``
lists every trial. A trial's budget is short of a full run's, so the search favours
settings that learn fast; train the best with several seeds before believing it.

The study is kept in ``<out>/study.db`` (SQLite; ``--storage`` takes any Optuna URL):
the same command continues it after a Ctrl-C, and several processes given the same
``--out`` (or ``--storage`` and ``--study``), each with ``--threads`` its share of the
cores, share it and stop once it has ``--trials`` finished trials in all (each worker
may finish one more). The sampler is seeded with ``--seed`` in the process that starts
the study; a process that joins one with trials in it samples from a seed of its own
(with the same seed, two workers would sample the same settings). Start the second a
few seconds after the first.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import csv
import functools
import hashlib
import io
import json
import shlex
import signal
import sys
from pathlib import Path
from typing import Any

import numpy as np
import optuna
import yaml

import train
from agents.cli import (
    DiskFailure,
    HelpFormatter,
    check_out_folder,
    disk_failures_exit,
    step_count,
    thread_disk_failures_said,
    writable_or_exit,
)
from agents.ppo import load_hyperparams
from agents.tune import (
    fail_dead_trials,
    mark_worker,
    open_study,
    optimize_shared,
    say_full,
    stop_when_full,
)
from rail_env.actuators import ACTUATORS
from rail_env.envs.core import check_env_kwargs
from rail_env.files import run_command, sigterm_as_interrupt, write_text_atomic
from rail_env.model import PLACEMENTS
from rail_env.user_warnings import warnings_said_once

# The search space. Sizes are powers of two, so every batch divides every rollout.
CHOICES: dict[str, list[Any]] = {
    "n_envs": [8, 16, 32],
    "n_steps": [256, 512, 1024, 2048],
    "batch_size": [256, 512, 1024, 2048],
    "n_epochs": [5, 10, 20],
    "gamma": [0.98, 0.99, 0.995],
    "gae_lambda": [0.9, 0.95, 0.98],
    "clip_range": [0.1, 0.2, 0.3],
    "net_arch": ["64x64", "128x128", "256x256"],
}
LEARNING_RATE = (3e-5, 1e-3)  # log-uniform
LOG_STD_INIT = (-2.5, 0.0)  # initial log std of the Gaussian policy (actions in [-1, 1])
OBJECTIVES = ("return", "a_w")


def kept_model_scores(evaluations: Any) -> tuple[float, float]:
    """Validation return and a_w (m/s²) of the model train.py keeps: the best in mean
    return so far, the first of equals (as SB3's EvalCallback), from evaluations.npz."""
    returns = np.mean(evaluations["results"], axis=1)
    best = int(np.argmax(returns))
    return float(returns[best]), float(np.mean(evaluations["weighted_rms_accel"][best]))


def suggest(trial: optuna.Trial, base: dict[str, Any]) -> dict[str, Any]:
    """The case's hyperparameters ``base`` with one trial's sample in place.

    Examples
    --------
    >>> import optuna
    >>> from agents.ppo import load_hyperparams
    >>> from tune_ppo import suggest
    >>> fixed = optuna.trial.FixedTrial({
    ...     "n_envs": 8, "n_steps": 512, "batch_size": 256, "n_epochs": 5, "gamma": 0.99,
    ...     "gae_lambda": 0.95, "clip_range": 0.2, "net_arch": "128x128",
    ...     "learning_rate": 3e-4, "log_std_init": -1.5})
    >>> hp = suggest(fixed, load_hyperparams("secondary", "ideal"))
    >>> hp["n_envs"], hp["policy_kwargs"]["net_arch"], hp["n_timesteps"]
    (8, [128, 128], 2000000)
    """
    hp = copy.deepcopy(base)
    for name, options in CHOICES.items():
        value = trial.suggest_categorical(name, options)
        if name == "net_arch":
            hp["policy_kwargs"] = {
                **hp.get("policy_kwargs", {}),
                "net_arch": [int(width) for width in str(value).split("x")],
            }
        else:
            hp[name] = value
    hp["learning_rate"] = trial.suggest_float("learning_rate", *LEARNING_RATE, log=True)
    hp["policy_kwargs"]["log_std_init"] = trial.suggest_float("log_std_init", *LOG_STD_INIT)
    hp["batch_size"] = min(hp["batch_size"], hp["n_steps"] * hp["n_envs"])
    if isinstance(hp.get("normalize"), dict) and "gamma" in hp["normalize"]:
        # VecNormalize's return, which scales the rewards, discounts as PPO does
        hp["normalize"] = {**hp["normalize"], "gamma": hp["gamma"]}
    return hp


def own_settings(base: dict[str, Any]) -> dict[str, Any]:
    """The case's hyperparameters ``base`` as the search space names them (net_arch as
    ``"64x64"``, log_std_init SB3's 0 unless given): a trial's parameters, if the space
    holds them (:func:`outside_space`).

    Examples
    --------
    >>> from agents.ppo import load_hyperparams
    >>> from tune_ppo import own_settings
    >>> p = own_settings(load_hyperparams("secondary", "ideal"))
    >>> p["n_envs"], p["net_arch"], p["learning_rate"]
    (16, '64x64', 0.0001)
    """
    policy = base.get("policy_kwargs", {})
    params = {name: base.get(name) for name in CHOICES if name != "net_arch"}
    params["net_arch"] = "x".join(str(width) for width in policy.get("net_arch", []))
    params["learning_rate"] = base.get("learning_rate")
    params["log_std_init"] = policy.get("log_std_init", 0.0)  # SB3's default
    return params


def outside_space(base: dict[str, Any]) -> list[str]:
    """``name=value`` of each of the case's own settings the search space lacks ([] if it
    holds them all, so they can be a trial).

    Examples
    --------
    >>> from agents.ppo import load_hyperparams
    >>> from tune_ppo import outside_space
    >>> outside_space(load_hyperparams("secondary", "ideal"))
    []
    >>> outside_space({**load_hyperparams("secondary", "ideal"), "n_steps": 64})
    ['n_steps=64']
    """
    params = own_settings(base)
    outside = [
        f"{name}={params[name]!r}"
        for name, options in CHOICES.items()
        if params[name] not in options
    ]
    for (low, high), name in ((LEARNING_RATE, "learning_rate"), (LOG_STD_INIT, "log_std_init")):
        value = params[name]
        if not (isinstance(value, (int, float)) and low <= value <= high):
            outside.append(f"{name}={value!r}")
    return outside


def config_file(placement: str, actuator: str, hp: dict[str, Any]) -> str:
    """A train.py ``--config`` file that sets ``hp`` for this case, every key."""
    return yaml.safe_dump({f"{placement}-{actuator}": hp}, sort_keys=False)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="tune_ppo.py",
        description=__doc__.split("\n\n")[0],
        formatter_class=HelpFormatter,
    )
    parser.add_argument(
        "--placement", choices=PLACEMENTS, required=True, help="placement (as train.py's)"
    )
    parser.add_argument(
        "--actuator", choices=ACTUATORS, default="ideal", help="actuator (default: ideal)"
    )
    parser.add_argument("--trials", type=int, default=20, help="finished trials in the study")
    parser.add_argument(
        "--timesteps", type=step_count, default=500_000, help="training steps of each trial"
    )
    parser.add_argument(
        "--config", type=Path, default=None, help="hyperparameter file the search starts from"
    )
    parser.add_argument("--seed", type=int, default=0, help="PPO's and the sampler's seed")
    parser.add_argument(
        "--threads", type=int, default=None, help="torch threads per trial (default: train.py's)"
    )
    parser.add_argument(
        "--evaluations", type=int, default=10, help="validations per trial (the pruner's steps)"
    )
    parser.add_argument(
        "--objective",
        choices=OBJECTIVES,
        default="return",
        help="what the kept model is scored by on the validation tracks: its return, or its "
        "weighted RMS coach acceleration a_w",
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="folder of the study and its trials (default runs/tune-ppo-<placement>-<actuator>)",
    )
    parser.add_argument(
        "--storage", default=None, help="Optuna storage URL (default: <out>/study.db, SQLite)"
    )
    parser.add_argument("--study", default=None, help="study name (default from the case)")
    args = parser.parse_args(argv)
    check_out_folder(parser, args)
    for name in ("trials", "timesteps", "evaluations", "threads"):
        value = getattr(args, name)
        if value is not None and value < 1:
            parser.error(f"--{name} must be >= 1, got {value}")
    if args.seed < 0:
        parser.error(f"--seed must be >= 0, got {args.seed}")
    try:  # the file, and the env it gives, before any study exists
        hp = load_hyperparams(args.placement, args.actuator, args.config)
        env = {**hp.get("env", {}), "placement": args.placement, "actuator": args.actuator}
        check_env_kwargs(**env)
    except (OSError, ValueError, TypeError) as exc:
        said = str(exc)  # the loader's own errors name the file already
        named = args.config is None or str(args.config) in said
        parser.error(said if named else f"--config {args.config}: {said}")
    return args


def write_trials(path: Path, study: optuna.Study) -> None:
    """Every trial of the study, one row each, best first."""
    trials = sorted(
        study.trials, key=lambda t: (t.value is None, -(t.value if t.value is not None else 0.0))
    )  # the study's values are maximised: return, or minus a_w
    names = sorted({name for t in trials for name in t.params})
    out = io.StringIO()
    writer = csv.writer(out)
    header = ["trial", "state", "validation_return", "validation_a_w", "steps", "run"]
    writer.writerow([*header, "own_settings", *names])
    for t in trials:
        scores = [t.user_attrs.get(key) for key in ("validation_return", "validation_a_w")]
        writer.writerow(
            [
                t.number,
                t.state.name,
                *["" if v is None else f"{v:.6g}" for v in scores],
                t.user_attrs.get("steps") or "",
                t.user_attrs.get("run", ""),
                "yes" if t.user_attrs.get("own_settings") else "",
                *[t.params.get(name, "") for name in names],
            ]
        )
    write_text_atomic(path, out.getvalue())


@warnings_said_once("tune_ppo.py")
def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    case = f"{args.placement}-{args.actuator}"
    base = load_hyperparams(args.placement, args.actuator, args.config)
    out = args.out or Path("runs") / f"tune-ppo-{case}"
    new_folder = not out.exists()
    writable_or_exit("tune_ppo.py", out, "--out" if args.out is not None else "the search's folder")
    # Another starting point, budget or seed is another objective: another study.
    key = json.dumps(
        [base, args.timesteps, args.seed, args.evaluations, args.objective], sort_keys=True
    )
    study_name = args.study or f"ppo-{case}-{hashlib.sha1(key.encode()).hexdigest()[:8]}"
    storage = args.storage or f"sqlite:///{out / 'study.db'}"
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sampler = optuna.samplers.TPESampler(n_startup_trials=min(5, args.trials), seed=args.seed)
    try:
        study = open_study(storage, study_name, sampler, heartbeat=True, prog="tune_ppo.py")
    except SystemExit:  # a storage that cannot be opened: no empty folder left
        if new_folder and not any(out.iterdir()):
            out.rmdir()
        raise
    if study.trials:  # a second worker, or a study continued: a seed of its own
        study.sampler = optuna.samplers.TPESampler(n_startup_trials=min(5, args.trials))
    study.pruner = optuna.pruners.MedianPruner(n_startup_trials=3, n_warmup_steps=2)
    outside = outside_space(base)
    if not outside:  # the case's own settings first: did the search beat them?
        study.enqueue_trial(
            own_settings(base), user_attrs={"own_settings": True}, skip_if_exists=True
        )
    else:
        print(
            f"tune_ppo.py: note: the case's own settings ({', '.join(outside)}) "
            "lie outside the search space, so no trial runs them and the search cannot "
            "show whether it beats them",
            file=sys.stderr,
        )
    command = "python tune_ppo.py " + shlex.join(sys.argv[1:] if argv is None else argv)

    stopped_by: list[int] = []  # the exit code of a trial's train.py that was stopped

    def objective(trial: optuna.Trial) -> float:
        fail_dead_trials(study, "tune_ppo.py")  # another worker's, killed: at once
        mark_worker(trial)
        for key in ("validation_return", "validation_a_w", "steps"):  # a dead trial's retry
            if key in trial.user_attrs:  # (its parameters again) begins with no scores
                trial.set_user_attr(key, None)
        hp = suggest(trial, base)
        run_dir, k = out / f"trial-{trial.number:03d}", 1
        while train.earlier_run_files(run_dir):  # a study started afresh, a trial killed
            k += 1
            run_dir = out / f"trial-{trial.number:03d}-{k}"
        trial.set_user_attr("run", str(run_dir))
        run_dir.mkdir(parents=True, exist_ok=True)
        write_text_atomic(run_dir / "trial.yml", config_file(args.placement, args.actuator, hp))
        pruned: list[bool] = []  # the pruner's verdict after each validation

        def score() -> float:  # maximised
            validation_return, a_w = kept_model_scores(np.load(run_dir / "evaluations.npz"))
            trial.set_user_attr("validation_return", validation_return)
            trial.set_user_attr("validation_a_w", a_w)
            return validation_return if args.objective == "return" else -a_w

        def on_evaluation(steps: int, mean_return: float) -> bool:
            trial.report(score(), step=len(pruned))
            pruned.append(trial.should_prune())
            return not pruned[-1]

        cli = [
            "--placement", args.placement, "--actuator", args.actuator,
            "--config", str(run_dir / "trial.yml"), "--out", str(run_dir),
            "--timesteps", str(args.timesteps), "--seed", str(args.seed),
            "--evaluations", str(args.evaluations), "--no-progress",
        ]  # fmt: skip
        if args.threads is not None:
            cli += ["--threads", str(args.threads)]
        try:
            train.main(cli, on_evaluation=on_evaluation)
        except SystemExit as exc:
            # Ctrl-C or SIGTERM: train.py saved the trial's model; a full disk: it said so
            if exc.code in (130, 143) or isinstance(exc, DiskFailure):
                stopped_by.append(exc.code if isinstance(exc.code, int) else 1)
                raise KeyboardInterrupt from None  # optuna marks the trial failed
            raise
        steps = int(np.load(run_dir / "evaluations.npz")["timesteps"][-1])
        trial.set_user_attr("steps", steps)
        if pruned and pruned[-1]:
            print(f"trial {trial.number}: pruned after {steps} steps (below the median)")
            raise optuna.TrialPruned(f"score below the median at {steps} steps")
        value = score()
        print(
            f"trial {trial.number}: kept model's validation return "
            f"{trial.user_attrs['validation_return']:.4g}, a_w "
            f"{trial.user_attrs['validation_a_w']:.4f} m/s² ({run_dir})"
        )
        return value

    finished = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)
    done = stop_when_full(args.trials)  # counting another worker's trials under way

    calls: list[int] = []

    def search() -> None:  # other workers on the same study stop it at --trials in all
        fail_dead_trials(study, "tune_ppo.py")  # this search killed before: retried first
        taken = len(study.get_trials(deepcopy=False, states=finished))
        calls.append(taken)
        if taken < args.trials:
            study.optimize(objective, n_trials=args.trials - taken, callbacks=[done])
        elif len(calls) == 1:  # not when called again after another worker's trial
            say_full("tune_ppo.py", study, taken, args.trials)

    # A SIGTERM outside a trial's training (which takes it itself) would end Python at
    # once, leaving the trial RUNNING in the study and trials.csv unwritten: as Ctrl-C,
    # Optuna marks the trial failed.
    kept = f"the study is kept in {storage}: once there is room, continue with:\n  {command}"
    # A full disk, for a trial's files or the study's own SQLite file: one line
    on_full_disk = functools.partial(disk_failures_exit, "tune_ppo.py", out, lambda: kept)
    beat = f"cannot record the running trial's heartbeat in {storage}"  # the trial goes on
    with on_full_disk(), thread_disk_failures_said("tune_ppo.py", beat):
        with sigterm_as_interrupt() as terminated:
            try:
                optimize_shared(search)  # and another's trial taken by this one too
            except KeyboardInterrupt:
                if stopped_by == [1]:  # train.py said the disk is full; trials.csv may not fit
                    print(f"tune_ppo.py: {kept}", file=sys.stderr)
                    with contextlib.suppress(OSError):
                        write_trials(out / "trials.csv", study)
                    raise SystemExit(1) from None
                write_trials(out / "trials.csv", study)
                print(
                    f"\ninterrupted; the study is kept. Continue with:\n  {command}",
                    file=sys.stderr,
                )
                code = stopped_by[-1] if stopped_by else 128 + (terminated or [signal.SIGINT])[-1]
                raise SystemExit(code) from None
    with on_full_disk():
        write_trials(out / "trials.csv", study)
    complete = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
    if not complete:
        raise SystemExit(f"no trial of study {study_name!r} finished unpruned; see {out}")
    best = study.best_trial
    best_hp = yaml.safe_load(
        (Path(best.user_attrs["run"]) / "trial.yml").read_text(encoding="utf-8")
    )
    header = (
        f"# PPO hyperparameters found by: {command}\n"
        f"# study {study_name!r}: best of {len(study.trials)} trials, trial {best.number}, "
        f"validation return {best.user_attrs['validation_return']:.4g}, a_w "
        f"{best.user_attrs['validation_a_w']:.4f} m/s² after {args.timesteps} steps "
        f"(objective: {args.objective})\n"
        f"# train with: python train.py --placement {args.placement} --actuator "
        f"{args.actuator} --config {shlex.quote(str(out / 'best.yml'))}\n"
    )
    with on_full_disk():
        write_text_atomic(out / "best.yml", header + yaml.safe_dump(best_hp, sort_keys=False))
    own_trials = [t for t in complete if t.user_attrs.get("own_settings")]
    result = {
        "study": study_name,
        "best_trial": best.number,
        "objective": args.objective,
        "best_validation_return": best.user_attrs["validation_return"],
        "best_validation_a_w": best.user_attrs["validation_a_w"],
        "params": best.params,
        "own_settings": {
            key: own_trials[0].user_attrs[key] for key in ("validation_return", "validation_a_w")
        }
        if own_trials
        else None,
        "trials": len(study.trials),
        "best_config": str(out / "best.yml"),
    }
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    run_command(main)
