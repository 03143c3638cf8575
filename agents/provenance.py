"""Which code made a result: the project's version and git commit, and the libraries'.

``train.py`` adds one entry to a run's ``provenance.yaml`` each time it trains the run
(a resume adds another); ``evaluate.py`` keeps the evaluation's own in ``metrics.json``
and notes a PPO run trained by other code than it runs. The simulator changes with the
code, so a figure is only comparable with figures of the same commit.
"""

from __future__ import annotations

import functools
import platform
import subprocess
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import Any

import yaml

from rail_env.files import write_text_atomic

ROOT = Path(__file__).resolve().parent.parent  # the checkout, if the project runs from one
PROJECT = "rail-suspension-rl"
PACKAGES = ("numpy", "scipy", "gymnasium", "stable-baselines3", "torch", "numba")


def _version(package: str) -> str | None:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


def _git(*args: str) -> str | None:
    """``git -C ROOT *args``'s output, or None if git or the checkout is missing."""
    try:
        done = subprocess.run(
            ["git", "-C", str(ROOT), *args], capture_output=True, text=True, timeout=30
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


@functools.cache
def code_version() -> dict[str, Any]:
    """The project's version, its git commit (None outside a checkout of it) and whether
    tracked files differed from that commit, Python's and the libraries' versions.

    Examples
    --------
    >>> from agents.provenance import code_version
    >>> sorted(code_version())
    ['git_commit', 'git_dirty', 'packages', 'project', 'python']
    """
    top = _git("rev-parse", "--show-toplevel")
    inside = top is not None and Path(top).resolve() == ROOT  # not a repository around it
    commit = _git("rev-parse", "HEAD") if inside else None
    changes = _git("status", "--porcelain", "--untracked-files=no") if commit else None
    return {
        "project": _version(PROJECT),
        "git_commit": commit,
        "git_dirty": None if changes is None else bool(changes),
        "python": platform.python_version(),
        "packages": {name: _version(name) for name in PACKAGES},
    }


def describe(version: dict[str, Any]) -> str:
    """``code_version()``'s commit in a few words: ``commit 1a2b3c4d`` (and ``(with
    uncommitted changes)``), or ``version 0.1.0 (no git commit)``."""
    commit = version.get("git_commit")
    if not commit:
        return f"version {version.get('project')} (no git commit)"
    dirty = " (with uncommitted changes)" if version.get("git_dirty") else ""
    return f"commit {commit[:8]}{dirty}"


def read_sessions(path: Path) -> list[dict[str, Any]]:
    """The entries of a ``provenance.yaml`` ([] if it is missing or not one)."""
    try:
        sessions = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError):
        return []
    if not isinstance(sessions, list):
        return []
    return [s for s in sessions if isinstance(s, dict)]


def record_session(path: Path, command: str) -> None:
    """Add this process's :func:`code_version`, the command and the time (UTC) to
    ``path`` (a ``provenance.yaml``), written atomically."""
    started = datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    entry = {"command": command, "started": started, **code_version()}
    text = yaml.safe_dump([*read_sessions(path), entry], sort_keys=False)
    write_text_atomic(path, text)


def trained_by_other_code(run_dir: Path, run: str = "The PPO run") -> str:
    """A note if the last training of ``run_dir`` ran other code than this process (another
    commit, or uncommitted changes), else ''; ``run`` names the run in it."""
    sessions = read_sessions(run_dir / "provenance.yaml")
    if not sessions:
        return ""
    trained, now = sessions[-1], code_version()
    keys = ("git_commit", "project")  # outside a checkout, the version alone
    same = all(trained.get(k) == now[k] for k in keys) and not trained.get("git_dirty")
    if same and not now["git_dirty"]:
        return ""
    return (
        f"{run} was trained by {describe(trained)}; this evaluation runs "
        f"{describe(now)}. The env may differ between them"
    )
