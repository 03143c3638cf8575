"""The README's library example must run as printed, and its commands as shown."""

import argparse
import importlib.util
import re
import runpy
import shlex
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parent.parent / "README.md"


def test_readme_library_example_runs(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # its runs/eval-mine: here, not in the clone
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)
    assert blocks, "README has no python example"
    for code in blocks:
        exec(compile(code, str(README), "exec"), {})
    out = capsys.readouterr().out
    assert "weighted RMS coach acceleration" in out
    assert "pid: a_w" in out and "lqg: a_w" in out  # the controllers example
    assert re.search(r"pid: a_w 0\.\d+ m/s², drawing \d+\.\d W", out)  # finite power
    assert "mine: a_w" in out  # your own agent beside the baselines
    assert "mine" in (tmp_path / "runs" / "eval-mine" / "report.md").read_text()


def _slugs(path: Path) -> set[str]:
    """GitHub's anchors for a Markdown file's headings."""
    return {
        re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")
        for heading in re.findall(r"^#+ (.*)$", path.read_text(), re.M)
    }


@pytest.mark.parametrize(
    "page", [README, *sorted((README.parent / "docs").glob("*.md"))], ids=lambda p: p.name
)
def test_links_lead_somewhere(page):
    """The README's and docs' #anchors name headings (GitHub's slugs), in their own page
    or the one linked, and their relative links name files."""
    links = re.findall(r"\]\(([^)\s]+)\)", page.read_text())
    assert links
    for link in links:
        if link.startswith("http"):
            continue
        target, _, anchor = link.partition("#")
        linked = (page.parent / target).resolve() if target else page
        assert linked.exists(), f"{page.name}: {link}"
        if anchor:
            assert anchor in _slugs(linked), f"{page.name}: {link}"


def test_docs_are_linked_from_the_readme():
    """A page in docs/ that nothing links to is lost to a reader."""
    text = README.read_text()
    for page in (README.parent / "docs").glob("*.md"):
        assert f"](docs/{page.name}" in text, page.name


def test_demo_reproduces_paper_step(capsys):
    from rail_env.demo import main

    main([])
    out = capsys.readouterr().out
    assert "coach" in out and "1.726" in out
    main(["--amplitude", "-0.01"])  # a step down: its overshoot, down (REFERENCE §1 / -100)
    assert re.search(r"coach\s+-0\.01726\s+0\.147", capsys.readouterr().out)
    for bad in ("nan", "0"):
        with pytest.raises(SystemExit) as stop:
            main(["--amplitude", bad])
        assert stop.value.code == 2
    err = capsys.readouterr().err
    assert "--amplitude must be a finite step height" in err
    assert err.startswith("usage: python -m rail_env.demo")  # as make paper runs it, not demo.py


def test_demo_of_another_bogie_is_its_exact_step_response(capsys):
    """--set changes the bogie: the printed peak and 2 % settling of the coach are those
    of the exact step response (SciPy's, of the state space built here from equations
    (1)-(3)); the window grows from the paper's 3 s until every mass has settled."""
    import numpy as np
    import scipy.signal

    from rail_env.demo import main

    m1, c1 = 12000.0, 60e3
    main(["--set", f"coach_mass={m1:g}", "--set", f"secondary_damping={c1:g}"])
    out = capsys.readouterr().out
    assert "(coach_mass=12000, secondary_damping=60000)" in out and "over 6 s" in out
    k1, m2, k2, c2, m3, k3 = 5.8e6, 653.75, 7.0e6, 40e3, 1500.0, 1e8  # Table I
    mass = np.diag([m1, m2, m3])
    stiffness = np.array([[k1, -k1, 0], [-k1, k1 + k2, -k2], [0, -k2, k2 + k3]])
    damping = np.array([[c1, -c1, 0], [-c1, c1 + c2, -c2], [0, -c2, c2]])
    a = np.block(
        [
            [np.zeros((3, 3)), np.eye(3)],
            [-np.linalg.solve(mass, stiffness), -np.linalg.solve(mass, damping)],
        ]
    )
    b = np.r_[0, 0, 0, 0, 0, k3 / m3][:, None]
    t = np.linspace(0.0, 6.0, 600_001)
    _, coach = scipy.signal.step((a, b, np.eye(6)[:1], np.zeros((1, 1))), T=t)
    outside = np.flatnonzero(np.abs(coach - 1.0) > 0.02)
    row = re.search(r"coach\s+(\S+)\s+(\S+)\s+(\S+)", out)
    assert row is not None
    assert float(row[1]) == pytest.approx(coach.max(), abs=1e-3)
    assert float(row[2]) == pytest.approx(t[coach.argmax()], abs=1e-3)
    assert float(row[3]) == pytest.approx(t[outside[-1]], abs=2e-3)
    for argv, message in (
        (["--set", "coach_mass=heavy"], "'heavy' is not a number"),
        # too light for RK4's sub-steps: a usage error, its count not 300 digits long
        (["--set", "coach_mass=1e-300"], "--set: 8.57e+302 sub-steps per control step"),
    ):
        with pytest.raises(SystemExit) as stop:
            main(argv)
        assert stop.value.code == 2 and message in capsys.readouterr().err


