"""What the command lines (train.py, evaluate.py, tune_ppo.py, ``python -m agents.tune``)
share."""

from __future__ import annotations

import _thread
import argparse
import contextlib
import errno
import math
import os
import signal
import sqlite3
import sys
import threading
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rail_env.comfort import WEIGHTINGS
from rail_env.files import STOP_SIGNALS, writable_folder
from rail_env.scenarios import PROFILE_START_RANDOM, is_profile

if TYPE_CHECKING:
    from rail_env.envs.core import EnvConfig


def add_weighting_flag(parser: argparse.ArgumentParser, usage: str) -> None:
    """``--weighting``: the frequency weighting of the reward's comfort term (env
    ``weighting``); ``usage`` ends the help ("as train.py --weighting", say)."""
    parser.add_argument(
        "--weighting",
        choices=WEIGHTINGS,
        default=None,
        help="the frequency weighting of the reward's comfort term (env weighting): Wk, ISO "
        "2631-1; Wb, EN 12299; Sperling, the B(f) of Sperling's Wz, so the reward follows "
        f"Wz{usage} (default: Wk)",
    )


def add_profile_start_flag(parser: argparse.ArgumentParser, episodes: str) -> None:
    """``--profile-start``: where on a profile CSV (``--track``) each of ``episodes``
    ("training episode", say) starts (env ``profile_start``)."""
    parser.add_argument(
        "--profile-start",
        type=profile_start_arg,
        default=None,
        metavar="M|random",
        help=f"where on a profile CSV (--track) each {episodes} starts: m past its first "
        "sample, or random, drawn per episode over the whole section (env profile_start; "
        "default for a profile: random)",
    )


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """argparse's defaults formatter, without "(default: None)", "(default: False)" or a
    second default where the help already states one, and without the double
    backquotes of reST literals in a description taken from a docstring.

    Examples
    --------
    >>> import argparse
    >>> from agents.cli import HelpFormatter
    >>> parser = argparse.ArgumentParser(prog="x", formatter_class=HelpFormatter)
    >>> _ = parser.add_argument("--seed", type=int, default=0, help="seed")
    >>> _ = parser.add_argument("--out", default=None, help="folder (default: runs/)")
    >>> _ = parser.add_argument("--quiet", action="store_true", help="no output")
    >>> text = parser.format_help()
    >>> "seed (default: 0)" in text, text.count("default"), "False" in text
    (True, 2, False)
    >>> parser.description = "As the RL Zoo's ``--optimize``."
    >>> "As the RL Zoo's --optimize." in parser.format_help()
    True
    """

    def _format_text(self, text: str) -> str:
        return super()._format_text(text.replace("``", ""))

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        default = action.default
        unset = default is None or default is False or default is argparse.SUPPRESS
        if "default" in text or unset or (isinstance(default, list) and not default):
            return text
        return super()._get_help_string(action)


def step_count(text: str) -> int:
    """An argparse type for a number of steps: ``2000000``, ``2_000_000`` or ``2e6``.

    Examples
    --------
    >>> from agents.cli import step_count
    >>> step_count("2e6"), step_count("2_000_000"), step_count("512")
    (2000000, 2000000, 512)
    """
    try:
        return int(text)
    except ValueError:
        pass
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value.is_integer():  # NaN, inf and 1.5 alike
        raise argparse.ArgumentTypeError(f"not a whole number of steps: {text!r}")
    return int(value)


