"""Files written whole or not at all (rail_env.files)."""

import errno

import pytest

from rail_env.files import atomic_path, folder_locked, write_text_atomic


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "report.md"
    write_text_atomic(target, "old\n")
    with pytest.raises(RuntimeError, match="disk full"), atomic_path(target) as tmp:
        tmp.write_text("half of the new")
        raise RuntimeError("disk full")
    assert target.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["report.md"]


def test_a_new_file_in_a_new_folder_is_readable_by_others(tmp_path):
    target = tmp_path / "run" / "eval" / "metrics.json"
    write_text_atomic(target, "{}\n")
    assert target.read_text() == "{}\n"
    assert target.stat().st_mode & 0o777 == 0o644  # not mkstemp's 0o600


def test_a_folder_as_the_target_is_refused_before_any_write(tmp_path):
    (tmp_path / "kept.txt").write_text("mine")
    with pytest.raises(IsADirectoryError, match=r"is a folder; give the file to write in it"):
        write_text_atomic(tmp_path, "text")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kept.txt"]
    assert not list(tmp_path.parent.glob(f".{tmp_path.name}-*"))  # no temporary beside it


def test_the_example_script_says_it_cannot_write_a_folder(tmp_path, capsys):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "examples"))
    import make_fra4_synthetic_section as script

    with pytest.raises(SystemExit) as stop:
        script.main(["--out", str(tmp_path)])
    assert stop.value.code == 2 and "is a folder" in capsys.readouterr().err


def _in_main_thread():
    import threading

    if threading.current_thread() is not threading.main_thread():
        pytest.skip("signals reach the main thread only")


@pytest.mark.parametrize("name", ["SIGINT", "SIGTERM"])
def test_a_stop_held_off_is_delivered_after_the_block(name):
    """Ctrl-C or SIGTERM while files are renamed into place waits for the renames (a
    SIGTERM ran through them, before: it is what kill and schedulers send)."""
    import os
    import signal

    from rail_env.files import interrupts_deferred

    _in_main_thread()
    signum, seen = getattr(signal, name), []
    previous = signal.signal(signum, lambda s, frame: seen.append(s))
    try:
        with interrupts_deferred():
            os.kill(os.getpid(), signum)
            assert seen == []  # held off
        assert seen == [signum]  # then delivered, to the handler of before
    finally:
        signal.signal(signum, previous)


@pytest.mark.parametrize(("name", "code"), [("SIGINT", 130), ("SIGTERM", 143)])
def test_a_stop_swallowed_in_a_c_callback_is_raised_again(name, code, capsys):
    """A KeyboardInterrupt raised inside a ctypes callback (Numba loading its compiled
    code) is printed as "Exception ignored" and lost: evaluate.py then ran its whole
    evaluation after a Ctrl-C. The request is raised again until the program stops."""
    import os
    import signal
    import sys
    import time
    from types import SimpleNamespace

    from agents.cli import INSIST_SECONDS, interrupt_exits

    _in_main_thread()
    handlers = [signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)]
    start = time.monotonic()
    with pytest.raises(SystemExit) as stopped, interrupt_exits("demo.py", "nothing lost"):
        try:
            os.kill(os.getpid(), getattr(signal, name))
            time.sleep(1.0)  # the handler runs, and raises, in here
        except KeyboardInterrupt as lost:  # swallowed, as a C callback does, and said so
            info = {"exc_type": type(lost), "exc_value": lost, "exc_traceback": None}
            sys.unraisablehook(SimpleNamespace(**info, err_msg=None, object=None))
        while time.monotonic() - start < 20 * INSIST_SECONDS:
            time.sleep(0.01)  # the work going on
        pytest.fail("the stop was lost")
    assert stopped.value.code == code
    assert time.monotonic() - start < 4 * INSIST_SECONDS + 1.0
    by = " by SIGTERM" if name == "SIGTERM" else ""
    err = capsys.readouterr().err
    assert f"demo.py: interrupted{by}; nothing lost" in err
    assert "Exception ignored" not in err and "Traceback" not in err
    assert [signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)] == handlers