def test_the_simulator_s_packages_are_pyproject_s():
    """`make test-simulator` installs by hand what the simulator needs (pip cannot leave
    torch out of the project's own dependencies): the same packages, in the same ranges,
    as pyproject.toml, but for the RL side's and the linters'."""
    tomllib = pytest.importorskip("tomllib")  # Python 3.11 on
    root = README.parent
    project = tomllib.loads((root / "pyproject.toml").read_text())["project"]
    wanted = [*project["dependencies"], *project["optional-dependencies"]["test"]]
    rl_side = {"torch", "stable-baselines3", "optuna", "tensorboard", "tqdm", "rich"}
    linters = {"ruff", "mypy"}
    expected = {spec for spec in wanted if re.split(r"[<>=!~ ]", spec)[0] not in rl_side | linters}
    makefile = (root / "Makefile").read_text()
    packages = re.search(r"^SIM_PACKAGES := (.*?)\n(?!  )", makefile, re.S | re.M)
    assert packages is not None
    assert set(re.findall(r"'([^']+)'", packages[1])) == expected


def _shown_commands() -> list[list[str]]:
    """Each ``python ...`` line of the README's shell blocks (continuation lines joined,
    comments dropped) and of the Makefile's recipes, as argv after ``python``: all but
    pytest and other projects' programs."""
    lines = []
    for block in re.findall(r"```sh\n(.*?)```", README.read_text(), re.S):
        lines += block.replace("\\\n", " ").splitlines()
    makefile = (README.parent / "Makefile").read_text()
    lines += [f"python {line}" for line in re.findall(r"^\t\$\(BIN\)/python (.*)$", makefile, re.M)]
    commands = []
    for line in lines:
        words = shlex.split(line, comments=True)
        others = (["-m", "rl_zoo3.train"], ["-m", "pytest"])
        if words[:1] == ["python"] and words[1:3] not in others:
            commands.append(tuple(words[1:]))
    return [list(argv) for argv in dict.fromkeys(commands)]  # once each


class _Parsed(Exception):
    """A program reached its parser, ``parser``."""

    def __init__(self, parser: argparse.ArgumentParser) -> None:
        super().__init__(parser.prog)
        self.parser = parser


def _run_to_parser(argv: list[str], monkeypatch, parse: bool = True) -> _Parsed:
    """Run ``python *argv`` as python would, in this process, up to its parser's
    ``parse_args`` (with ``parse``, up to its answer: a usage error exits), and stop."""
    real_parse = argparse.ArgumentParser.parse_args

    def stop(self, args=None, namespace=None):
        if parse:
            real_parse(self, args, namespace)
        raise _Parsed(self)

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", stop)
    module = argv[1] if argv[0] == "-m" else None
    args = argv[2:] if module else argv[1:]
    monkeypatch.setattr(sys, "argv", [module or argv[0], *args])
    with pytest.raises(_Parsed) as parsed:
        if module:  # as `python -m` runs it (runpy's own loader may be pytest's rewriter)
            spec = importlib.util.find_spec(module)
            assert spec is not None and spec.origin is not None, module
            code = compile(Path(spec.origin).read_text(), spec.origin, "exec")
            names = {"__name__": "__main__", "__package__": spec.parent, "__file__": spec.origin}
            exec(code, names)
        else:
            script = README.parent / argv[0]
            monkeypatch.syspath_prepend(str(script.parent))  # as python puts it first
            runpy.run_path(str(script), run_name="__main__")
    return parsed.value


@pytest.mark.parametrize("argv", _shown_commands(), ids=" ".join)
def test_the_readme_s_commands_take_the_flags_they_are_shown_with(argv, monkeypatch, capsys):
    """A flag renamed, a choice dropped or a value of the wrong type in a command the
    README or a make target gives fails here: each runs as ``python`` would run it, up
    to its parser's answer, and stops there (the files they name need not exist)."""
    _run_to_parser(argv, monkeypatch)
    assert capsys.readouterr().err == ""


# Flags the pages give to other programs: the RL Zoo's, TensorBoard's, git's.
OTHER_PROGRAMS_FLAGS = {
    "--algo",
    "--env",
    "--env-kwargs",
    "--gym-packages",
    "--optimize",
    "--logdir",
    "--ignored",
}


def test_every_flag_the_pages_name_is_a_flag_of_a_program_here(monkeypatch):
    """The prose names flags too (``--profile-start``, ``--gains-dir``): each must be
    one that a command line here takes, so a renamed flag cannot live on in the docs."""
    programs = {tuple(argv[:2] if argv[0] == "-m" else argv[:1]) for argv in _shown_commands()}
    programs |= {
        (f"benchmarks/{path.name}",)
        for path in (README.parent / "benchmarks").glob("*.py")
        if 'if __name__ == "__main__":' in path.read_text()
    }
    programs |= {("examples/make_fra4_synthetic_section.py",)}
    flags = set()
    for program in sorted(programs):
        flags |= set(
            _run_to_parser(list(program), monkeypatch, parse=False).parser._option_string_actions
        )
    for page in [README, *sorted((README.parent / "docs").glob("*.md"))]:
        named = set(re.findall(r"(?<![\w-])--[a-z][a-z0-9-]*", page.read_text()))
        assert named - flags - OTHER_PROGRAMS_FLAGS == set(), page.name
