"""Train other SB3 algorithms where PPO trains, and score them as PPO is scored.

    python benchmarks/other_algorithms.py [--algorithms sac recurrent_ppo] [--seed 0]
        [--placement secondary] [--timesteps 1000000] [--episodes 16]

The experiment behind "other algorithms" in docs/experiments.md (2026-12-18): SB3's SAC
and sb3-contrib's RecurrentPPO (``pip install sb3-contrib``; not a dependency of the
project) on ``ppo.yml``'s env of the placement (``sensors`` on random tracks), one torch
thread. Each is scored as ``ppo_vs_baselines.py`` scores PPO, on the same held-out
random tracks, next to the tuned PID and LQG: ISO 2631-1 a_w, the episode cost, the
reduction of a_w against the PID's, and the training time. Nothing is saved but
``runs/other_algorithms-<placement>-<algorithms>-s<seed>[-t<timesteps>][-ep<episodes>]``
``[-rollout<steps>].json`` (the defaults unnamed, so another budget keeps their file).

Settings (`SETTINGS`): 16 envs; SAC with observations normalised (rewards not), one
gradient step of 256 per vector step, [256, 256], learning rate 3e-4, 10 k random steps
first. RecurrentPPO with an LSTM of 64 for the actor and the critic, otherwise
``ppo.yml``'s default, but rollouts of ``--rollout`` steps (default 128): with the
default 1024 its LSTM's backward pass, step by step over the sequences, made 65 k steps
take over 11 min.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import gymnasium as gym
from ppo_vs_baselines import ROOT, summarise
from report import write_report

import rail_env  # noqa: F401
from agents import make_controller
from agents.ppo import VALIDATION_SEED, PPOAgent, load_hyperparams, make_vec_env
from rail_env.files import run_command
from rail_env.model import PLACEMENTS
from rail_env.scenarios import MAX_EPISODES

N_ENVS = 16
ALGORITHMS = ("sac", "recurrent_ppo")
DEFAULTS = {"timesteps": 1_000_000, "episodes": 16, "rollout": 128}  # unnamed in the file
SETTINGS: dict[str, dict[str, Any]] = {
    "sac": {
        "learning_rate": 3e-4,
        "buffer_size": 1_000_000,
        "batch_size": 256,
        "gamma": 0.99,
        "tau": 0.005,
        "train_freq": 1,
        "gradient_steps": 1,
        "learning_starts": 10_000,
        "policy_kwargs": {"net_arch": [256, 256]},
    },
    "recurrent_ppo": {
        "batch_size": 1024,
        "n_epochs": 10,
        "learning_rate": 1e-4,
        "gamma": 0.99,
        "gae_lambda": 0.95,
        "clip_range": 0.2,
        "max_grad_norm": 0.5,
        "policy_kwargs": {
            "net_arch": [64, 64],
            "log_std_init": -1.0,
            "lstm_hidden_size": 64,
            "enable_critic_lstm": True,
        },
    },
}


def algorithm_class(name: str) -> Any:
    """The SB3 class of ``name``; SystemExit naming the package if it is not installed."""
    if name == "sac":
        from stable_baselines3 import SAC

        return SAC
    try:
        from sb3_contrib import RecurrentPPO
    except ImportError:
        raise SystemExit(
            "other_algorithms.py: error: recurrent_ppo needs sb3-contrib (pip install "
            "sb3-contrib), which the project does not depend on; --algorithms sac runs "
            "without it"
        ) from None
    return RecurrentPPO


def train_and_score(
    name: str,
    env_kwargs: dict[str, Any],
    seed: int,
    timesteps: int,
    episodes: int,
    rollout: int = 128,
) -> dict[str, float]:
    """Train ``name`` for ``timesteps`` env steps and score it on ``episodes`` held-out
    random tracks (:func:`ppo_vs_baselines.summarise`); its training time in
    ``train_seconds``."""
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    cls = algorithm_class(name)
    settings = dict(SETTINGS[name])
    policy = "MlpPolicy"
    if name == "recurrent_ppo":
        settings["n_steps"] = rollout
        policy = "MlpLstmPolicy"
    venv = VecNormalize(
        VecMonitor(make_vec_env(env_kwargs, N_ENVS, seed)),
        norm_obs=True,
        norm_reward=name != "sac",
        gamma=0.99,
    )
    model = cls(policy, venv, seed=seed, device="cpu", verbose=0, **settings)
    # SB3's default logger makes an empty /tmp/SB3-<time> folder on every learn()
    model.set_logger(Logger(folder=None, output_formats=[]))
    start = time.perf_counter()
    model.learn(timesteps)
    seconds = time.perf_counter() - start
    venv.training = False
    trained = PPOAgent.from_model(model, env_kwargs, venv)  # its statistics; an LSTM's state
    return {**summarise(trained, env_kwargs, episodes), "train_seconds": seconds}


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    parser = argparse.ArgumentParser(
        prog="other_algorithms.py", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument(
        "--algorithms",
        nargs="+",
        choices=ALGORITHMS,
        default=list(ALGORITHMS),
        help="algorithms to train (default: all)",
    )
    parser.add_argument(
        "--placement",
        choices=PLACEMENTS,
        default="secondary",
        help="placement (default: secondary)",
    )
    parser.add_argument("--seed", type=int, default=0, help="training seed (default: 0)")
    parser.add_argument(
        "--timesteps",
        type=int,
        default=DEFAULTS["timesteps"],
        help=f"training budget per algorithm (default: {DEFAULTS['timesteps']:,})",
    )
    parser.add_argument(
        "--episodes",
        type=int,
        default=DEFAULTS["episodes"],
        help=f"held-out random tracks (default: {DEFAULTS['episodes']})",
    )
    parser.add_argument(
        "--rollout",
        type=int,
        default=DEFAULTS["rollout"],
        help="RecurrentPPO's rollout, steps per env",
    )
    args = parser.parse_args(argv)
    if args.timesteps < 1:
        parser.error(f"--timesteps must be >= 1, got {args.timesteps}")
    if not 1 <= args.episodes <= MAX_EPISODES:
        parser.error(f"--episodes must be in [1, {MAX_EPISODES}], got {args.episodes}")
    if args.rollout < 1:
        parser.error(f"--rollout must be >= 1, got {args.rollout}")
    last = VALIDATION_SEED - N_ENVS  # env i trains on seed + i, below the validation tracks
    if not 0 <= args.seed <= last:
        parser.error(f"--seed must lie in [0, {last}], got {args.seed}")
    for name in args.algorithms:
        algorithm_class(name)  # a missing package before any training
    import torch

    torch.set_num_threads(1)
    hp = load_hyperparams(args.placement, "ideal")
    env_kwargs = {**hp.get("env", {}), "placement": args.placement}
    results: dict[str, dict[str, float]] = {}
    for name in ("pid", "lqg"):
        controller = make_controller(name, gym.make("QuarterBogie-v0", **env_kwargs))
        results[name] = summarise(controller, env_kwargs, args.episodes)
    for name in args.algorithms:
        results[name] = train_and_score(
            name, env_kwargs, args.seed, args.timesteps, args.episodes, args.rollout
        )
    pid = results["pid"]["weighted_rms_accel"]
    print(f"{args.placement}, seed {args.seed}, {args.episodes} held-out random tracks:")
    print(f"{'policy':<14} {'a_w (m/s²)':>11} {'vs PID':>8} {'cost':>8} {'training':>9}")
    for name, r in results.items():
        a_w = r["weighted_rms_accel"]
        trained = f"{r['train_seconds']:.0f} s" if "train_seconds" in r else ""
        print(
            f"{name:<14} {a_w:>11.4f} {100 * (1 - a_w / pid):>+7.1f}% {r['cost']:>8.1f} "
            f"{trained:>9}"
        )
    algorithms = "-".join(args.algorithms)  # a run of another one keeps this one's file
    # and so does a run of another budget, track count or rollout (the defaults unnamed)
    others = "".join(
        f"-{label}{getattr(args, name)}"
        for name, label in (("timesteps", "t"), ("episodes", "ep"), ("rollout", "rollout"))
        if getattr(args, name) != DEFAULTS[name]
    )
    out = (
        ROOT / "runs" / f"other_algorithms-{args.placement}-{algorithms}-s{args.seed}{others}.json"
    )
    write_report(out, json.dumps({"args": vars(args), "results": results}, indent=2))
    print(f"wrote {out}")
    return results


if __name__ == "__main__":
    run_command(main)