def check_rms_flags(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """``parser.error`` for any of ``--sensor-noise``, ``--preview-error`` and
    ``--preview-offset`` in ``args`` that is given but not a finite RMS >= 0."""
    for name in ("sensor_noise", "preview_error", "preview_offset"):
        value = getattr(args, name, None)
        if value is not None and not (0 <= value < float("inf")):
            parser.error(f"--{name.replace('_', '-')} must be a finite RMS >= 0, got {value}")


def add_random_track_argument(parser: argparse.ArgumentParser) -> None:
    """``--random-track SPECTRUM@SPEED`` (repeatable): the held-out random tracks'
    spectra and speeds; :func:`random_cases` reads it."""
    from agents.evaluation import RANDOM_CASES
    from rail_env.tracks import SPECTRA

    parser.add_argument(
        "--random-track",
        action="append",
        default=None,
        metavar="SPECTRUM@SPEED",
        help="the random tracks' spectrum and speed in m/s (fra6@50; the spectra: "
        f"{', '.join(SPECTRA)}); repeat for several, the episodes cycling through them "
        "(default: " + ", ".join(f"{s}@{v:g}" for s, v in RANDOM_CASES) + ")",
    )


def random_cases(
    parser: argparse.ArgumentParser, args: argparse.Namespace
) -> tuple[tuple[str, float], ...]:
    """The ``(spectrum, speed m/s)`` cases of ``--random-track``, or the default ones;
    ``parser.error`` naming a bad one and what is valid."""
    from agents.evaluation import RANDOM_CASES, parse_random_case

    if not args.random_track:
        return RANDOM_CASES
    cases = []
    for text in args.random_track:
        try:
            cases.append(parse_random_case(text))
        except ValueError as exc:
            parser.error(f"--random-track {text}: {exc}")
    return tuple(cases)


def line_flags_unused(args: argparse.Namespace, track: str) -> str:
    """The error for ``--spectrum``/``--speed`` given for ``track`` tracks they do not set
    (``mixed`` draws its own; a step has neither), else ''.

    Examples
    --------
    >>> import argparse
    >>> from agents.cli import line_flags_unused
    >>> line_flags_unused(argparse.Namespace(spectrum="fra6", speed=None), "random")
    ''
    >>> line_flags_unused(argparse.Namespace(spectrum=None, speed=40.0), "mixed")[:41]
    "--speed has no effect on 'mixed' training"
    """
    used_by = {"spectrum": ("random",), "speed": ("random", "bump")}
    profile = is_profile(track)  # a profile runs at a speed too
    unused = [
        f"--{name}"
        for name, kinds in used_by.items()
        if getattr(args, name, None) is not None
        and track not in kinds
        and not (name == "speed" and profile)
    ]
    if not unused:
        return ""
    verb = "have" if len(unused) > 1 else "has"
    return (
        f"{' and '.join(unused)} {verb} no effect on {track!r} training tracks (the "
        "spectrum is the random tracks'; the speed the random, bump and profile tracks')"
    )


def profile_start_arg(text: str) -> float | str:
    """``--profile-start``: ``random``, or a distance >= 0 m.

    Examples
    --------
    >>> from agents.cli import profile_start_arg
    >>> profile_start_arg("random"), profile_start_arg("250")
    ('random', 250.0)
    """
    if text == PROFILE_START_RANDOM:
        return text
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(
            f"must be a distance >= 0 m past the profile's first sample, or "
            f"{PROFILE_START_RANDOM}; got {text!r}"
        )
    return value


def set_profile_start(env: dict[str, Any], given: float | str | None) -> None:
    """Set a training env's ``profile_start`` (env kwargs, in place): ``given`` on a
    profile CSV, else the env's own, else ``random``; ValueError if ``given`` for tracks
    that are not a profile.

    A profile's first ``episode_seconds`` alone, every episode, would train (or tune) on
    a few hundred metres of it: by default each episode starts somewhere else.

    Examples
    --------
    >>> from agents.cli import set_profile_start
    >>> env = {"track": "line.csv"}
    >>> set_profile_start(env, None)
    >>> env["profile_start"]
    'random'
    >>> set_profile_start({"track": "random"}, 10.0)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    ValueError: --profile-start has no effect on 'random' training tracks: it places ...
    """
    track = str(env.get("track", "mixed"))
    if is_profile(track):
        default = env.get("profile_start", PROFILE_START_RANDOM)
        env["profile_start"] = given if given is not None else default
    elif given is not None:
        raise ValueError(
            f"--profile-start has no effect on {track!r} training tracks: it places the "
            "episodes on a profile CSV (--track FILE.csv)"
        )


def check_out_folder(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """``parser.error`` if ``args.out`` names an existing file: an output folder is made
    if missing, but a file there is the user's, and is kept."""
    out = getattr(args, "out", None)
    if out is not None and out.exists() and not out.is_dir():
        parser.error(f"--out {out} is a file, not a folder (the folder is made if missing)")


def check_env_of(
    env: Mapping[str, Any], config: Path | None, without_file: Callable[[], Mapping[str, Any]]
) -> EnvConfig:
    """``check_env_kwargs(**env)``, its error naming the hyperparameter file ``config``
    when the file's env is at fault: when the same command without the file, whose env
    ``without_file()`` gives, is not refused. Without that, an env argument of the file
    read as if the command line had given it."""
    from rail_env.envs.core import check_env_kwargs

    try:
        return check_env_kwargs(**env)
    except (ValueError, TypeError) as exc:
        if config is None:
            raise
        try:
            check_env_kwargs(**without_file())
        except (ValueError, TypeError):
            raise exc from None
        raise type(exc)(f"hyperparameter file {config}: its env: {exc}") from None


def check_gains_dir(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """``parser.error`` if ``args.gains_dir`` is given but not a folder; None in its place
    if it is the shipped gains' own folder (``agents/gains``): those are the shipped
    gains, not a folder of the user's."""
    from agents.base import is_shipped_gains_folder

    folder = getattr(args, "gains_dir", None)
    if folder is not None and not folder.is_dir():
        parser.error(
            f"--gains-dir {folder} is not a folder (python -m agents.tune --write-gains "
            "--gains-dir DIR writes one)"
        )
    if folder is not None and is_shipped_gains_folder(folder):
        args.gains_dir = None


def writable_or_exit(prog: str, folder: Path, what: str, hint: str = "") -> None:
    """:func:`~rail_env.files.writable_folder`, or a usage error (``<prog>: error: ...``,
    then ``hint``; exit 2) before any work, so none is lost."""
    try:
        writable_folder(folder, what)
    except ValueError as exc:
        print(f"{prog}: error: {exc}{hint}", file=sys.stderr)
        raise SystemExit(2) from None


# A disk that cannot take the files: full, over its quota (no EDQUOT on Windows), or
# mounted read-only.
DISK_ERRNOS = frozenset({errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC), errno.EROFS})
SQLITE_FULL = 13  # SQLite's "database or disk is full" (sqlite3.SQLITE_FULL from 3.11)


def disk_failure(exc: BaseException) -> OSError | None:
    """The OSError of a full, over-quota or read-only disk behind ``exc``: ``exc``
    itself, or one it was raised from or while handling (torch's zip writer turns it into
    a RuntimeError, Pillow's PNG writer into an AttributeError's handling), or SQLite's
    "database or disk is full" as an OSError of ENOSPC; else None.

    Examples
    --------
    >>> import errno, os
    >>> from agents.cli import disk_failure
    >>> full = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    >>> try:
    ...     try:
    ...         raise full
    ...     except OSError as exc:
    ...         raise RuntimeError("unexpected pos 73920 vs 73808") from exc
    ... except RuntimeError as wrapped:
    ...     disk_failure(wrapped) is full
    True
    >>> disk_failure(FileNotFoundError(errno.ENOENT, "No such file")) is None
    True
    """
    seen: set[int] = set()
    current: BaseException | None = exc
    while current is not None and id(current) not in seen:
        seen.add(id(current))
        if isinstance(current, OSError) and current.errno in DISK_ERRNOS:
            return current
        if isinstance(current, sqlite3.OperationalError) and (
            getattr(current, "sqlite_errorcode", None) == SQLITE_FULL  # Python 3.11+
            or "database or disk is full" in str(current)
        ):  # an Optuna study's SQLite file on the full disk
            return OSError(errno.ENOSPC, f"{os.strerror(errno.ENOSPC)} (SQLite: {current})")
        current = current.__cause__ or current.__context__
    return None


@contextlib.contextmanager
def thread_disk_failures_said(prog: str, what: str) -> Iterator[None]:
    """A full, over-quota or read-only disk (:func:`disk_failure`) that ends another
    thread in the block (Optuna's heartbeat, say) is one line on stderr, ``<prog>:
    warning: <what>: <reason>``, not the thread's traceback; other errors in threads are
    printed as Python prints them.

    Examples
    --------
    >>> import errno, os, sys, threading
    >>> from agents.cli import thread_disk_failures_said
    >>> def write():
    ...     raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    >>> saved, sys.stderr = sys.stderr, sys.stdout  # (the line shown here)
    >>> with thread_disk_failures_said("demo.py", "cannot record the heartbeat"):
    ...     worker = threading.Thread(target=write)
    ...     worker.start()
    ...     worker.join()
    demo.py: warning: cannot record the heartbeat: No space left on device
    >>> sys.stderr = saved
    """
    previous = threading.excepthook

    def said(args: Any) -> None:
        failed = disk_failure(args.exc_value) if args.exc_value is not None else None
        if failed is None:
            previous(args)
        else:
            print(f"{prog}: warning: {what}: {failed.strerror}", file=sys.stderr)

    threading.excepthook = said
    try:
        yield
    finally:
        threading.excepthook = previous


class DiskFailure(SystemExit):
    """:func:`disk_failures_exit`'s exit (status 1), which a caller running a command's
    ``main`` in Python (tune_ppo.py's trials) can tell from the others."""


@contextlib.contextmanager
def disk_failures_exit(prog: str, folder: Path, kept: Callable[[], str]) -> Iterator[None]:
    """A full, over-quota or read-only disk (:func:`disk_failure`) in the block ends the
    program with one line on stderr, ``<prog>: error: cannot write <file>: <reason>;
    <kept()>`` (``folder`` where the error names no file), and exit status 1, not a
    traceback; ``kept()`` says what is left and how to go on. Other errors pass as they
    are.

    Examples
    --------
    >>> import errno, os
    >>> from agents.cli import disk_failures_exit
    >>> from pathlib import Path
    >>> try:
    ...     with disk_failures_exit("demo.py", Path("out"), lambda: "nothing was written"):
    ...         raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), "out/report.md")
    ... except SystemExit as stop:
    ...     print(stop.code)
    1
    """
    try:
        yield
    except Exception as exc:
        failed = disk_failure(exc)
        if failed is None:
            raise
        where = failed.filename or folder
        print(
            f"\n{prog}: error: cannot write {where}: {failed.strerror}; {kept()}", file=sys.stderr
        )
        raise DiskFailure(1) from None


def interrupted_by(signum: int) -> str:
    """How a stop message names its signal: nothing for Ctrl-C, ``" by SIGTERM"`` else."""
    return "" if signum == signal.SIGINT else f" by {signal.Signals(signum).name}"


# How often a stop request is raised again while the program has not stopped: a
# KeyboardInterrupt raised inside a C callback (Numba loading its code, say) is swallowed.
INSIST_SECONDS = 0.5


@contextlib.contextmanager
def lost_stops_unsaid(stopping: Callable[[], bool]) -> Iterator[None]:
    """While ``stopping()`` is true, Python's "Exception ignored ... Traceback" is not
    printed for a KeyboardInterrupt it could not raise (it came inside a C callback or a
    destructor: the stop it carried is being handled anyway), nor for a destructor that
    fails on an object such an interrupt left half-made (llvmlite's, in Numba's
    compiler: ``del self._as_parameter_``, AttributeError). Anything else is reported as
    ever. After a stop the filter stays for the rest of the process: the stop's
    traceback, released only as the program exits, frees such objects last."""
    hook = sys.unraisablehook

    def unraisable(info: Any) -> None:
        lost = isinstance(info.exc_value, KeyboardInterrupt)
        if not (stopping() and (lost or getattr(info.object, "__name__", "") == "__del__")):
            hook(info)

    sys.unraisablehook = unraisable
    try:
        yield
    finally:
        if not stopping():
            sys.unraisablehook = hook


@contextlib.contextmanager
def interrupt_exits(prog: str, kept: str) -> Iterator[None]:
    """Ctrl-C in the block ends the program with one line on stderr, ``<prog>:
    interrupted; <kept>``, and exit status 130 (128 + SIGINT), not a traceback. A
    SIGTERM (``kill``, ``timeout``, a batch scheduler) is taken as a Ctrl-C, so the same
    clean-up runs, and exits 143 (128 + SIGTERM); by default it ends Python at once.

    A KeyboardInterrupt raised inside a C callback is lost (Python prints "Exception
    ignored on calling ctypes callback function", with a traceback: Numba loading its
    compiled code, say), so the request is raised again every :data:`INSIST_SECONDS`
    until the block has ended, and that message is not printed.

    Examples
    --------
    >>> from agents.cli import interrupt_exits
    >>> try:
    ...     with interrupt_exits("demo.py", "nothing was written"):
    ...         raise KeyboardInterrupt
    ... except SystemExit as stop:
    ...     print(stop.code)
    130
    """
    received: list[int] = []
    done = threading.Event()
    insisting: list[threading.Thread] = []

    def insist() -> None:
        while not done.wait(INSIST_SECONDS):
            _thread.interrupt_main(signal.Signals(received[0]))  # ``stop``, in the main thread

    def stop(signum: int, frame: Any) -> None:
        if done.is_set():  # the program is stopping already
            return
        if not received:
            received.append(signum)
            insisting.append(threading.Thread(target=insist, name="interrupt-insist", daemon=True))
            insisting[0].start()
        raise KeyboardInterrupt

    def pending_signals_run() -> None:
        """A Python call: the interpreter runs pending signal handlers on entering it."""

    previous = {}
    if threading.current_thread() is threading.main_thread():
        previous = {signum: signal.signal(signum, stop) for signum in STOP_SIGNALS}
    # Unsaid until the very end: a request raised again (by insist()) while the block
    # ends may land in a destructor, which prints it ("Exception ignored in: ... __del__").
    with lost_stops_unsaid(lambda: bool(received)):
        try:
            yield
        except KeyboardInterrupt:
            while True:  # a request raised again just now must not escape as a traceback
                try:
                    done.set()
                    break
                except KeyboardInterrupt:
                    continue
            signum = received[0] if received else signal.SIGINT  # or raised by the program
            print(f"\n{prog}: interrupted{interrupted_by(signum)}; {kept}", file=sys.stderr)
            raise SystemExit(128 + signum) from None
        finally:
            done.set()
            # An insist() that woke just before done.set() raises its request once more:
            # let it, and let stop() take it (it returns now), before the previous
            # handlers are back: Python's own would raise it anywhere later.
            for thread in insisting:
                thread.join()
            pending_signals_run()
            for signum, handler in previous.items():
                if handler is not None:  # None: not set from Python
                    signal.signal(signum, handler)
