"""Write ``examples/fra4_synthetic_section.csv``, a synthetic section in a measured one's format.

Not a measurement: 600 m of random vertical irregularity drawn from the FRA class 4 PSD
(:func:`rail_env.tracks.random_profile`, seed 7), sampled every 0.25 m (a common
track-recording spacing), levels rounded to 0.01 mm, from chainage 12,000 m.
Use it to try the profile path before you have a measured section::

    python examples/make_fra4_synthetic_section.py            # rewrites the shipped file
    python evaluate.py --placement secondary --controllers passive,pid,lqg \\
        --profile examples/fra4_synthetic_section.csv --profile-speed 30
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from rail_env.files import run_command
from rail_env.tracks import ProfileTrack, random_profile

SPECTRUM, LENGTH_M, SPACING_M, SEED = "fra4", 600.0, 0.25, 7
CHAINAGE_M = 12_000.0  # a section starts anywhere: the run starts at its first sample
SHIPPED = Path(__file__).resolve().parent / "fra4_synthetic_section.csv"


def section() -> ProfileTrack:
    """The section as a track (at 30 m/s; the speed is not in the file)."""
    x, z = random_profile(SPECTRUM, LENGTH_M, SPACING_M, np.random.default_rng(SEED))
    return ProfileTrack(CHAINAGE_M + x, np.round(z, 5) + 0.0, speed=30.0)  # + 0.0: no -0.0


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0].replace("``", ""))
    parser.add_argument("--out", type=Path, default=SHIPPED, help=f"default: {SHIPPED}")
    out = parser.parse_args(argv).out
    try:
        path = section().to_csv(out)
    except OSError as exc:  # a folder, or a place that cannot be written
        parser.error(f"cannot write {out}: {exc.strerror or exc}")
    print(f"wrote {path}")
    return path


if __name__ == "__main__":
    run_command(main)
