"""What a measured preview is worth: the preview MPC against its preview's errors.

    python benchmarks/preview_error.py [--placements secondary primary both] [--episodes 16]

On the held-out random tracks of ``ppo_vs_baselines.py``, per placement (ideal
actuator, sensors observation), prints the ISO 2631-1 weighted RMS coach acceleration
a_w of the tuned PID and the blind MPC, and of the preview MPC
(:class:`agents.mpc.PreviewMPCController`, which weighs the preview against its level
and position errors) with 0.1 and 0.5 s of preview measured with

* a level error fixed along the track (``preview_error``) of 0 to 2 mm RMS;
* a position error an episode (``preview_offset``) of 0.5 and 1 m RMS;

and how far below the PID each is: how good a track map or a look-ahead sensor must
be for the preview to pay. Writes the numbers to ``runs/preview_error.json`` (``-ep<N>`` for
another ``--episodes``), keeping the placements an earlier run of other ``--placements``
wrote there.
"""

from __future__ import annotations

import gymnasium as gym
from comfort_floor import a_w, parse_args, write_results

import rail_env  # noqa: F401
from agents import make_controller
from agents.mpc import PreviewMPCController
from rail_env.files import run_command

PREVIEW_SECONDS = (0.1, 0.5)
LEVEL_ERRORS = (0.0, 0.00025, 0.0005, 0.001, 0.002)  # m RMS
POSITION_ERRORS = (0.5, 1.0)  # m RMS


def main() -> None:
    args = parse_args(__doc__.splitlines()[0])
    cases = [{"preview_error": e} for e in LEVEL_ERRORS]
    cases += [{"preview_offset": o} for o in POSITION_ERRORS]
    results = {}
    for placement in args.placements:
        kw = {"placement": placement}
        env = gym.make("QuarterBogie-v0", **kw)
        pid = a_w(make_controller("pid", env), kw, args.episodes)
        mpc = a_w(make_controller("mpc", env), kw, args.episodes)
        print(
            f"\n{placement}: PID a_w {pid:.4f} m/s², MPC {mpc:.4f} ({100 * (1 - mpc / pid):+.1f} %)"
        )
        print("  preview MPC, a_w (vs PID)" + "".join(f"{f'{s:g} s':>22}" for s in PREVIEW_SECONDS))
        rows = []
        for case in cases:
            row: dict[str, float] = {**case}
            for ahead in PREVIEW_SECONDS:
                kw_ahead = {**kw, "preview_seconds": ahead, **case}
                ctrl = PreviewMPCController.from_env(gym.make("QuarterBogie-v0", **kw_ahead))
                row[f"a_w_{ahead:g}"] = a_w(ctrl, kw_ahead, args.episodes)
            rows.append(row)
            ((name, value),) = case.items()
            label = (
                f"level error {1000 * value:g} mm"
                if name == "preview_error"
                else f"position error {value:g} m"
            )
            cells = "".join(
                f"{row[f'a_w_{s:g}']:>12.4f} ({100 * (1 - row[f'a_w_{s:g}'] / pid):+5.1f} %)"
                for s in PREVIEW_SECONDS
            )
            print(f"  {label:<26}{cells}", flush=True)
        results[placement] = {"pid": pid, "mpc": mpc, "preview_mpc": rows}
    write_results("preview_error", args.episodes, results)


if __name__ == "__main__":
    run_command(main)