def test_a_stop_raised_again_as_the_block_ends_is_not_raised_after_it(monkeypatch, ctrl_c_raises):
    """The insisting thread may wake just before the block ends and raise the request
    once more: that must reach the block's handler (which lets it go), not Python's own,
    back after the block, which would raise it anywhere later (in a destructor, say,
    printed as "Exception ignored in: ... __del__": seen once in a fresh clone's run of
    evaluate.py's Ctrl-C test)."""
    import os
    import signal
    import threading
    import time
    from types import SimpleNamespace

    import agents.cli

    _in_main_thread()

    class LateEvent(threading.Event):
        """wait() as if its timeout ran out just as the event was set, once."""

        late = True

        def wait(self, timeout=None):
            super().wait()
            if self.late:
                self.late = False
                time.sleep(0.05)  # the block's end goes on meanwhile
                return False  # insist() raises the request once more
            return True

    fake = SimpleNamespace(**{n: getattr(threading, n) for n in dir(threading) if n[0] != "_"})
    fake.Event = LateEvent
    monkeypatch.setattr(agents.cli, "threading", fake)
    with pytest.raises(SystemExit), agents.cli.interrupt_exits("demo.py", "nothing lost"):
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(1.0)  # the handler raises in here
    try:
        end = time.monotonic() + 0.3
        while time.monotonic() < end:  # what the program does after the block
            time.sleep(0.001)
    except KeyboardInterrupt:
        pytest.fail("the request raised again reached Python's handler after the block")
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_stop_raised_again_in_a_destructor_as_the_block_ends_is_unsaid(monkeypatch, capsys):
    """While the block ends (its handler setting the stop done), the insisting thread
    may raise the request once more inside a destructor, where Python cannot raise it
    and prints "Exception ignored in: ... __del__" with a traceback (seen in evaluate.py's
    SIGTERM test, one run in ten with both cores loaded). Simulated here: the stop's
    ``done.set()`` meets such a lost KeyboardInterrupt, and it must not be reported."""
    import os
    import signal
    import sys
    import threading
    import time
    from types import SimpleNamespace

    import agents.cli

    _in_main_thread()
    reported = []
    monkeypatch.setattr(sys, "unraisablehook", reported.append)

    class LostOnSet(threading.Event):
        """set() as if a destructor swallowed a KeyboardInterrupt just then, once."""

        lost = True

        def set(self):
            if self.lost:
                self.lost = False
                lost = KeyboardInterrupt()
                info = {"exc_type": KeyboardInterrupt, "exc_value": lost, "exc_traceback": None}
                sys.unraisablehook(SimpleNamespace(**info, err_msg=None, object=None))
            super().set()

    fake = SimpleNamespace(**{n: getattr(threading, n) for n in dir(threading) if n[0] != "_"})
    fake.Event = LostOnSet
    monkeypatch.setattr(agents.cli, "threading", fake)
    with pytest.raises(SystemExit) as stopped:
        with agents.cli.interrupt_exits("demo.py", "nothing lost"):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(1.0)  # the handler raises in here
    assert stopped.value.code == 143 and reported == []
    assert "demo.py: interrupted by SIGTERM; nothing lost" in capsys.readouterr().err
    # After a stop the filter stays (the program is ending); all else reaches the hook.
    failure = {"exc_type": ValueError, "exc_value": ValueError("x"), "exc_traceback": None}
    sys.unraisablehook(SimpleNamespace(**failure, err_msg=None, object=None))
    assert [r.exc_type for r in reported] == [ValueError]


def test_a_destructor_failing_after_a_stop_is_unsaid():
    """A stop that lands inside Numba's compiler can leave an llvmlite object half-made;
    its destructor then fails (AttributeError) when the stop's traceback is freed, after
    the block, as the program exits: Python printed "Exception ignored in: ... __del__"
    with a traceback (evaluate.py's SIGTERM test, once in a fresh clone). Only the one
    line is printed now; such a destructor outside a stop is still reported."""
    import subprocess
    import sys
    from pathlib import Path

    script = """if True:
        import os, signal, sys, time
        from agents.cli import interrupt_exits

        class HalfMade:
            def __del__(self):
                raise AttributeError("_as_parameter_")

        def work():
            half = HalfMade()  # freed with the stop's traceback, after the block
            if sys.argv[1] == "stop":
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(5)

        with interrupt_exits("demo.py", "nothing lost"):
            work()
    """
    root = str(Path(__file__).resolve().parent.parent)
    for case, code, err in (
        ("stop", 143, "\ndemo.py: interrupted by SIGTERM; nothing lost\n"),
        ("no stop", 0, "AttributeError: _as_parameter_"),
    ):
        run = subprocess.run(
            [sys.executable, "-c", script, case], cwd=root, capture_output=True, text=True
        )
        assert run.returncode == code, run.stderr
        assert run.stderr == err if case == "stop" else err in run.stderr, run.stderr


