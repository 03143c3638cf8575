"""Start-up time of QuarterBogie-v0 in a new process, against Gymnasium's Pendulum-v1.

What a script, a test worker or a subprocess env pays before its first step: each
case runs in a fresh interpreter (``python -c``), timed from its start to the end of
the first ``step`` (or of the help text), and the median over repeats is printed
(these machines are noisy), with the ratio to Pendulum-v1 timed the same way in the
same run:

* Pendulum-v1 through ``gym.make`` (the reference);
* ``import rail_env``, then ``gym.make("QuarterBogie-v0")``, ``reset`` and ``step``, on
  random tracks (the first step loads the compiled kernels from numba's cache);
* the same through ``gym.make_vec(..., num_envs=16)``;
* the SB3 ``VecEnv`` face (``QuarterBogieSB3VecEnv``), which brings Stable-Baselines3
  and torch;
* ``python train.py --help`` (its usage errors come as fast: torch is imported after
  the arguments are checked);
* the bare interpreter, to show what every case pays anyway.

The first run in a new clone also compiles the kernels into numba's cache; the warm-up
run below pays that, and the medians are over the runs after it.

Run: ``python benchmarks/bench_startup.py [--repeats 7]``.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

from rail_env.files import run_command

TRAIN = Path(__file__).resolve().parent.parent / "train.py"
CASES = {
    "bare interpreter": "pass",
    "Pendulum-v1, gym.make": (
        "import gymnasium as gym\n"
        "env = gym.make('Pendulum-v1'); env.reset(seed=0); env.step(env.action_space.sample())"
    ),
    "QuarterBogie-v0, gym.make": (
        "import gymnasium as gym, rail_env\n"
        "env = gym.make('QuarterBogie-v0', track='random')\n"
        "env.reset(seed=0); env.step(env.action_space.sample())"
    ),
    "QuarterBogie-v0, gym.make_vec(16)": (
        "import gymnasium as gym, rail_env\n"
        "envs = gym.make_vec('QuarterBogie-v0', num_envs=16, track='random')\n"
        "envs.reset(seed=0); envs.step(envs.action_space.sample())"
    ),
    "QuarterBogieSB3VecEnv(16) (SB3, torch)": (
        "import numpy as np\n"
        "from rail_env.envs import QuarterBogieSB3VecEnv\n"
        "venv = QuarterBogieSB3VecEnv(num_envs=16, seed=0, track='random')\n"
        "venv.reset(); venv.step(np.zeros((16, 1)))"
    ),
    "python train.py --help": (
        f"import runpy, sys\nsys.argv = [{str(TRAIN)!r}, '--help']\n"
        "try:\n"
        f"    runpy.run_path({str(TRAIN)!r}, run_name='__main__')\n"
        "except SystemExit:\n"
        "    pass"
    ),
}


def seconds_to_first_step(code: str) -> float:
    """Wall time of ``python -c code`` in a new interpreter, s."""
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7, help="runs per case after a warm-up")
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    for code in CASES.values():  # fills numba's cache and the OS's file cache
        seconds_to_first_step(code)
    # Interleaved, so a slow spell of the machine falls on every case alike.
    times: dict[str, list[float]] = {label: [] for label in CASES}
    for _ in range(args.repeats):
        for label, code in CASES.items():
            times[label].append(seconds_to_first_step(code))
    pendulum = statistics.median(times["Pendulum-v1, gym.make"])
    print(f"new process to the end of the first step (s, median of {args.repeats})")
    for label, runs in times.items():
        median = statistics.median(runs)
        print(f"  {label:<40}{median:>7.2f}   {median / pendulum:.1f}x Pendulum-v1")


if __name__ == "__main__":
    run_command(main)
