"""Files written whole or not at all (rail_env.files)."""

import pytest

from rail_env.files import atomic_path, write_text_atomic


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
