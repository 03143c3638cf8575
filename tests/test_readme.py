"""The README's library example must run as printed."""

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parent.parent / "README.md"


def test_readme_library_example_runs(capsys):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)
    assert blocks, "README has no python example"
    for code in blocks:
        exec(compile(code, str(README), "exec"), {})
    out = capsys.readouterr().out
    assert "weighted RMS coach acceleration" in out
    assert "pid: a_w" in out and "lqg: a_w" in out  # the controllers example
    assert "mine: a_w" in out  # your own agent beside the baselines


def test_readme_links_lead_somewhere():
    """Its #anchors name headings (GitHub's slugs) and its relative links files."""
    text = README.read_text()
    slugs = {
        re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")
        for heading in re.findall(r"^#+ (.*)$", text, re.M)
    }
    links = re.findall(r"\]\(([^)\s]+)\)", text)
    anchors = [link[1:] for link in links if link.startswith("#")]
    assert anchors and not set(anchors) - slugs
    for link in links:
        if not link.startswith(("#", "http")):
            assert (README.parent / link.split("#")[0]).exists(), link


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
    assert "--amplitude must be a finite step height" in capsys.readouterr().err
