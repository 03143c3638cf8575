"""Throughput of QuarterBogie-v0, single and batched, against references run alongside.

Prints, in one run (medians over repeats; these machines are noisy):

* single-env steps/s through ``gym.make`` next to Gymnasium's Pendulum-v1 through
  ``gym.make`` (ratio), each after the same warm-up (:data:`WARM_UP_STEPS`: the
  steady state, without the compiled kernels' loading on first use);
* a naive implementation of the same bogie env, the way a user might write it without
  this project: SciPy ``solve_ivp`` over each control step;
* the batched ``QuarterBogieVectorEnv`` in env-steps/s at N = 1, 64, 1024, 4096, and the
  ratio to the single env, on ``mixed`` tracks (the env's default; a third of them
  steps, whose crossing control step takes the split-sub-step path) and on ``random``
  ones (what PPO trains on);
* the same for the hydraulic actuator (nonlinear: the compiled RK4 step);
* the ideal batch at N = 64, 1024 and 4096 over whole 10-s episodes, the resets of
  all the envs included (the single env's rate includes its resets too); the lines
  above time steps within an episode;
* the SB3 ``VecEnv`` face at N = 16, ``train.py``'s default, and 4096, on random
  tracks, with its full per-env info dicts and with ``step_infos=False`` (what
  ``train.py`` steps);
* N = 4096 once more with OpenBLAS's threads not limited (the batch limits them to one
  from 256 envs on: ``rail_env.envs.core.SINGLE_THREAD_BLAS_FROM``);
* N = 64 and 4096 on random tracks with a 0.5 s preview of the track in the
  observation, against the same without, and with the preview measured (a level and a
  position error), against the exact preview;
* N = 64 and 4096 on random tracks with sensor noise (``sensor_noise=0.05``), against
  the same without;
* the single env against Pendulum-v1, and the batch of 4096 against the single env,
  timed in turns (ideal on `mixed` and random tracks, hydraulic, ideal with sensor
  noise on random tracks): the ratios above
  divide rates measured minutes apart, and this machine's speed can drift by 2x in
  that time; here each pair's two timings are a fraction of a second apart, and the
  median of the pairs' ratios is printed;
* what the machine's BLAS does: GFLOP/s of a 2000 x 2000 matrix product, against the
  GFLOP/s that 100x the single env's rate would take in the batch's product alone, and
  the batch's own (4096, 26) x (26, 63) product on one and on all BLAS threads: the
  env-steps/s it alone allows.

Run: ``python benchmarks/bench_env.py [--quick]``.
"""

from __future__ import annotations

import argparse
import statistics
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from scipy.integrate import solve_ivp
from timing import seconds_per_call

import rail_env  # noqa: F401  (registers QuarterBogie-v0)
from rail_env.envs import QuarterBogieVectorEnv, core
from rail_env.files import run_command
from rail_env.system import SuspensionSystem
from rail_env.tracks import RandomTrack

MEASURED_PREVIEW = {"preview_error": 0.001, "preview_offset": 0.5}  # m
WARM_UP_STEPS = 20_000  # steps before a single env is timed (steady state)
# The cases timed in turns: label, env kwargs, single-env steps per timing.
TURN_CASES: tuple[tuple[str, dict[str, Any], int], ...] = (
    ("ideal, mixed", {"track": "mixed"}, 5000),
    ("ideal, random", {"track": "random"}, 5000),
    ("hydraulic, mixed", {"track": "mixed", "actuator": "hydraulic"}, 2000),
    ("noisy, random", {"track": "random", "sensor_noise": 0.05}, 5000),
)


def single_env_stepper(env_id: str, **kwargs: Any) -> Callable[[], None]:
    """One step (a reset at an episode's end) of a warmed-up env made by ``gym.make``."""
    env = gym.make(env_id, **kwargs)
    env.reset(seed=0)
    action = np.zeros(env.action_space.shape or (), dtype=np.float32)

    def step() -> None:
        _, _, term, trunc, _ = env.step(action)
        if term or trunc:
            env.reset()

    # Warm up, the same for every env: 20 episodes of ours, so that every kind of
    # `mixed` track has run once and its compiled code is loaded (10-20 ms on first use).
    for _ in range(WARM_UP_STEPS):
        step()
    return step


