"""Writing a benchmark's JSON report, shared by the benchmark scripts."""

from __future__ import annotations

import sys
from pathlib import Path

from agents.cli import disk_failure, disk_failures_exit
from rail_env.files import write_text_atomic


def write_report(out: Path, text: str) -> None:
    """Write ``text`` (the report's JSON) to ``out`` atomically, making its folder.

    A full, over-quota or read-only disk does not lose a run that may have taken hours:
    the JSON goes to stdout, and one line on stderr says so; the exit status is 1.

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> from report import write_report
    >>> with tempfile.TemporaryDirectory() as folder:
    ...     write_report(Path(folder) / "runs" / "demo.json", '{"a_w": 0.08}')
    ...     print((Path(folder) / "runs" / "demo.json").read_text())
    {"a_w": 0.08}
    """
    prog = Path(sys.argv[0]).name or "benchmark"
    with disk_failures_exit(prog, out, lambda: "the report is the JSON printed above"):
        try:
            out.parent.mkdir(exist_ok=True)
            write_text_atomic(out, text)
        except Exception as exc:
            if disk_failure(exc) is not None:
                print(text, flush=True)
            raise
