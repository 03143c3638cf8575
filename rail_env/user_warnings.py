"""Warnings about what a user gave: their category, and the line of the user's they name.

A warning of this project says what in the user's input looks wrong (a speed in km/h
given as m/s, gains tuned for another bogie). Python names the line ``stacklevel`` frames
up, which inside an env built by ``gym.make`` and a dataclass's ``replace`` is a line of
Gymnasium or of ``dataclasses.py``. :func:`warn_user` names instead the first line outside
this project, Gymnasium, Stable-Baselines3 and ``dataclasses``: the user's ``gym.make``
call, say, or the script that was run.

Examples
--------
>>> import warnings
>>> from rail_env.scenarios import TrackOptions
>>> with warnings.catch_warnings(record=True) as caught:
...     warnings.simplefilter("always")
...     _ = TrackOptions(speed=100.0)  # 360 km/h: km/h meant, most likely
>>> caught[0].category.__name__, issubclass(caught[0].category, RailEnvWarning)
('UnitWarning', True)
>>> caught[0].filename.startswith("<doctest")  # this line, not dataclasses.py's
True
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import sys
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

# The packages whose frames a warning passes over, if they are loaded (else in no stack).
_PASSED_OVER = ("rail_env", "agents", "gymnasium", "stable_baselines3")


class RailEnvWarning(UserWarning):
    """A warning of rail_env or agents about the user's input: the command lines show
    each once, as ``prog: warning: ...``."""


class UnitWarning(RailEnvWarning):
    """A value that is more likely in another unit than the SI one asked for (a speed in
    km/h, a step time in ms)."""


def _passed_over() -> tuple[str, ...]:
    folders = []
    for name in _PASSED_OVER:
        module = sys.modules.get(name)
        if module is not None and getattr(module, "__file__", None):
            folders.append(str(Path(str(module.__file__)).parent) + os.sep)
    return tuple(folders)


def user_stacklevel() -> int:
    """The ``stacklevel`` of the first frame outside the packages passed over, for a
    ``warnings.warn`` in the caller of this function: a script run as ``__main__`` (train.py,
    ``python -m rail_env.demo``) counts as the user's even if it is one of this project's
    files, and a dataclass's generated ``__init__`` is passed over."""
    folders = _passed_over()
    frame = sys._getframe(1)  # the caller, which calls warnings.warn: stacklevel 1
    level = 1
    while frame.f_back is not None:
        name = frame.f_code.co_filename
        passed = (
            name.startswith(folders)
            or name == dataclasses.__file__
            or (name.startswith("<") and frame.f_code.co_name == "__init__")
        )
        if not passed or frame.f_globals.get("__name__") == "__main__":
            break
        frame = frame.f_back
        level += 1
    return level


def warn_user(message: str, category: type[RailEnvWarning] = RailEnvWarning) -> None:
    """Warn at the user's line (:func:`user_stacklevel`), in a :class:`RailEnvWarning`."""
    warnings.warn(message, category, stacklevel=user_stacklevel())


@contextlib.contextmanager
def warnings_said_once(prog: str) -> Iterator[None]:
    """In the block (a command's ``main``), each of this project's warnings
    (:class:`~rail_env.user_warnings.RailEnvWarning`, a speed in km/h, say) is one line
    on stderr, ``<prog>: warning: <message>``, however many envs and controllers warn it;
    other warnings are shown as Python shows them, once per message and line. (Python's
    own once-per-line is undone by every ``warnings.catch_warnings`` that Gymnasium, SB3
    and the commands enter.) Within another such block (train.py's ``main`` in
    tune_ppo.py's trials) the outer one says them, once for all.

    Examples
    --------
    >>> import sys, warnings
    >>> from rail_env.user_warnings import warnings_said_once
    >>> from rail_env.scenarios import TrackOptions
    >>> saved, sys.stderr = sys.stderr, sys.stdout  # (the line shown here)
    >>> with warnings_said_once("demo.py"):
    ...     for _ in range(3):
    ...         with warnings.catch_warnings():
    ...             warnings.simplefilter("always")
    ...             _ = TrackOptions(speed=100.0)  # doctest: +ELLIPSIS
    demo.py: warning: speed 100 m/s is 360 km/h, above any ICF coach's 160 km/h: ...
    >>> sys.stderr = saved
    """
    previous = warnings.showwarning
    if getattr(previous, "said_once", False):  # train.py's main in tune_ppo.py's trials
        yield
        return
    shown: set[tuple[Any, ...]] = set()

    def show(
        message: Warning | str,
        category: type[Warning],
        filename: str,
        lineno: int,
        file: Any = None,
        line: str | None = None,
    ) -> None:
        ours = issubclass(category, RailEnvWarning)
        key = (category, str(message)) + (() if ours else (filename, lineno))
        if key in shown:
            return
        shown.add(key)
        if ours:
            print(f"{prog}: warning: {message}", file=sys.stderr)
        else:
            previous(message, category, filename, lineno, file, line)

    show.said_once = True  # type: ignore[attr-defined]
    warnings.showwarning = show
    try:
        yield
    finally:
        warnings.showwarning = previous
