"""How low can a_w go? Model-based controllers over their effort weight, and the preview bound.

    python benchmarks/comfort_floor.py [--placements secondary primary both] [--episodes 16]
        [--force-scale S [--gains-dir DIR]] [--skip-preview]

On the held-out random tracks of ``ppo_vs_baselines.py``, per placement (ideal
actuator, sensors observation), prints the ISO 2631-1 weighted RMS coach acceleration
a_w of

* the tuned PID (the reference of issue 5's targets);
* LQG (its command clipped to the force limit), MPC (the force limit inside its
  optimisation, :mod:`agents.mpc`) and LQG with no force limit, each designed for a
  range of effort weights (the reward's is 0.02); the force limit, not the sensors,
  sets the floor where the unlimited LQG goes on down;
* LQG and MPC "per line": each track's controller designed for that track's spectrum
  and speed, where the others are designed for the env's (FRA 4 at 30 m/s, PPO's
  training line) and run on all the tracks, as PPO is;
* the preview bound (:mod:`agents.bounds`): the least a_w of any policy, causal or not,
  that keeps within the force limit and knows the whole track ahead (certified; and
  what its commands reach);
* the preview MPC (:class:`agents.mpc.PreviewMPCController`) in envs that observe the
  track 0.02 to 1 s ahead (one preview point per control step), at the reward's effort
  weight and at a tenth of it: how much of that bound a causal controller with a finite
  preview gets;

and how far below the PID each is. Writes the numbers to ``runs/comfort_floor.json``
(``comfort_floor[-force<S>][-gains-<DIR>][-nopreview][-ep<N>].json`` with the options
below), keeping the placements an earlier run of other ``--placements`` wrote there.

``--force-scale S`` asks the same of an actuator S times as strong (both force limits
times S), which issue 5's choice of a target needs: how much of the gap the force
limit holds. The reward's effort term is relative to the force limit, so its weights
price a newton S² times lower there; weight 0.02 / S² is the nominal reward's price.
The PID keeps the shipped gains (with a warning: tuned for another actuator) unless
``--gains-dir`` gives gains tuned on that env (``python -m agents.tune --config FILE
--write-gains --gains-dir DIR``, FILE's ``env`` holding the scaled ``limits``).
``--skip-preview`` leaves out the preview bound and the preview MPC.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from ppo_vs_baselines import ROOT, random_tracks, summarise
from report import write_report

import rail_env  # noqa: F401
from agents import LQGController, MPCController
from agents.base import env_description, gains_from, make_tuned_controller
from agents.bounds import preview_bound
from agents.cli import check_gains_dir
from agents.mpc import PreviewMPCController
from agents.rollout import run_episodes
from rail_env.files import run_command
from rail_env.model import PLACEMENTS
from rail_env.params import SuspensionLimits
from rail_env.reward import RewardWeights
from rail_env.scenarios import MAX_EPISODES

EFFORT_WEIGHTS = (0.02, 0.01, 0.005, 0.002, 0.001, 0.0002)
UNLIMITED = 1000.0  # force limit multiplier of "no force limit"
PREVIEW_SECONDS = (0.02, 0.05, 0.1, 0.2, 0.5, 1.0)
PREVIEW_EFFORT_WEIGHTS = (0.02, 0.002)
DEFAULT_EPISODES = 16  # the held-out tracks of ppo_vs_baselines.py's table
PREVIEW_ITERATIONS = 10_000  # `both` converges slowest: its bound 0.0022 at 3000, 0.0029 here


def a_w(policy: object, kw: dict, episodes: int) -> float:
    return summarise(policy, kw, episodes)["weighted_rms_accel"]


def a_w_per_line(make: Callable[[gym.Env], Any], kw: dict, episodes: int) -> float:
    """Mean a_w over the same tracks as :func:`a_w`, each track's controller ``make(env)``
    built on an env of that track's spectrum and speed: a model-based design for the
    line it runs on, where :func:`a_w`'s is for the env's own (FRA 4 at 30 m/s)."""
    seeds, options = random_tracks(episodes)
    values = np.empty(len(seeds))
    for line in dict.fromkeys((o["spectrum"], o["speed"]) for o in options):
        rows = [i for i, o in enumerate(options) if (o["spectrum"], o["speed"]) == line]
        env = gym.make("QuarterBogie-v0", **{**kw, "spectrum": line[0], "speed": line[1]})
        picked = ([seeds[i] for i in rows], [options[i] for i in rows])
        ep = run_episodes(make(env), kw, *picked, dense=False)
        values[rows] = ep.weighted_rms_accel()
    return float(values.mean())


def parse_args(description: str, actuator_options: bool = False) -> argparse.Namespace:
    """``--placements`` and ``--episodes``, checked (this and preview_error.py); with
    ``actuator_options``, this script's ``--force-scale``, ``--gains-dir`` and
    ``--skip-preview`` too."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument(
        "--placements",
        nargs="+",
        choices=PLACEMENTS,
        default=["secondary", "primary", "both"],
        help="placements (default: all three)",
    )
    parser.add_argument(
        "--episodes",
        type=int,
        default=DEFAULT_EPISODES,
        help=f"held-out random tracks (default: {DEFAULT_EPISODES}, ppo_vs_baselines.py's)",
    )
    if actuator_options:
        parser.add_argument(
            "--force-scale",
            type=float,
            default=1.0,
            metavar="S",
            help="both actuators' force limits times S (default 1: 12 kN)",
        )
        parser.add_argument(
            "--gains-dir",
            type=Path,
            default=None,
            metavar="DIR",
            help="the PID's tuned gains from DIR (tuned on the env with the scaled force "
            "limits) instead of the shipped ones",
        )
        parser.add_argument(
            "--skip-preview",
            action="store_true",
            help="leave out the preview bound and the preview MPC (the slow part)",
        )
    args = parser.parse_args()
    if not 1 <= args.episodes <= MAX_EPISODES:
        parser.error(f"--episodes must be in [1, {MAX_EPISODES}], got {args.episodes}")
    if actuator_options:
        if not (math.isfinite(args.force_scale) and args.force_scale > 0):
            parser.error(f"--force-scale must be a finite number > 0, got {args.force_scale}")
        check_gains_dir(parser, args)
    return args


