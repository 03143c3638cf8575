"""The paper's experiment: the passive quarter bogie under a step of the track.

Prints peak, time of peak and 2 % / 5 % settling times of coach, frame and wheel,
integrated with :mod:`rail_env`'s RK4 and checked against the exact matrix-exponential
solution. Run: ``python -m rail_env.demo [--amplitude 0.01] [--set coach_mass=12000]``.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from rail_env.files import run_command
from rail_env.integrator import RK4Integrator
from rail_env.metrics import settling_time
from rail_env.params import BogieParams, add_set_argument, params_of_set
from rail_env.system import SuspensionSystem
from rail_env.tracks import StepTrack
from rail_env.user_warnings import warnings_said_once

MASSES = ("coach", "frame", "wheel")
MAX_SECONDS = 96.0  # a mass that has not settled by then shows as "> 96"


def passive_step(
    amplitude: float = 1.0,
    seconds: float = 3.0,
    dt: float = 0.0005,
    params: BogieParams | None = None,
) -> tuple[NDArray[np.floating[Any]], NDArray[np.float64]]:
    """Integrate the passive bogie (Table I's, or ``params``) under a step at t = 0;
    returns ``(t, states)``."""
    system = SuspensionSystem(params)
    integ = RK4Integrator(system, dt=dt)
    track = StepTrack(amplitude, 0.0)
    n = round(seconds / dt)
    z, w = system.initial_state(), integ.initial_filter_state()
    states = np.zeros((n + 1, system.n_states))
    for k in range(n):
        res = integ.step_track(z, np.zeros((1, 1)), k * dt, track, w)
        z, w = res.state, res.filter_state
        states[k + 1] = z[0]
    return np.arange(n + 1) * dt, states


@warnings_said_once("python -m rail_env.demo")
def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m rail_env.demo", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--amplitude", type=float, default=1.0, help="step height, m (1 = paper)")
    add_set_argument(parser)
    args = parser.parse_args(argv)
    params = params_of_set(parser, args)
    if not (np.isfinite(args.amplitude) and args.amplitude != 0):
        parser.error(
            f"--amplitude must be a finite step height other than 0, m, got {args.amplitude}"
        )
    system = SuspensionSystem(params)
    seconds = 3.0  # the paper's; doubled until every mass has settled within 2 %
    while True:
        try:
            t, x = passive_step(args.amplitude, seconds=seconds, params=params)
        except ValueError as exc:  # too stiff or too light a bogie for RK4 here
            parser.error(f"--set: {exc}")
        settled = [settling_time(t, x[:, i], args.amplitude, 0.02) for i in range(3)]
        if not np.any(np.isnan(settled)) or seconds >= MAX_SECONDS:
            break
        seconds *= 2
    a, b = system.state_matrix, system.track_vector
    exact = np.array([np.linalg.solve(a, (expm(a * tk) - np.eye(6)) @ b) for tk in t[::20]])
    error = np.max(np.abs(x[::20, :3] - args.amplitude * exact[:, :3]))
    changed = params.changed_text()
    bogie = f" ({changed})" if changed else ""
    print(f"Passive quarter ICF bogie{bogie}, track step of {args.amplitude:g} m at t = 0")
    print(f"{'mass':<8}{'peak (m)':>12}{'t_peak (s)':>12}{'2 % (s)':>10}{'5 % (s)':>10}")
    for i, name in enumerate(MASSES):
        u = x[:, i]
        peak = int(np.argmax(u * np.sign(args.amplitude)))  # the overshoot: down for a dip
        times = [settling_time(t, u, args.amplitude, band) for band in (0.02, 0.05)]
        shown = [f"> {seconds:g}" if math.isnan(s) else f"{s:.3f}" for s in times]
        print(f"{name:<8}{u[peak]:>12.4g}{t[peak]:>12.3f}{shown[0]:>10}{shown[1]:>10}")
    print(
        f"max |RK4 - matrix exponential| over {seconds:g} s: "
        f"{error / abs(args.amplitude):.2e} x amplitude"
    )


if __name__ == "__main__":
    run_command(main)
