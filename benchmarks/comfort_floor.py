"""How low can a_w go? Model-based controllers over their effort weight, and the preview bound.

    python benchmarks/comfort_floor.py [--placements secondary primary both] [--episodes 16]

On the held-out random tracks of ``ppo_vs_baselines.py``, per placement (ideal
actuator, sensors observation), prints the ISO 2631-1 weighted RMS coach acceleration
a_w of

* the tuned PID (the reference of issue 5's targets);
* LQG (its command clipped to the force limit), MPC (the force limit inside its
  optimisation, :mod:`agents.mpc`) and LQG with no force limit, each designed for a
  range of effort weights (the reward's is 0.02); the force limit, not the sensors,
  sets the floor where the unlimited LQG goes on down;
* the preview bound (:mod:`agents.bounds`): the least a_w of any policy, causal or not,
  that keeps within the force limit and knows the whole track ahead (certified; and
  what its commands reach);
* the preview MPC (:class:`agents.mpc.PreviewMPCController`) in envs that observe the
  track 0.02 to 1 s ahead (one preview point per control step), at the reward's effort
  weight and at a tenth of it: how much of that bound a causal controller with a finite
  preview gets;

and how far below the PID each is. Writes the numbers to ``runs/comfort_floor.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import gymnasium as gym
from ppo_vs_baselines import ROOT, random_tracks, summarise

import rail_env  # noqa: F401
from agents import LQGController, MPCController, make_controller
from agents.bounds import preview_bound
from agents.mpc import PreviewMPCController
from rail_env.files import write_text_atomic
from rail_env.model import PLACEMENTS
from rail_env.scenarios import MAX_EPISODES

EFFORT_WEIGHTS = (0.02, 0.01, 0.005, 0.002, 0.001, 0.0002)
UNLIMITED = 1000.0  # force limit multiplier of "no force limit"
PREVIEW_SECONDS = (0.02, 0.05, 0.1, 0.2, 0.5, 1.0)
PREVIEW_EFFORT_WEIGHTS = (0.02, 0.002)
PREVIEW_ITERATIONS = 10_000  # `both` converges slowest: its bound 0.0022 at 3000, 0.0029 here


def a_w(policy: object, kw: dict, episodes: int) -> float:
    return summarise(policy, kw, episodes)["weighted_rms_accel"]


def parse_args(description: str) -> argparse.Namespace:
    """``--placements`` and ``--episodes``, checked (this and preview_error.py)."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument(
        "--placements", nargs="+", choices=PLACEMENTS, default=["secondary", "primary", "both"]
    )
    parser.add_argument("--episodes", type=int, default=16)
    args = parser.parse_args()
    if not 1 <= args.episodes <= MAX_EPISODES:
        parser.error(f"--episodes must be in [1, {MAX_EPISODES}], got {args.episodes}")
    return args


def main() -> None:
    args = parse_args(__doc__.splitlines()[0])
    seeds, options = random_tracks(args.episodes)
    results = {}
    for placement in args.placements:
        kw = {"placement": placement}
        env = gym.make("QuarterBogie-v0", **kw)
        pid = a_w(make_controller("pid", env), kw, args.episodes)
        limits = env.get_wrapper_attr("config").limits
        wide = dataclasses.replace(
            limits,
            secondary_force_max=UNLIMITED * limits.secondary_force_max,
            primary_force_max=UNLIMITED * limits.primary_force_max,
        )
        kw_wide = {**kw, "limits": wide}
        env_wide = gym.make("QuarterBogie-v0", **kw_wide)
        rows = []
        print(f"\n{placement}: PID a_w {pid:.4f} m/s²; 30 % below it: {0.7 * pid:.4f}")
        print(f"  {'effort weight':>13} {'LQG':>8} {'MPC':>8} {'LQG, no force limit':>20}")
        for weight in EFFORT_WEIGHTS:
            design = {"effort": weight}
            lqg = a_w(LQGController.from_env(env, design_weights=design), kw, args.episodes)
            mpc = a_w(MPCController.from_env(env, design_weights=design), kw, args.episodes)
            # the same physical weight on force: the term is relative to the force limit
            design_wide = {"effort": weight * UNLIMITED**2}
            free = a_w(
                LQGController.from_env(env_wide, design_weights=design_wide),
                kw_wide,
                args.episodes,
            )
            rows.append({"effort": weight, "lqg": lqg, "mpc": mpc, "lqg_no_force_limit": free})
            print(f"  {weight:>13g} {lqg:>8.4f} {mpc:>8.4f} {free:>20.4f}", flush=True)
        start = time.perf_counter()
        preview = preview_bound(kw, seeds, options, iterations=PREVIEW_ITERATIONS)
        seconds = time.perf_counter() - start
        bound, reached = float(preview.weighted_rms_accel.mean()), float(preview.achieved.mean())
        best = {k: min(r[k] for r in rows) for k in ("lqg", "mpc", "lqg_no_force_limit")}
        for label, value in (
            ("best LQG", best["lqg"]),
            ("best MPC", best["mpc"]),
            ("best LQG, no force limit", best["lqg_no_force_limit"]),
            ("preview bound", bound),
        ):
            print(f"  {label:<26} {value:.4f}  ({100 * (1 - value / pid):+.1f} % vs PID)")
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
        results[placement] = {
            "pid": pid,
            "sweep": rows,
            "best": best,
            "preview_bound": bound,
            "preview_reached": reached,
            "preview_mpc": previews,
        }
    write_results("comfort_floor.json", args.episodes, results)


def write_results(name: str, episodes: int, results: dict) -> None:
    """``runs/<name>``: the episodes per case and the results (this and preview_error.py)."""
    out = ROOT / "runs" / name
    out.parent.mkdir(exist_ok=True)
    write_text_atomic(out, json.dumps({"episodes": episodes, "results": results}, indent=2))
    print(f"\nwrote {out}")


if __name__ == "__main__":
    main()
