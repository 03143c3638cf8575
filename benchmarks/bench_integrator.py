"""Cost of one control step of the integrator, against references measured in the same run.

Prints medians over repeats (these machines are noisy) and ratios:

* rail_env one passive control step (dt = 5 ms, default sub-steps, weighting filter on);
* Gymnasium's Pendulum-v1 ``step`` (the raw env, and through ``gym.make`` with its wrappers);
* the same bogie stepped the way a user might without this project: SciPy ``solve_ivp``
  (RK45) over each control step;
* the batched integrator at N = 1, 64, 1024, 4096, in system-steps/s.

Run: ``python benchmarks/bench_integrator.py`` (or ``make bench``).
"""

from __future__ import annotations

import argparse
import functools
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray
from scipy.integrate import solve_ivp
from timing import seconds_per_call

from rail_env.files import run_command
from rail_env.integrator import RK4Integrator
from rail_env.system import SuspensionSystem
from rail_env.tracks import StepTrack


def main() -> None:
    dt = 0.005
    results: dict[str, float] = {}
    for actuator in ("ideal", "hydraulic"):
        system = SuspensionSystem(actuator=actuator)
        integ = RK4Integrator(system, dt=dt)
        track = StepTrack(0.01, 0.0)
        state = {"z": system.initial_state(), "w": integ.initial_filter_state(), "t": 0.0}
        cmd = np.zeros((1, 1))

        def bogie_step(
            integ: RK4Integrator = integ,
            track: StepTrack = track,
            state: dict[str, Any] = state,
            cmd: NDArray[np.float64] = cmd,
        ) -> None:
            levels = track.level(state["t"] + integ.stage_offsets)[None]
            res = integ.step(state["z"], cmd, levels, state["w"])
            state["z"], state["w"] = res.state, res.filter_state
            state["t"] += integ.dt

        results[f"bogie_{actuator}"] = seconds_per_call(
            bogie_step, 2000 if actuator == "ideal" else 100
        )
        if actuator == "ideal":
            # The env evaluates the track for 64 steps at once; the step alone:
            levels = track.level(0.1 + integ.stage_offsets)[None]
            z, w = system.initial_state(), integ.initial_filter_state()
            results["bogie_step_only"] = seconds_per_call(
                functools.partial(integ.step, z, cmd, levels, w), 2000
            )
    print(f"integrator: {integ.substeps} RK4 sub-steps per {dt * 1e3:g} ms control step")

    raw = gym.make("Pendulum-v1").unwrapped
    raw.reset(seed=0)
    wrapped = gym.make("Pendulum-v1")
    wrapped.reset(seed=0)
    action = np.zeros(1, dtype=np.float32)
    results["pendulum_raw"] = seconds_per_call(lambda: raw.step(action), 5000)

    def pendulum_wrapped() -> None:
        _, _, term, trunc, _ = wrapped.step(action)
        if term or trunc:
            wrapped.reset()

    results["pendulum_make"] = seconds_per_call(pendulum_wrapped, 5000)

    system = SuspensionSystem()
    a, b_t = system.state_matrix, system.track_vector
    naive: dict[str, Any] = {"x": np.zeros(6), "t": 0.0}

    def scipy_step() -> None:
        t0 = naive["t"]
        sol = solve_ivp(
            lambda t, x: a @ x + b_t * 0.01, (t0, t0 + dt), naive["x"], rtol=1e-8, atol=1e-12
        )
        naive["x"], naive["t"] = sol.y[:, -1], t0 + dt

    results["scipy_solve_ivp"] = seconds_per_call(scipy_step, 50, repeats=5)

    print(f"{'what':<42}{'us/step':>10}{'ratio to bogie':>16}")
    base = results["bogie_ideal"]
    labels = {
        "bogie_ideal": "rail_env step, ideal actuator",
        "bogie_step_only": "  the same, track levels precomputed",
        "bogie_hydraulic": "rail_env step, hydraulic actuator",
        "pendulum_raw": "Pendulum-v1 step (raw env)",
        "pendulum_make": "Pendulum-v1 step (gym.make)",
        "scipy_solve_ivp": "naive SciPy solve_ivp per control step",
    }
    for key, label in labels.items():
        print(f"{label:<42}{results[key] * 1e6:>10.1f}{results[key] / base:>16.1f}")

    print(f"\n{'batched (ideal), N':<20}{'system-steps/s':>16}{'vs N=1':>10}")
    single = None
    for n in (1, 64, 1024, 4096):
        integ = RK4Integrator(system, dt=dt)
        z, w = system.initial_state(n), integ.initial_filter_state(n)
        cmd = np.zeros((n, 1))
        levels = np.full((n, integ.n_levels), 0.01)
        sec = seconds_per_call(
            functools.partial(integ.step, z, cmd, levels, w), 200 if n < 1024 else 30
        )
        rate = n / sec
        single = single or rate
        print(f"{n:<20}{rate:>16.3g}{rate / single:>10.0f}")


if __name__ == "__main__":
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args()
    run_command(main)
