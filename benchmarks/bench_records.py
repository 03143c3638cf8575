"""Reading a long CSV record, against NumPy's ``loadtxt`` of the same file (medians).

Writes a record of ``--rows`` rows (time, acceleration: a 1 kHz ride; and distance,
level: a track profile at 0.25 m, in metres and in millimetres) and prints, as medians
of ``--repeats`` runs:

* ``rail_env.records.read_columns`` (what ``ProfileTrack.from_csv`` and ``python -m
  rail_env.comfort`` read with): NumPy's C reader for the numbers, after the header's
  checks;
* the same file read row by row (``csv`` and ``float`` per cell: the reader that names
  the line of a bad row, and reads cells in mm from their text);
* ``np.loadtxt`` alone, the reference: what no check costs.

A fourth record is the ride written as a spreadsheet in a German or French locale
writes CSV: semicolons between the cells, decimal commas; a fifth, the ride with its
times in double quotes and a comma ending each line, as some loggers write.

Run: ``python benchmarks/bench_records.py [--rows N]``.
"""

from __future__ import annotations

import argparse
import functools
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from rail_env import records
from rail_env.files import escape_unencodable_output, run_command


def _median_seconds(read: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        read()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def _row_by_row(path: Path, columns: dict[str, str], increasing: str) -> object:
    with path.open(newline="", encoding="utf-8-sig") as handle:
        return records._read_rows(path, handle, columns, "record", increasing, "", (), False)


def _loadtxt(path: Path, delimiter: str, ended: bool = False) -> object:
    if ended:  # the two cells, quotes read (NumPy leaves the empty third)
        return np.loadtxt(path, delimiter=",", skiprows=1, usecols=(0, 1), quotechar='"')
    if delimiter == ",":
        return np.loadtxt(path, delimiter=",", skiprows=1)
    with path.open() as handle:  # decimal commas: points for NumPy, as read_columns does
        return np.loadtxt(
            (line.replace(",", ".") for line in handle), delimiter=delimiter, skiprows=1
        )


def measure(rows: int, repeats: int, folder: Path) -> dict[str, dict[str, float]]:
    """Seconds (medians) per reader and record, in a record of ``rows`` rows."""
    rng = np.random.default_rng(0)
    ride_columns, profile_columns = {"time": "s", "az": "m/s²"}, {"distance": "m", "level": "m"}

    def rides() -> NDArray[np.float64]:  # a 1 kHz ride, drawn anew for each record
        return np.c_[np.arange(rows) / 1000.0, rng.normal(0.0, 0.3, rows)]

    def profile(scale: float) -> NDArray[np.float64]:  # every 0.25 m, in m x scale
        return np.c_[np.arange(rows) * 0.25, scale * np.cumsum(rng.normal(0.0, 1e-4, rows))]

    cases = {  # name: (columns, header, table)
        "ride, 1 kHz (time, az)": (ride_columns, "time,az", rides()),
        "profile, 0.25 m (distance, level)": (profile_columns, "distance,level", profile(1.0)),
        "profile in mm (distance, level (mm))": (
            profile_columns,
            "distance,level (mm)",
            profile(1e3),
        ),
        "ride, semicolons and decimal commas": (ride_columns, "time;az", rides()),
        'ride, "times" quoted, lines end in ,': (ride_columns, "time,az,", rides()),
    }
    out: dict[str, dict[str, float]] = {}
    for name, (columns, header, table) in cases.items():
        path = folder / "record.csv"
        delimiter = ";" if ";" in header else ","
        np.savetxt(path, table, delimiter=delimiter, header=header, comments="", fmt="%.9g")
        if delimiter == ";":  # as a spreadsheet in a German or French locale writes it
            path.write_text(path.read_text().replace(".", ","))
        ended = header.endswith(",")
        if ended:  # "0.001",0.25, : the time quoted, and an empty cell ending the line
            head, *lines = path.read_text().splitlines()
            path.write_text(
                "\n".join([head, *(f'"{t}",{a},' for t, a in (x.split(",") for x in lines))]) + "\n"
            )
        first = next(iter(columns))
        readers: dict[str, Callable[[], object]] = {
            "read_columns": functools.partial(
                records.read_columns, path, columns, "record", increasing=first
            ),
            "row by row": functools.partial(_row_by_row, path, columns, first),
            "np.loadtxt": functools.partial(_loadtxt, path, delimiter, ended),
        }
        out[name] = {what: _median_seconds(read, repeats) for what, read in readers.items()}
    return out


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    parser = argparse.ArgumentParser(prog="bench_records.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("--rows", type=int, default=1_000_000, help="rows of each record")
    parser.add_argument("--repeats", type=int, default=3, help="runs of each reader")
    args = parser.parse_args(argv)
    if args.rows < 2:
        parser.error(f"--rows must be >= 2, got {args.rows}")
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    escape_unencodable_output()
    with tempfile.TemporaryDirectory() as folder:
        results = measure(args.rows, args.repeats, Path(folder))
    print(f"{args.rows:,} rows, medians of {args.repeats} runs (s; x np.loadtxt's time)")
    print(f"{'record':<38} {'read_columns':>16} {'row by row':>16} {'np.loadtxt':>11}")
    for name, r in results.items():
        ref = r["np.loadtxt"]
        print(
            f"{name:<38} {r['read_columns']:>8.3f} ({r['read_columns'] / ref:4.1f}x) "
            f"{r['row by row']:>8.3f} ({r['row by row'] / ref:4.1f}x) {ref:>11.3f}"
        )
    return results


if __name__ == "__main__":
    run_command(main)
