"""The paper's experiment: the passive quarter bogie under a step of the track.

Prints peak, time of peak and 2 % / 5 % settling times of coach, frame and wheel,
integrated with :mod:`rail_env`'s RK4 and checked against the exact matrix-exponential
solution. Run: ``python -m rail_env.demo [--amplitude 0.01]``.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from rail_env.files import escape_unencodable_output
from rail_env.integrator import RK4Integrator
from rail_env.metrics import settling_time
from rail_env.system import SuspensionSystem
from rail_env.tracks import StepTrack

MASSES = ("coach", "frame", "wheel")


def passive_step(
    amplitude: float = 1.0, seconds: float = 3.0, dt: float = 0.0005
) -> tuple[NDArray[np.floating[Any]], NDArray[np.float64]]:
    """Integrate the passive bogie under a step at t = 0; returns ``(t, states)``."""
    system = SuspensionSystem()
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


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m rail_env.demo", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--amplitude", type=float, default=1.0, help="step height, m (1 = paper)")
    args = parser.parse_args(argv)
    if not (np.isfinite(args.amplitude) and args.amplitude != 0):
        parser.error(
            f"--amplitude must be a finite step height other than 0, m, got {args.amplitude}"
        )
    t, x = passive_step(args.amplitude)
    system = SuspensionSystem()
    a, b = system.state_matrix, system.track_vector
    exact = np.array([np.linalg.solve(a, (expm(a * tk) - np.eye(6)) @ b) for tk in t[::20]])
    error = np.max(np.abs(x[::20, :3] - args.amplitude * exact[:, :3]))
    print(f"Passive quarter ICF bogie, track step of {args.amplitude:g} m at t = 0")
    print(f"{'mass':<8}{'peak (m)':>12}{'t_peak (s)':>12}{'2 % (s)':>10}{'5 % (s)':>10}")
    for i, name in enumerate(MASSES):
        u = x[:, i]
        peak = int(np.argmax(u * np.sign(args.amplitude)))  # the overshoot: down for a dip
        print(
            f"{name:<8}{u[peak]:>12.4g}{t[peak]:>12.3f}"
            f"{settling_time(t, u, args.amplitude, 0.02):>10.3f}"
            f"{settling_time(t, u, args.amplitude, 0.05):>10.3f}"
        )
    print(f"max |RK4 - matrix exponential| over 3 s: {error / abs(args.amplitude):.2e} x amplitude")


if __name__ == "__main__":
    escape_unencodable_output()
    main()
