"""Files written whole or not at all: a temporary file beside the target, renamed onto it.

A reader (or a run interrupted by Ctrl-C) never sees half a file. And the text files a
user gives (a CSV record, a YAML hyperparameter file) read as editors save them.
"""

from __future__ import annotations

import codecs
import contextlib
import io
import os
import signal
import sys
import tempfile
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any


@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` on success.

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> from rail_env.files import atomic_path
    >>> folder = tempfile.TemporaryDirectory()
    >>> target = Path(folder.name) / "out.txt"
    >>> with atomic_path(target) as tmp:
    ...     _ = tmp.write_text("whole")
    >>> target.read_text(), sorted(p.name for p in target.parent.iterdir())
    ('whole', ['out.txt'])
    >>> folder.cleanup()
    """
    if path.is_dir():  # os.replace would fail only after the work, and say less
        raise IsADirectoryError(f"{path} is a folder; give the file to write in it, by name")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}-", suffix=path.suffix)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o644)  # mkstemp makes it private
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def writable_folder(path: Path, what: str) -> Path:
    """Make the folder ``path`` (and its parents) if missing, and check that files can be
    written in it: ValueError naming ``what`` (``"--out"``), the path and the system's
    reason if not. A command calls it before its work, not after, so no work is lost.

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> from rail_env.files import writable_folder
    >>> folder = tempfile.TemporaryDirectory()
    >>> root = Path(folder.name)
    >>> writable_folder(root / "eval" / "new", "--out").is_dir()
    True
    >>> (root / "a_file").write_text("")
    0
    >>> writable_folder(root / "a_file" / "eval", "--out")
    Traceback (most recent call last):
    ...
    ValueError: --out ...a_file/eval: cannot make a folder there (Not a directory)
    >>> folder.cleanup()
    """
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        if path.is_file():
            reason = "a file, not a folder"
        # A folder there already (a read-only disk's, say): its files cannot be written
        where = "cannot write in it" if path.is_dir() else "cannot make a folder there"
        raise ValueError(f"{what} {path}: {where} ({reason})") from None
    return path


def escape_unencodable_output() -> None:
    """Let standard output print a character its encoding lacks as an escape (``\\xb2``
    for ², as standard error does), where it raised UnicodeEncodeError: under an ASCII
    locale the line of a finished training or evaluation with its a_w in m/s² ended the
    command in a traceback (and a report's – or ≥ under Latin-1, or Windows' cp1252
    redirected to a file). For the command-line entry points; a no-op where stdout is
    UTF-8 or not a text stream."""
    stream = sys.stdout
    if isinstance(stream, io.TextIOWrapper) and codecs.lookup(stream.encoding).name != "utf-8":
        stream.reconfigure(errors="backslashreplace")


def run_command(main: Callable[[], object]) -> None:
    """Run a command line's ``main`` (after :func:`escape_unencodable_output`); where the
    reader of its standard output stopped reading (``| head``), end quietly with status
    1, as Python's documentation of SIGPIPE advises, not in a BrokenPipeError traceback.
    For the ``__main__`` blocks only: it redirects the process's standard output."""
    escape_unencodable_output()
    try:
        try:
            main()
        finally:  # here, where it can be caught, not at the interpreter's exit
            sys.stdout.flush()
    except BrokenPipeError:
        # whatever is left in the buffer would raise again at exit: send it nowhere
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        raise SystemExit(1) from None


def write_text_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through :func:`atomic_path`."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


@contextlib.contextmanager
def folder_locked(folder: Path) -> Iterator[None]:
    """Hold ``folder`` for this block: another process (or thread) in a
    ``folder_locked`` block of the same folder waits until this one ends. The lock is
    the operating system's on the folder itself, so no lock file is left behind and a
    crashed holder holds nothing. Where it cannot be had (no fcntl, a file system
    without locks, a folder that cannot be opened for reading) the block runs unlocked,
    as it would have without this guard.

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> from rail_env.files import folder_locked
    >>> with tempfile.TemporaryDirectory() as folder, folder_locked(Path(folder)):
    ...     pass
    """
    try:
        import fcntl
    except ImportError:
        yield
        return
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # a folder one may enter but not list
        yield
        return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
        except OSError:  # ENOLCK, EOPNOTSUPP: some network file systems
            pass
        yield
    finally:
        os.close(fd)  # drops the lock


# What a user or the system sends to stop a program: Ctrl-C, and kill's or a scheduler's.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[list[int]]:
    """In the block a SIGTERM (``kill``, ``timeout``, a batch scheduler) raises
    KeyboardInterrupt as a Ctrl-C does, so the same clean-up runs; by default it ends
    Python at once. Yields the list the signals received are appended to (main thread
    only; elsewhere Python delivers no signals anyway).

    Examples
    --------
    >>> from rail_env.files import sigterm_as_interrupt
    >>> with sigterm_as_interrupt() as received:
    ...     pass
    >>> received
    []
    """
    received: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield received
        return

    def stop(signum: int, frame: Any) -> None:
        received.append(signum)
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, stop)
    try:
        yield received
    finally:
        if previous is not None:  # None: not set from Python
            signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def interrupts_deferred() -> Iterator[None]:
    """Hold a Ctrl-C or a SIGTERM off until the block is done, then deliver it as it would
    have been (main thread only; elsewhere Python delivers no signals anyway)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received: list[int] = []
    previous = {
        signum: signal.signal(signum, lambda signum, frame: received.append(signum))
        for signum in STOP_SIGNALS
    }
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        for held in dict.fromkeys(received):
            os.kill(os.getpid(), held)


# The first bytes of the binary files a spreadsheet saves, and what they are.
SPREADSHEET_FILES: dict[bytes, str] = {
    b"PK\x03\x04": "a zip archive (an Excel .xlsx or LibreOffice .ods workbook, most likely)",
    b"\xd0\xcf\x11\xe0\xa1\xb1\x1a\xe1": "an OLE2 file (an Excel 97-2003 .xls, most likely)",
}


def text_encoding(start: bytes) -> str:
    """The encoding of a text file a user gives, from its first bytes: UTF-16 if it starts
    with UTF-16's byte-order mark (a spreadsheet's "Unicode text", a Windows editor's
    "Unicode", PowerShell 5's ``>``), else UTF-8, its mark skipped if there is one (as
    spreadsheets write CSV UTF-8). ValueError for NUL bytes without that mark: valid
    UTF-8, but no text file has them, and UTF-16 without its mark would read as text
    with a NUL between letters; and for a spreadsheet's workbook (:data:`SPREADSHEET_FILES`),
    naming it.

    Examples
    --------
    >>> from rail_env.files import text_encoding
    >>> text_encoding("level".encode("utf-16")), text_encoding(b"level")
    ('utf-16', 'utf-8-sig')
    >>> text_encoding("level".encode("utf-16-le"))
    Traceback (most recent call last):
    ...
    ValueError: not UTF-8 text (it holds NUL bytes: UTF-16 without its byte-order mark?)
    """
    if start[:2] in (codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE):
        return "utf-16"
    for magic, what in SPREADSHEET_FILES.items():
        if start.startswith(magic):
            raise ValueError(f"not text but {what}")
    if b"\x00" in start:
        raise ValueError("not UTF-8 text (it holds NUL bytes: UTF-16 without its byte-order mark?)")
    return "utf-8-sig"


def read_user_text(path: Path) -> str:
    r"""A text file a user gives, read in its :func:`text_encoding`. OSError if it cannot be
    read; ValueError (the reason, without the path) if it is not UTF-8 or marked UTF-16
    text.

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> from rail_env.files import read_user_text
    >>> folder = tempfile.TemporaryDirectory()
    >>> path = Path(folder.name) / "heavy.yml"
    >>> _ = path.write_text("default: {n_steps: 64}\n", encoding="utf-16")
    >>> read_user_text(path)
    'default: {n_steps: 64}\n'
    >>> folder.cleanup()
    """
    data = path.read_bytes()
    encoding = text_encoding(data[:4096])
    try:
        return data.decode(encoding)
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise ValueError(
            f"not UTF-8 text ({exc.reason} at byte {exc.start}, line {line})"
        ) from None
