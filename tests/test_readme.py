"""The README's library example must run as printed."""

import re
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