def test_a_folder_that_cannot_be_locked_is_written_unlocked(tmp_path, monkeypatch):
    """A file system without locks (flock's ENOLCK on some network ones) or a folder
    that cannot be opened for reading: the block runs, as before the lock was added,
    rather than failing an evaluation or a training's save."""
    import fcntl
    import os

    def no_locks(fd, operation):
        raise OSError(errno.ENOLCK, "No locks available")

    ran = []
    with monkeypatch.context() as m:
        m.setattr(fcntl, "flock", no_locks)
        with folder_locked(tmp_path):
            ran.append("no locks")
    real_open = os.open

    def unreadable(path, flags, *args):
        if str(path) == str(tmp_path):
            raise PermissionError(errno.EACCES, "Permission denied", str(path))
        return real_open(path, flags, *args)

    monkeypatch.setattr(os, "open", unreadable)
    with folder_locked(tmp_path):
        ran.append("unreadable")
    assert ran == ["no locks", "unreadable"]


def test_files_are_utf_8_whatever_the_locale(tmp_path):
    """The files written and read (reports, configs, run files) are UTF-8 in any locale:
    under an ASCII one (or Windows' cp1252) writing a report's m/s² raised
    UnicodeEncodeError, and a config's UTF-8 comment was misread."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    code = (
        "import sys\n"
        "from pathlib import Path\n"
        "from rail_env.files import write_text_atomic\n"
        "from agents.ppo import load_hyperparams\n"
        "out = Path(sys.argv[1])\n"
        "write_text_atomic(out / 'report.md', 'a_w 0.0828 m/s\\u00b2 \\u00b1 0.0047\\n')\n"
        "comment = '# a_w in m/s\\u00b2\\n'.encode()\n"
        "(out / 'c.yml').write_bytes(comment + b'default:\\n  gamma: 0.98\\n')\n"
        "print(load_hyperparams('secondary', 'ideal', out / 'c.yml')['gamma'])\n"
    )
    env = {**os.environ, "LC_ALL": "C", "LANG": "C", "PYTHONCOERCECLOCALE": "0"}
    env.pop("PYTHONUTF8", None)
    root = Path(__file__).resolve().parent.parent
    res = subprocess.run(
        [sys.executable, "-X", "utf8=0", "-c", code, str(tmp_path)],
        cwd=root, env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "0.98"
    assert (tmp_path / "report.md").read_bytes() == "a_w 0.0828 m/s² ± 0.0047\n".encode()


def test_a_reader_that_stops_reading_ends_the_command_quietly():
    """``python -m ... | head -1``: the command ends with status 1 and no traceback. It
    writes two megabytes, more than a pipe holds, so it is still writing when the reader
    goes (without run_command: a BrokenPipeError traceback, status 1 or 120)."""
    import subprocess
    import sys

    command = "from rail_env.files import run_command; run_command(lambda: print('x\\n' * 10**6))"
    process = subprocess.Popen(
        [sys.executable, "-c", command], stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    assert process.stdout is not None and process.stderr is not None
    process.stdout.readline()
    process.stdout.close()
    status, error = process.wait(timeout=120), process.stderr.read().decode()
    assert "Traceback" not in error and "BrokenPipeError" not in error, error
    assert status == 1


def test_every_command_line_runs_through_run_command():
    """Each __main__ block of the project's commands (train.py, the modules run with
    ``python -m``, the benchmarks, the example) ends in ``run_command(main)``, so each
    ends quietly under ``| head``."""
    import re
    from pathlib import Path

    root = Path(__file__).parent.parent
    files = [*root.glob("*.py"), *root.glob("rail_env/**/*.py"), *root.glob("agents/*.py")]
    files += [*root.glob("benchmarks/*.py"), *root.glob("examples/*.py")]
    blocks = {}
    for path in files:
        text = path.read_text(encoding="utf-8")
        if 'if __name__ == "__main__":' in text:
            blocks[path.relative_to(root).as_posix()] = text.split('if __name__ == "__main__":')[1]
    assert {"train.py", "evaluate.py", "tune_ppo.py", "rail_env/model.py"} <= set(blocks)
    missing = [
        name for name, block in blocks.items() if not re.search(r"run_command\(main\)", block)
    ]
    assert missing == []