def scaled_limits(scale: float) -> dict[str, float]:
    """The env's ``limits`` argument for actuators ``scale`` times as strong ({} for 1)."""
    if scale == 1.0:
        return {}
    nominal = SuspensionLimits()
    return {
        "secondary_force_max": scale * nominal.secondary_force_max,
        "primary_force_max": scale * nominal.primary_force_max,
    }


def main() -> None:
    args = parse_args(__doc__.splitlines()[0], actuator_options=True)
    seeds, options = random_tracks(args.episodes)
    limits_kw = scaled_limits(args.force_scale)
    results: dict[str, Any] = {}
    for placement in args.placements:
        kw: dict[str, Any] = {"placement": placement}
        if limits_kw:
            kw["limits"] = limits_kw
        env = gym.make("QuarterBogie-v0", **kw)
        given = gains_from(args.gains_dir, "pid", env_description(env)[0])
        pid = a_w(make_tuned_controller("pid", env, given), kw, args.episodes)
        limits = env.get_wrapper_attr("config").limits
        wide = dataclasses.replace(
            limits,
            secondary_force_max=UNLIMITED * limits.secondary_force_max,
            primary_force_max=UNLIMITED * limits.primary_force_max,
        )
        kw_wide = {**kw, "limits": wide}
        env_wide = gym.make("QuarterBogie-v0", **kw_wide)
        rows = []
        force = " / ".join(f"{f / 1e3:g}" for f in limits.force_max(placement))
        gains = "shipped" if given.path is None else str(given.path)
        print(
            f"\n{placement}, {force} kN: PID a_w {pid:.4f} m/s² (gains: {gains}); 30 % below "
            f"it: {0.7 * pid:.4f}"
        )
        if args.force_scale != 1.0:
            print(
                f"  (the nominal reward's price of a newton: effort weight "
                f"{RewardWeights().effort / args.force_scale**2:g})"
            )
        print(
            f"  {'effort weight':>13} {'LQG':>8} {'MPC':>8} {'LQG, no force limit':>20}"
            f" {'LQG, per line':>14} {'MPC, per line':>14}"
        )
        for weight in EFFORT_WEIGHTS:
            design = {"effort": weight}
            lqg = a_w(LQGController.from_env(env, design_weights=design), kw, args.episodes)
            mpc = a_w(MPCController.from_env(env, design_weights=design), kw, args.episodes)
            lqg_line, mpc_line = (
                a_w_per_line(partial(cls.from_env, design_weights=design), kw, args.episodes)
                for cls in (LQGController, MPCController)
            )
            # the same physical weight on force: the term is relative to the force limit
            design_wide = {"effort": weight * UNLIMITED**2}
            free = a_w(
                LQGController.from_env(env_wide, design_weights=design_wide),
                kw_wide,
                args.episodes,
            )
            rows.append(
                {
                    "effort": weight,
                    "lqg": lqg,
                    "mpc": mpc,
                    "lqg_no_force_limit": free,
                    "lqg_per_line": lqg_line,
                    "mpc_per_line": mpc_line,
                }
            )
            print(
                f"  {weight:>13g} {lqg:>8.4f} {mpc:>8.4f} {free:>20.4f} {lqg_line:>14.4f}"
                f" {mpc_line:>14.4f}",
                flush=True,
            )
        best = {k: min(r[k] for r in rows) for k in rows[0] if k != "effort"}
        results[placement] = {
            "force_max": list(limits.force_max(placement)),
            "pid": pid,
            "pid_gains": gains,
            "sweep": rows,
            "best": best,
        }
        floors = [
            ("best LQG", best["lqg"]),
            ("best MPC", best["mpc"]),
            ("best LQG, no force limit", best["lqg_no_force_limit"]),
            ("best LQG, per line", best["lqg_per_line"]),
            ("best MPC, per line", best["mpc_per_line"]),
        ]
        if not args.skip_preview:
            start = time.perf_counter()
            preview = preview_bound(kw, seeds, options, iterations=PREVIEW_ITERATIONS)
            seconds = time.perf_counter() - start
            bound = float(preview.weighted_rms_accel.mean())
            reached = float(preview.achieved.mean())
            floors.append(("preview bound", bound))
        for label, value in floors:
            print(f"  {label:<26} {value:.4f}  ({100 * (1 - value / pid):+.1f} % vs PID)")
        if args.skip_preview:
            continue
        print(f"  (the preview bound took {seconds:.0f} s; its commands reach {reached:.4f})")
        print(
            f"  preview MPC: {'preview (s)':>11}"
            + "".join(f"{f'effort {w:g}':>14}" for w in PREVIEW_EFFORT_WEIGHTS)
        )
        previews = []
        for ahead in PREVIEW_SECONDS:
            kw_ahead = {**kw, "preview_seconds": ahead}  # a point per control step
            env_ahead = gym.make("QuarterBogie-v0", **kw_ahead)
            row = {"preview_seconds": ahead}
            for weight in PREVIEW_EFFORT_WEIGHTS:
                ctrl = PreviewMPCController.from_env(env_ahead, design_weights={"effort": weight})
                row[f"effort_{weight:g}"] = a_w(ctrl, kw_ahead, args.episodes)
            previews.append(row)
            cells = "".join(f"{row[f'effort_{w:g}']:>14.4f}" for w in PREVIEW_EFFORT_WEIGHTS)
            print(f"  {'':13}{ahead:>11g}{cells}", flush=True)
        results[placement].update(
            preview_bound=bound, preview_reached=reached, preview_mpc=previews
        )
    variant = f"-force{args.force_scale:g}" if args.force_scale != 1.0 else ""
    if args.gains_dir is not None:
        variant += f"-gains-{Path(args.gains_dir).resolve().name}"
    if args.skip_preview:
        variant += "-nopreview"
    write_results("comfort_floor" + variant, args.episodes, results)


def write_results(
    stem: str, episodes: int, results: dict[str, Any], folder: Path | None = None
) -> Path:
    """``runs/<stem>[-ep<episodes>].json`` (the count named unless the default 16): the
    episodes per case and each placement's results (this and preview_error.py). The
    file's other placements, from an earlier run with other ``--placements``, are kept.
    """
    count = "" if episodes == DEFAULT_EPISODES else f"-ep{episodes}"
    out = (folder if folder is not None else ROOT / "runs") / f"{stem}{count}.json"
    kept: dict[str, Any] = {}
    with contextlib.suppress(OSError, ValueError, KeyError, TypeError, AttributeError):
        earlier = json.loads(out.read_text(encoding="utf-8"))
        if earlier["episodes"] == episodes:
            kept = {k: v for k, v in earlier["results"].items() if k not in results}
    merged = {"episodes": episodes, "results": {**kept, **results}}
    write_report(out, json.dumps(merged, indent=2))
    print(f"\nwrote {out} (kept its {sorted(kept)})")
    return out


if __name__ == "__main__":
    run_command(main)