def single_env_rate(env_id: str, calls: int, repeats: int, **kwargs: Any) -> float:
    return 1.0 / seconds_per_call(single_env_stepper(env_id, **kwargs), calls, repeats)


def naive_scipy_rate(calls: int, repeats: int) -> float:
    """One control step of the passive bogie on a random track with solve_ivp."""
    system = SuspensionSystem()
    a, b = system.state_matrix, system.track_vector
    track = RandomTrack("fra4", 30.0, 100.0, np.random.default_rng(0))
    state: dict[str, Any] = {"x": np.zeros(6), "t": 0.0}

    def step() -> None:
        t0 = state["t"]
        sol = solve_ivp(
            lambda t, x: a @ x + b * track.level(np.array([t]))[0],
            (t0, t0 + 0.01),
            state["x"],
            rtol=1e-6,
            atol=1e-9,
        )
        state["x"], state["t"] = sol.y[:, -1], t0 + 0.01

    return 1.0 / seconds_per_call(step, calls, repeats)


def batched_stepper(n: int, track: str = "mixed", **kwargs: Any) -> tuple[Callable[[], Any], int]:
    """One step of a batch of ``n`` envs, and how many calls make a timing."""
    envs = QuarterBogieVectorEnv(num_envs=n, track=track, **kwargs)
    envs.reset(seed=0)
    actions = np.zeros((n, envs.sim.n_commands))
    for _ in range(3):
        envs.step(actions)
    return lambda: envs.step(actions), max(3, min(300, 200_000 // n))


def batched_rate(n: int, repeats: int, track: str = "mixed", **kwargs: Any) -> float:
    step, calls = batched_stepper(n, track, **kwargs)
    return n / seconds_per_call(step, calls, repeats)


def rates_in_turns(
    first: tuple[Callable[[], Any], int, int],
    second: tuple[Callable[[], Any], int, int],
    pairs: int,
) -> tuple[float, float, float]:
    """Two steppers, each ``(step, calls per timing, envs per call)``, timed in turns:
    ``pairs`` times a timing of the first then one of the second, each a fraction of a
    second, so that the machine's drift (its speed moved by 2x within minutes on
    2026-12-17) falls on both. Returns the medians of the two rates (env-steps/s) and
    of the pairs' ratios, second over first."""
    rates: tuple[list[float], list[float]] = ([], [])
    for _ in range(pairs):
        for (step, calls, n), out in zip((first, second), rates, strict=True):
            out.append(n / seconds_per_call(step, calls, 1))
    ratios = [b / a for a, b in zip(*rates, strict=True)]
    return statistics.median(rates[0]), statistics.median(rates[1]), statistics.median(ratios)


def interleaved_ratio(
    n: int, pairs: int, single_calls: int, **kwargs: Any
) -> tuple[float, float, float]:
    """The batch of ``n`` against the single env, timed in turns
    (:func:`rates_in_turns`): the medians of the single env's steps/s, the batch's
    env-steps/s and the pairs' ratios."""
    single = single_env_stepper("QuarterBogie-v0", **kwargs)
    batch, batch_calls = batched_stepper(n, **kwargs)
    return rates_in_turns((single, single_calls, 1), (batch, batch_calls, n), pairs)


def episode_rate(n: int, repeats: int, track: str) -> float:
    """Env-steps/s over whole episodes, the resets included: each of the ``n`` envs runs
    a full episode, and the next step call (Gymnasium's next-step autoreset) starts the
    next one. The single env's rate in :func:`single_env_rate` includes its resets too."""
    envs = QuarterBogieVectorEnv(num_envs=n, track=track)
    envs.reset(seed=0)
    actions = np.zeros((n, envs.sim.n_commands))
    steps = envs.sim.config.max_steps

    def episode() -> None:
        for _ in range(steps + 1):  # the last call only resets
            envs.step(actions)

    episode()
    return n * steps / seconds_per_call(episode, 1, repeats)


def sb3_rate(n: int, repeats: int, step_infos: bool = True) -> float:
    """The SB3 face (through SB3's ``VecEnv.step``), random tracks; ``step_infos=False``
    is what train.py steps."""
    from rail_env.envs import QuarterBogieSB3VecEnv  # SB3 and torch: 3-4 s, not for --help

    venv = QuarterBogieSB3VecEnv(num_envs=n, seed=0, track="random", step_infos=step_infos)
    venv.reset()
    actions = np.zeros((n, venv.sim.n_commands), dtype=np.float32)
    calls = max(3, min(2000, 200_000 // n))
    for _ in range(3):
        venv.step(actions)
    return n / seconds_per_call(lambda: venv.step(actions), calls, repeats)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats")
    args = parser.parse_args()
    repeats = 3 if args.quick else 7
    pendulum = single_env_rate("Pendulum-v1", 5000, repeats)
    single = single_env_rate("QuarterBogie-v0", 5000, repeats, track="mixed")
    single_random = single_env_rate("QuarterBogie-v0", 5000, repeats, track="random")
    single_hyd = single_env_rate(
        "QuarterBogie-v0", 100, repeats, track="mixed", actuator="hydraulic"
    )
    naive = naive_scipy_rate(30, 3)
    rows = [
        ("Pendulum-v1", pendulum),
        ("QuarterBogie-v0, ideal actuator", single),
        ("QuarterBogie-v0, ideal, random tracks", single_random),
        ("QuarterBogie-v0, hydraulic actuator", single_hyd),
        ("naive SciPy solve_ivp bogie step", naive),
    ]
    print("single env through gym.make (steps/s, median)")
    for label, rate in rows:
        print(f"  {label:<38}{rate:>12,.0f}   {rate / pendulum:.3f}x Pendulum")
    print("\nbatched QuarterBogieVectorEnv (env-steps/s, median; ratios to the single env")
    print("on the same tracks and actuator)")
    print(
        f"  {'N':>6} {'ideal, mixed':>14} {'vs single':>10} {'ideal, random':>14} {'vs single':>10}"
        f" {'hydraulic':>12} {'vs single':>10}"
    )
    for n in (1, 64, 1024, 4096):
        ideal = batched_rate(n, repeats)
        rand = batched_rate(n, repeats, track="random")
        hyd = batched_rate(n, max(1, repeats // 2), actuator="hydraulic")
        print(
            f"  {n:>6} {ideal:>14,.0f} {ideal / single:>9.1f}x {rand:>14,.0f}"
            f" {rand / single_random:>9.1f}x {hyd:>12,.0f} {hyd / single_hyd:>9.1f}x"
        )
    for n in (64, 1024, 4096):
        mixed = episode_rate(n, max(1, repeats // 2), "mixed")
        rand = episode_rate(n, max(1, repeats // 2), "random")
        print(
            f"  {n:>6} {mixed:>14,.0f} {mixed / single:>9.1f}x {rand:>14,.0f}"
            f" {rand / single_random:>9.1f}x   (whole 10-s episodes, resets included)"
        )
    for n in (16, 4096):  # 16: train.py's default n_envs
        for step_infos, what in ((True, "full per-env infos"), (False, "step_infos=False")):
            rate = sb3_rate(n, repeats, step_infos)
            print(
                f"  {n:>6} {rate:>14,.0f} {rate / single_random:>9.1f}x   (random tracks, the"
                f" SB3 VecEnv face, {what})"
            )
    limit = core.SINGLE_THREAD_BLAS_FROM
    core.SINGLE_THREAD_BLAS_FROM = 1 << 62
    try:
        free = batched_rate(4096, repeats)
    finally:
        core.SINGLE_THREAD_BLAS_FROM = limit
    print(f"  {4096:>6} {free:>14,.0f} {free / single:>9.1f}x   (BLAS threads not limited)")
    for n in (64, 4096):  # what observing 0.5 s of track ahead (50 points) costs
        ahead = batched_rate(n, repeats, track="random", preview_seconds=0.5)
        plain = batched_rate(n, repeats, track="random")
        print(
            f"  {n:>6} {ahead:>14,.0f} {ahead / single_random:>9.1f}x   (random tracks, "
            f"preview_seconds=0.5: {ahead / plain:.2f}x the rate without)"
        )
        exact = batched_stepper(n, "random", preview_seconds=0.5)
        measured = batched_stepper(n, "random", preview_seconds=0.5, **MEASURED_PREVIEW)
        _, rate, ratio = rates_in_turns((*exact, n), (*measured, n), 5 if args.quick else 9)
        print(
            f"  {n:>6} {rate:>14,.0f} {rate / single_random:>9.1f}x   (the same, measured: "
            f"preview_error=1 mm, preview_offset=0.5 m; {ratio:.2f}x the exact preview's "
            "rate, timed in turns)"
        )
    for n in (64, 4096):  # what sensor noise on the observation costs
        noisy = batched_rate(n, repeats, track="random", sensor_noise=0.05)
        plain = batched_rate(n, repeats, track="random")
        print(
            f"  {n:>6} {noisy:>14,.0f} {noisy / single_random:>9.1f}x   (random tracks, "
            f"sensor_noise=0.05: {noisy / plain:.2f}x the rate without)"
        )
    pairs = 7 if args.quick else 15
    print(
        f"\nthe single env against Pendulum-v1, timed in turns ({pairs} pairs; medians of"
        " Pendulum-v1's and the env's steps/s and of the pairs' ratios)"
    )
    pendulum_step = single_env_stepper("Pendulum-v1")
    for label, kwargs, calls in TURN_CASES:
        ours = single_env_stepper("QuarterBogie-v0", **kwargs)
        theirs, one, ratio = rates_in_turns((pendulum_step, 5000, 1), (ours, calls, 1), pairs)
        print(f"  {label:<18}{theirs:>10,.0f} {one:>12,.0f} {ratio:>8.2f}x")
    print(
        f"\nN = 4096 against the single env, timed in turns ({pairs} pairs; medians of the"
        " single env's steps/s, the batch's env-steps/s and the pairs' ratios)"
    )
    for label, kwargs, calls in TURN_CASES:
        one, many, ratio = interleaved_ratio(4096, pairs, calls, **kwargs)
        print(f"  {label:<18}{one:>10,.0f} {many:>12,.0f} {ratio:>8.1f}x")
    big = np.random.default_rng(0).normal(size=(2000, 2000))
    gflops = 2 * 2000**3 / seconds_per_call(lambda: big @ big, 3, repeats) / 1e9
    fast = QuarterBogieVectorEnv(num_envs=4096).sim._fast
    assert fast is not None  # the ideal actuator's linear step
    rows, cols = fast.shape
    needed = 100 * single * 2 * rows * cols / 1e9
    print(
        f"\nBLAS: {gflops:.0f} GFLOP/s on a 2000 x 2000 product (all threads); 100x the single"
        f" env would take {needed:.0f} GFLOP/s in the batch's ({rows} x {cols}) product alone"
    )
    # The batch's own product, (4096, rows) x (rows, cols), as the step runs it.
    buf, out = np.ones((4096, rows)), np.empty((4096, cols))
    for label, threads in (("1 BLAS thread", 1), ("all BLAS threads", None)):
        with core._blas().limit(limits=threads):
            t = seconds_per_call(lambda: np.matmul(buf, fast, out=out), 200, repeats)
        print(
            f"  the batch's product at N = 4096, {label}: {t * 1e6:.0f} us"
            f" ({2 * rows * cols * 4096 / t / 1e9:.0f} GFLOP/s): alone it caps the batch at"
            f" {4096 / t:,.0f} env-steps/s = {4096 / t / single:.0f}x the single env"
        )


if __name__ == "__main__":
    run_command(main)
