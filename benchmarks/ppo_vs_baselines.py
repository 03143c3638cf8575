"""Train PPO with the default budget for several seeds and compare it with the baselines.

    python benchmarks/ppo_vs_baselines.py --placements secondary primary both --seeds 0 1 2
        [--actuator ideal] [--preview SECONDS] [--episodes 16] [--jobs 2] [--skip-training]
    python benchmarks/ppo_vs_baselines.py --runs RUN [RUN ...]  # finished runs (any --config)

For each placement and seed: ``python train.py --placement P --seed S`` (default budget,
run folder ``runs/ppo-P-A-sS``, reused if it holds a finished run; ``--jobs`` trainings
at a time, each on its share of the cores), then every policy on the same held-out
random tracks (FRA 3/4/5 and German-low at 20-40 m/s, seeds from 1,000,000 up). Prints,
per placement, the weighted RMS coach acceleration (ISO 2631-1 Wk, or the weighting
the ``--runs`` were trained with, on which the baselines run too) and the episode cost of
PPO (mean and 95 % interval over the training seeds), the tuned PID, skyhook, LQR, LQG
and MPC, PPO's improvement over PID, its cost over LQR's and LQG's, the bump-stop
contacts, the training time and the share of it spent in the env.

With ``--preview`` PPO observes the track ahead (``preview_seconds``; run folders
``runs/ppo-P-A-previewX-sS``); the baselines above run in the same env and ignore it,
and the preview MPC (which uses it) joins them. ``--preview-error`` and
``--preview-offset`` measure that preview with errors (``...-previewX-errE-offO-sS``).
Writes the numbers to ``runs/ppo_vs_baselines-<actuator>[-preview<X>...].json``.
``--runs`` scores the given run folders instead (one env for all, PPO's training tracks
and observation aside; nothing is trained) and writes a file of their own,
``...-runs-<a run's folder>[+<more runs>]-<digest of their paths>.json``.
``--random-track SPECTRUM@SPEED`` (repeatable) scores on those lines' tracks in place of
evaluate.py's four, and names them in the file (``...-german-high@40.json``).
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import shlex
import signal
import subprocess
import sys
import time
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import yaml
from report import write_report

import rail_env  # noqa: F401
from agents import CONTROLLERS, observation_for
from agents.base import (
    PREVIEW_CONTROLLERS,
    env_description,
    gains_from,
    make_tuned_controller,
    other_tracks_note,
    running_gains,
)
from agents.cli import add_random_track_argument, check_gains_dir, check_rms_flags, random_cases
from agents.evaluation import HYDRAULIC_PASSIVE_NOTE, RANDOM_CASES, random_options
from agents.ppo import PPOAgent, read_config, run_files, trained_steps
from agents.rollout import run_episodes
from agents.zoo import CONTRIB_ALGOS, SB3_ALGOS
from rail_env.actuators import ACTUATORS
from rail_env.envs.core import check_env_kwargs
from rail_env.files import run_command, sigterm_as_interrupt
from rail_env.metrics import mean_ci95
from rail_env.model import PLACEMENTS
from rail_env.scenarios import MAX_EPISODES, eval_seeds

ROOT = Path(__file__).resolve().parent.parent  # where train.py lives
ERROR_LABELS = {"preview_error": "err", "preview_offset": "off"}  # in run folders' names


def random_tracks(
    episodes: int, cases: Sequence[tuple[str, float]] = RANDOM_CASES
) -> tuple[list[int], list[dict[str, Any]]]:
    """The held-out seeds and reset options of ``episodes`` random tracks, cycling
    through ``cases`` (spectrum, speed m/s)."""
    return eval_seeds(episodes, 5000), random_options(episodes, cases)


def summarise(
    policy: Any,
    env_kwargs: dict[str, Any],
    episodes: int,
    cases: Sequence[tuple[str, float]] = RANDOM_CASES,
) -> dict[str, float]:
    seeds, options = random_tracks(episodes, cases)
    ep = run_episodes(policy, env_kwargs, seeds, options, dense=False)
    return {
        "weighted_rms_accel": float(ep.weighted_rms_accel().mean()),
        "cost": float(-ep.returns.mean()),
        "bump_stop_steps": int(ep.bump_stop_steps().sum()),
        "max_secondary_stroke": float(ep.max_strokes()[:, 0].max()),
        "max_primary_stroke": float(ep.max_strokes()[:, 1].max()),
        "actuator_power": float(ep.actuator_power().mean()),  # W (Episodes.actuator_power)
        "net_actuator_power": float(ep.net_actuator_power().mean()),  # W, net mechanical
    }


def train_runs(
    cases: list[tuple[str, int, Path]],
    actuator: str,
    jobs: int,
    timesteps: int | None = None,
    preview: float = 0.0,
    preview_errors: dict[str, float] | None = None,
) -> None:
    """``python train.py`` for each ``(placement, seed, run folder)``, ``jobs`` at a time,
    each with ``--threads`` its share of the cores (oversubscribed torch threads made two
    side-by-side runs ~25x slower here)."""
    threads = max(1, (os.cpu_count() or 1) // jobs)
    pending: list[Any] = list(cases)
    running: list[Any] = []
    # A SIGTERM (kill, a scheduler) reaches this process only: stopped as by Ctrl-C, each
    # training is told to save.
    with sigterm_as_interrupt() as terminated:
        while pending or running:
            while pending and len(running) < jobs:
                placement, seed, run = pending.pop(0)
                command = [
                    sys.executable,
                    str(ROOT / "train.py"),
                    *("--placement", placement, "--actuator", actuator, "--seed", str(seed)),
                    *("--out", str(run), "--threads", str(threads), "--no-progress"),
                    *(("--timesteps", str(timesteps)) if timesteps else ()),
                    *(("--preview", str(preview)) if preview else ()),
                    *(
                        arg
                        for key, value in (preview_errors or {}).items()
                        for arg in (f"--{key.replace('_', '-')}", str(value))
                    ),
                ]
                running.append((subprocess.Popen(command), run))
            try:
                time.sleep(0.5)
            except KeyboardInterrupt:  # a terminal's Ctrl-C reached the trainings too
                stop_trainings(running, already_told=not terminated)
                resume = "".join(
                    f"\n  python train.py --resume {shlex.quote(str(run))}" for _, run in running
                )
                print(
                    f"\nppo_vs_baselines.py: interrupted; each training saved its model. Resume "
                    f"with:{resume}\nthen run this command again (it reuses finished runs)",
                    file=sys.stderr,
                )
                raise SystemExit(128 + (terminated[0] if terminated else signal.SIGINT)) from None
            for proc, run in list(running):
                if proc.poll() is not None:
                    running.remove((proc, run))
                    if proc.returncode != 0:
                        stop_trainings(running, already_told=False)
                        raise SystemExit(f"training {run} failed (exit code {proc.returncode})")


GRACE_SECONDS = 10.0  # for the trainings to save and end after a terminal's Ctrl-C


def stop_trainings(running: list[Any], already_told: bool) -> None:
    """Stop the train.py processes in ``running`` as Ctrl-C does, so each saves its model
    and statistics, and wait for them. ``already_told``: a terminal's Ctrl-C has reached
    them; only those still running after :data:`GRACE_SECONDS` get SIGINT (a second one
    would interrupt their save)."""
    if already_told:
        deadline = time.monotonic() + GRACE_SECONDS
        while time.monotonic() < deadline and any(p.poll() is None for p, _ in running):
            time.sleep(0.1)
    for proc, _ in running:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
    for proc, _ in running:
        proc.wait()


def row(
    name: str, aw: float, cost: float, stops: int, aw_ci: str, cost_ci: str, power: float
) -> str:
    """A line of the printed table: policy, a_w and its interval, cost and its interval,
    bump-stop contacts (an interval '' for a baseline, or a single run), the actuators'
    mean power (W)."""
    return f"  {name:<10}{aw:>11.4f}{aw_ci:<10}{cost:>12.1f}{cost_ci:<10}{stops:>13d}{power:>11.1f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--placements",
        nargs="+",
        choices=PLACEMENTS,
        default=["secondary", "primary", "both"],
        help="placements to train and compare (default: all three)",
    )
    parser.add_argument(
        "--seeds",
        nargs="+",
        type=int,
        default=[0, 1, 2],
        help="training seeds, one run each (default: 0 1 2; the intervals are over them)",
    )
    parser.add_argument(
        "--actuator", choices=ACTUATORS, default="ideal", help="actuator (default: ideal)"
    )
    parser.add_argument(
        "--episodes",
        type=int,
        default=16,
        help="held-out random tracks every policy runs (default: 16)",
    )
    parser.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="trainings at a time (default: 1; 2 on 2 cores: ~2x faster)",
    )
    parser.add_argument(
        "--timesteps", type=int, default=None, help="training budget (default: the file's)"
    )
    parser.add_argument(
        "--preview",
        type=float,
        default=0.0,
        metavar="SECONDS",
        help="train PPO with a preview of the track this far ahead (the baselines ignore it)",
    )
    for flag, what in (
        ("preview-error", "a level error fixed along the track, this RMS in m"),
        ("preview-offset", "a position error drawn once an episode, this RMS in m"),
    ):
        parser.add_argument(
            f"--{flag}",
            type=float,
            default=None,
            metavar="M",
            help=f"with --preview: the preview as measured, with {what} (env "
            f"{flag.replace('-', '_')}): PPO trains with it (run folders ...-err<M>-off<M>), "
            "and every policy is evaluated with it (with --runs: evaluated only)",
        )
    parser.add_argument(
        "--sensor-noise",
        type=float,
        default=None,
        metavar="RMS",
        help="evaluate every policy with this sensor noise (env sensor_noise; PPO as trained, "
        "LQG and MPC designed for it)",
    )
    parser.add_argument(
        "--gains-dir",
        type=Path,
        default=None,
        metavar="DIR",
        help="the PID's, skyhook's and LQR's tuned gains from DIR (python -m agents.tune "
        "--write-gains --gains-dir DIR: for runs of another bogie or cost) where it has "
        "them, else the shipped ones",
    )
    add_random_track_argument(parser)
    parser.add_argument("--skip-training", action="store_true", help="evaluate existing runs")
    parser.add_argument(
        "--runs",
        nargs="+",
        type=Path,
        default=None,
        metavar="RUN",
        help="evaluate these finished run folders (e.g. trained with a --config) instead: "
        "one env for all (placement, actuator, reward...; the tracks aside); nothing is "
        "trained",
    )
    args = parser.parse_args()
    check_rms_flags(parser, args)
    check_gains_dir(parser, args)
    track_cases = random_cases(parser, args)
    errors = {k: getattr(args, k) for k in ("preview_error", "preview_offset") if getattr(args, k)}
    for name in ("jobs", "episodes", "timesteps"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            parser.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    if args.episodes > MAX_EPISODES:  # one batch, its whole history recorded
        parser.error(f"--episodes must be at most {MAX_EPISODES}, got {args.episodes}")
    if min(args.seeds) < 0:
        parser.error(f"--seeds must be >= 0, got {args.seeds}")
    if len(set(args.seeds)) < len(args.seeds):  # one run counted twice: a narrower interval
        parser.error(f"--seeds must differ, got {args.seeds}")
    if args.runs is not None:
        if len({Path(run).resolve() for run in args.runs}) < len(args.runs):
            parser.error(f"--runs must differ (one run counted twice), got {args.runs}")
        try:
            configs = [run_files(run)[2] for run in args.runs]  # train.py's or the Zoo's
        except ValueError as exc:
            parser.error(str(exc))
        envs = [config["env"] for config in configs]
        algorithms = [getattr(config.get("zoo"), "algo", "ppo") for config in configs]
        if len(set(algorithms)) > 1:  # their seeds would be pooled as one policy's
            listed = ", ".join(f"{run} ({a})" for run, a in zip(args.runs, algorithms, strict=True))
            parser.error(f"--runs must be of one algorithm, got {listed}; score each apart")
        args.algorithm = algorithms[0]  # the learned policy's rows are named by it
        # The baselines run in the runs' env: it must be one env (PPO's track and
        # observation aside, as for the default runs).
        shared = [{k: v for k, v in e.items() if k not in ("track", "observation")} for e in envs]
        keys = set().union(*shared)
        differ = sorted(k for k in keys if any(e.get(k) != shared[0].get(k) for e in shared))
        if differ:
            parser.error(f"--runs must share one env; they differ in {differ}")
        args.placements, args.skip_training = [shared[0]["placement"]], True
        args.actuator = shared[0]["actuator"]
        args.preview = shared[0].get("preview_seconds", 0.0)
    if errors and not args.preview:
        parser.error("--preview-error and --preview-offset measure a preview: give --preview")
    try:  # the env's own checks, before any training
        check_env_kwargs(actuator=args.actuator, preview_seconds=args.preview, **errors)
    except (ValueError, TypeError) as exc:
        parser.error(str(exc))
    learned = getattr(args, "algorithm", "ppo")  # the Zoo's name of the runs' algorithm
    who = {**SB3_ALGOS, **CONTRIB_ALGOS}.get(learned, learned.upper())  # PPO, SAC, ...
    warnings.simplefilter("ignore", UserWarning)
    # but say so when an old run's best model cannot be paired with its statistics, and
    # when a baseline's gains were tuned for another bogie or cost (--gains-dir)
    warnings.filterwarnings("default", message=".*without its normalisation statistics")
    warnings.filterwarnings("default", message=".* gains of .* were tuned for another env")
    report: dict[str, Any] = {}
    suffix = f"-preview{args.preview:g}" if args.preview else ""  # as train.py names runs
    suffix += "".join(f"-{label}{errors[k]:g}" for k, label in ERROR_LABELS.items() if k in errors)

    def run_dirs(placement: str) -> list[Path]:
        if args.runs is not None:
            return list(args.runs)
        name = f"ppo-{placement}-{args.actuator}{suffix}"
        return [Path("runs") / f"{name}-s{seed}" for seed in args.seeds]

    if not args.skip_training:
        cases = [
            (p, s, run)
            for p in args.placements
            for s, run in zip(args.seeds, run_dirs(p), strict=True)
        ]
        for _, _, run in cases:
            if (run / "model.zip").exists():
                try:
                    budget = read_config(run).get("timesteps")
                    steps = trained_steps(run / "model.zip")
                except ValueError as exc:  # a damaged config.yaml or model
                    parser.error(str(exc))
                if isinstance(budget, int) and steps < budget:  # Ctrl-C saves a model too
                    parser.error(
                        f"{run} is at {steps:,} of its {budget:,} steps (interrupted, or still "
                        f"training): finish it with python train.py --resume "
                        f"{shlex.quote(str(run))}, or delete it"
                    )
                if args.timesteps is not None and budget != args.timesteps:
                    parser.error(
                        f"{run} holds a run of {budget} steps, not the --timesteps "
                        f"{args.timesteps} asked: delete it, or leave out --timesteps"
                    )
                print(f"reusing the finished run {run} (delete it to train it again)")
            elif (run / "config.yaml").exists():  # train.py refuses to start over it
                parser.error(
                    f"{run} holds a training that never saved a model (killed, say: its "
                    "config.yaml, no model.zip): delete it, or move it away"
                )
        cases = [c for c in cases if not (c[2] / "model.zip").exists()]
        train_runs(cases, args.actuator, args.jobs, args.timesteps, args.preview, errors)
    baselines = [*CONTROLLERS, *(PREVIEW_CONTROLLERS if args.preview else ())]
    for placement in args.placements:
        rows: dict[str, Any] = {"ppo": []}
        for run in run_dirs(placement):
            agent = PPOAgent.load(run)
            kw = {k: v for k, v in agent.env_kwargs.items() if k != "track"}
            if args.sensor_noise is not None:
                kw["sensor_noise"] = args.sensor_noise
            kw.update(errors)
            result = {"run": str(run), **summarise(agent, kw, args.episodes, track_cases)}
            timing_file = run / "timing.yaml"
            if timing_file.is_file():
                result.update(yaml.safe_load(timing_file.read_text(encoding="utf-8")))
            rows["ppo"].append(result)
        # the baselines on the runs' env (reward weights too), with their own observation
        base = {k: v for k, v in kw.items() if k != "observation"}
        records = []  # the tuned baselines' gains files: tuned on the runs' tracks?
        for name in baselines:
            kw = {**base, "observation": observation_for(name)}
            try:
                env = gym.make("QuarterBogie-v0", **kw)
                config = env_description(env)[0]
                given = gains_from(args.gains_dir, name, config)
                controller = make_tuned_controller(name, env, given)
            except ValueError as exc:  # e.g. a damaged file of tuned gains; the runs are kept
                raise SystemExit(f"ppo_vs_baselines.py: error: {name}: {exc}") from None
            rows[name] = summarise(controller, kw, args.episodes, track_cases)
            if given.path is not None:  # where the gains came from, with their figures
                rows[name]["gains"] = str(given.path)
            record = running_gains(name, config, given)
            records += [record] if record is not None else []
        report[placement] = rows
        compare = "python benchmarks/ppo_vs_baselines.py " + shlex.join(
            ["--runs", *map(str, run_dirs(placement)), "--gains-dir", "DIR"]
        )
        notes = {  # the runs may differ in their tracks: each note once
            other_tracks_note(
                records, config_of["env"], str(config_of.get("command", "")), compare
            )[0]
            for config_of in (run_files(run)[2] for run in run_dirs(placement))
        }
        for note in sorted(notes - {""}):
            print(f"note: {note}")
        ppo_aw = [r["weighted_rms_accel"] for r in rows["ppo"]]
        ppo_cost = [r["cost"] for r in rows["ppo"]]
        m, ci, n = mean_ci95(ppo_aw)
        mc, cic, _ = mean_ci95(ppo_cost)
        gains = [100 * (1 - a / rows["pid"]["weighted_rms_accel"]) for a in ppo_aw]
        g, gci, _ = mean_ci95(gains)
        named = ", ".join(f"{spectrum} @ {speed:g} m/s" for spectrum, speed in track_cases)
        line = "" if track_cases == RANDOM_CASES else f": {named}"
        scenario = [  # the runs' env's, or the flags': every policy runs them
            *(["bogies drawn per episode"] if base.get("randomize_params") else []),
            *([f"sensor noise {base['sensor_noise']}"] if base.get("sensor_noise") else []),
            *(f"{k} {base[k]:g} m" for k in ERROR_LABELS if base.get(k)),
        ]
        line += "".join(f"; {what}" for what in scenario)
        print(f"\n{placement} / {args.actuator}  ({args.episodes} held-out random tracks{line})")
        # columns: policy, a_w and its interval, cost and its interval, bump-stop contacts
        print(
            f"  {'policy':<10}{'a_w (m/s²)':>11}{'':10}{'episode cost':>12}{'':10}stop contacts"
            f"{'power (W)':>11}"
        )
        # one run: no interval over training seeds (mean_ci95's 0 is a deterministic one's)
        spread = n > 1
        stops = sum(r["bump_stop_steps"] for r in rows["ppo"])
        power = float(np.mean([r["actuator_power"] for r in rows["ppo"]]))
        print(
            row(learned, m, mc, stops, f" ± {ci:.4f}" * spread, f" ± {cic:.1f}" * spread, power)
            + (f"   (n = {n} runs)" if spread else "   (1 run: no interval over training seeds)")
        )
        for name in baselines:
            r = rows[name]
            aw, cost, stops = r["weighted_rms_accel"], r["cost"], r["bump_stop_steps"]
            print(row(name, aw, cost, stops, "", "", r["actuator_power"]))
        if args.actuator == "hydraulic":
            print(f"  note: {HYDRAULIC_PASSIVE_NOTE}")
        print(
            f"  {who} vs PID a_w: {g:+.1f} %{f' ± {gci:.1f}' if spread else ''} "
            f"(positive = {who} better); "
            f"{who} / LQR cost: {mc / rows['lqr']['cost']:.2f}; "
            f"{who} / LQG cost: {mc / rows['lqg']['cost']:.2f}"
            + (
                f"; {who} / preview MPC cost: {mc / rows['preview_mpc']['cost']:.2f}"
                if args.preview
                else ""
            )
        )
        times = [r.get("seconds", float("nan")) for r in rows["ppo"]]
        env_share = [
            r.get("env_step_seconds", float("nan")) / r.get("seconds", float("nan"))
            for r in rows["ppo"]
        ]
        if np.all(np.isfinite(times)):
            print(
                f"  training: {np.mean(times):.0f} s per run, {100 * np.mean(env_share):.0f} % "
                "of it in the env's step"
            )
        else:  # trained before timing.yaml was kept, or not by train.py (the RL Zoo's)
            print("  training: not timed (a run has no timing.yaml)")
    chosen = ""  # the default runs' file; given runs: a file of their own, so none is lost
    if args.runs is not None:
        resolved = sorted(str(Path(run).resolve()) for run in args.runs)
        digest = hashlib.sha1("\n".join(resolved).encode()).hexdigest()[:6]
        more = f"+{len(args.runs) - 1}" if len(args.runs) > 1 else ""
        chosen = f"-runs-{Path(resolved[0]).name}{more}-{digest}"  # (either order: one file)
    noise = f"-noise{args.sensor_noise:g}" if args.sensor_noise is not None else ""
    lines = "+".join(f"{spectrum}@{speed:g}" for spectrum, speed in track_cases)
    tracks = "" if track_cases == RANDOM_CASES else f"-{lines}"  # another file per choice
    out = Path("runs") / f"ppo_vs_baselines-{args.actuator}{suffix}{chosen}{noise}{tracks}.json"
    kept = {}  # the file's other placements, from an earlier run: not lost
    if out.is_file():
        with contextlib.suppress(ValueError, OSError):
            earlier = json.loads(out.read_text(encoding="utf-8"))
            if isinstance(earlier, dict):
                kept = {k: v for k, v in earlier.items() if k not in report}
    write_report(out, json.dumps({**kept, **report}, indent=1))
    also = f"; kept its {sorted(kept)}" if kept else ""
    print(f"\nwrote {out} ({time.strftime('%Y-%m-%d')}{also})")


if __name__ == "__main__":
    run_command(main)
