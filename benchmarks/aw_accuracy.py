"""How far the reported a_w is from the exact a_w, per controller.

The env, its reward, ``evaluate.py`` and the other benchmarks take the weighted RMS
coach acceleration a_w from the env's streaming weighting filter, run at the RK4
sub-step rate (3.8 kHz at the default 10-ms step). An ideal actuator's force is held
over each control step, so the coach acceleration steps at each instant, and a filter
fed samples of a staircase weighs its steps as those samples take them. Here each
controller runs held-out random tracks, and its a_w is computed three ways:

* **the env's**: the streaming filter at the sub-step rate;
* **the 1-kHz record's**: :meth:`agents.rollout.Episodes.comfort_record`, what
  ``evaluate.py --histories`` writes and ``python -m rail_env.comfort`` reads (the held
  force's steps band-limited below 500 Hz), weighted at 1 kHz;
* **the exact one**: the exact solution between the control instants (matrix
  exponentials) sampled at 20 kHz, weighted by the same digital filter at 20 kHz; its own
  sampling error is a twentieth of 1 kHz samples'.

Each controller is the shipped one on its own observation, as ``evaluate.py`` builds it;
``--runs`` adds trained PPO runs (on their own envs; secondary and ``--actuator`` must
match theirs). Usage::

    python benchmarks/aw_accuracy.py                       # secondary, ideal actuator
    python benchmarks/aw_accuracy.py --actuator lag --runs runs/ppo-secondary-lag-s0
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import rail_env  # noqa: F401
from agents import make_controller, observation_for
from agents.rollout import run_episodes
from rail_env.actuators import ACTUATORS
from rail_env.comfort import weighted_rms
from rail_env.files import run_command
from rail_env.model import PLACEMENTS
from rail_env.scenarios import MAX_EPISODES, eval_seeds

EXACT_PER_STEP = 200  # samples of the exact solution per 10-ms step: 20 kHz
CONTROLLERS = ("passive", "pid", "skyhook", "lqr", "lqg", "mpc")


def a_w_three_ways(policy: Any, env_kwargs: dict[str, Any], seeds: list[int]) -> dict[str, float]:
    """The env's, the 1-kHz record's and the exact mean a_w over ``seeds``' episodes, m/s²
    (the exact one NaN where no exact solution is known: the servo, bump-stop contact)."""
    kw = {**env_kwargs, "track": "random"}
    ep = run_episodes(policy, kw, seeds)
    fine = run_episodes(policy, kw, seeds, dense_per_step=EXACT_PER_STEP)
    assert fine.dense_accel is not None
    rate = EXACT_PER_STEP / fine.dt
    exact = [
        weighted_rms(fine.dense_accel[:, i], rate, "Wk")
        if np.isfinite(fine.dense_accel[:, i]).all()
        else np.nan  # the servo, or a bump stop touched: no exact solution here
        for i in range(fine.n)
    ]
    record = [weighted_rms(*ep.comfort_record(i), "Wk") for i in range(ep.n)]
    return {
        "env": float(np.mean(ep.weighted_rms_accel())),
        "record": float(np.mean(record)),
        "exact": float(np.mean(exact)),
    }


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    parser = argparse.ArgumentParser(
        description="a_w from the env's filter and from the 1-kHz record against the exact a_w"
    )
    parser.add_argument(
        "--placement",
        choices=PLACEMENTS,
        default="secondary",
        help="placement (default: secondary)",
    )
    parser.add_argument(
        "--actuator", choices=ACTUATORS, default="ideal", help="actuator (default: ideal)"
    )
    parser.add_argument(
        "--controllers",
        default=",".join(CONTROLLERS),
        help=f"comma-separated, of {list(CONTROLLERS)}",
    )
    parser.add_argument("--runs", nargs="*", default=[], help="trained PPO runs to add")
    parser.add_argument(
        "--episodes", type=int, default=8, help="held-out random tracks (default: 8)"
    )
    args = parser.parse_args(argv)
    names = [c.strip() for c in args.controllers.split(",") if c.strip()]
    unknown = [c for c in names if c not in CONTROLLERS]
    if unknown:
        parser.error(f"unknown controller(s) {unknown}; valid: {list(CONTROLLERS)}")
    if not 1 <= args.episodes <= MAX_EPISODES:
        parser.error(f"--episodes must be in [1, {MAX_EPISODES}], got {args.episodes}")
    policies: dict[str, tuple[Any, dict[str, Any]]] = {}
    base = {"placement": args.placement, "actuator": args.actuator}
    for name in names:
        kw = {**base, "observation": observation_for(name)}
        policies[name] = (make_controller(name, gym.make("QuarterBogie-v0", **kw)), kw)
    for run in args.runs:
        from agents.ppo import PPOAgent

        agent = PPOAgent.load(run)
        if (agent.config.placement, agent.config.actuator) != (args.placement, args.actuator):
            parser.error(f"{run} was trained for {agent.config.placement}/{agent.config.actuator}")
        policies[f"ppo {Path(run).name}"] = (agent, agent.env_kwargs)
    seeds = eval_seeds(args.episodes)
    print(
        f"{args.placement}, {args.actuator} actuator, {args.episodes} held-out random tracks: "
        "mean a_w (m/s²), and each against the exact"
    )
    print(
        f"  {'controller':<28} {'exact':>8} {'env':>8} {'vs exact':>9} {'1 kHz':>8} {'vs exact':>9}"
    )
    results = {}
    start = time.perf_counter()
    for name, (policy, kw) in policies.items():
        figures = a_w_three_ways(policy, kw, seeds)
        results[name] = figures
        exact = figures["exact"]
        print(
            f"  {name:<28} {exact:8.5f} {figures['env']:8.5f} "
            f"{100 * (figures['env'] / exact - 1):+8.2f}% {figures['record']:8.5f} "
            f"{100 * (figures['record'] / exact - 1):+8.2f}%"
        )
    print(f"({time.perf_counter() - start:.0f} s)")
    return results


if __name__ == "__main__":
    run_command(main)
