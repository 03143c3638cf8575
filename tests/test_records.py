"""rail_env.records: NumPy's fast reader of a record's numbers against the reader of rows
one by one (csv and ``float``), which says at which line a file breaks a rule."""

import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rail_env import records

COLUMNS = {"distance": "m", "level": "m"}

number = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False, width=64).map(repr),
    st.floats(-1e3, 1e3, allow_nan=False).map(lambda v: f"{v:.4f}"),
    st.floats(-1e3, 1e3, allow_nan=False).map(lambda v: f"{v:.17g}"),
    st.floats(-1, 1, allow_nan=False).map(lambda v: f"{v:.3E}"),
    st.integers(-(10**20), 10**20).map(str),
    st.sampled_from(["-0", "+3", " 7 ", ".5", "5.", "1_000", "0.1", "1e-320", "1e400"]),
)
odd_cell = st.sampled_from(
    [
        *("inf", "nan", "-inf", "x", "", "1,5", "0x10", "1.2.3"),
        *('"1.5"', '"1,5"', '""', '"1"5', '1"5', '" 2 "', '"3""', '"', '"1.5" ', ' "1.5"'),
    ]
)
cell = st.one_of(number, number, number, number, odd_cell)


@st.composite
def record_text(draw: st.DrawFn) -> tuple[str, str]:
    delimiter = draw(st.sampled_from([",", ",", "\t", ";"]))
    names = draw(st.permutations(["distance", "level", draw(st.sampled_from(["flag", "speed"]))]))
    unit = draw(st.sampled_from(["", "", " (m)", " [mm]", " [km]"]))  # mm, km: from the text
    on = draw(st.sampled_from(["level", "distance"]))
    header = [n + (unit if n == on else "") for n in names]
    end = draw(st.sampled_from(["\n", "\r\n"]))
    # a delimiter ending the lines (1,2, as some loggers and spreadsheets write): the
    # header's, every row's or some rows'
    trailing = draw(st.sampled_from(["", "", "header", "rows", "both", "some"]))
    lines = [delimiter.join(header) + (delimiter if trailing in ("header", "both") else "") + end]
    quoted = draw(st.booleans())  # numbers in double quotes, as some exports write them
    distance = draw(st.floats(-100, 100, allow_nan=False))
    clean = draw(st.booleans())  # numbers only, the distance increasing: NumPy reads it
    commas = delimiter == ";" and draw(st.booleans())  # decimal commas, as locales write
    cells = number.filter(lambda c: c not in ("1_000", "1e400")) if clean else cell
    for _ in range(draw(st.integers(0, 12))):
        kind = draw(st.sampled_from([0, 2, 5, 5, 5]) if clean else st.integers(0, 19))
        if kind == 0:
            lines.append(end)  # a blank line
        elif kind == 1:
            lines.append("   " + end)
        elif kind == 2:
            lines.append("# a comment, 1,2" + end)
        else:
            steps = [0.25, 1e-9, 1e-13] if clean else [0.25, 0.25, 1e-13, 1e-9, 0.0, -0.25]
            distance += draw(st.sampled_from(steps))
            row = [repr(distance) if n == "distance" and kind > 4 else draw(cells) for n in names]
            if kind == 3:
                row.append(draw(cell))  # a cell past the header's
            if kind == 4:
                row.pop()
            if commas:
                row = [c.replace(".", ",") for c in row]
            if quoted and draw(st.booleans()):
                row = [f'"{c}"' for c in row]
            ends = trailing in ("rows", "both") or (trailing == "some" and draw(st.booleans()))
            lines.append(delimiter.join(row) + delimiter * ends + end)
    return "".join(lines), delimiter


def _read(path: Path, fast: bool) -> object:
    """The columns, or the message of the ValueError, as one reader or the other gives."""
    try:
        with path.open(newline="", encoding="utf-8-sig") as handle:
            return records._read_rows(path, handle, COLUMNS, "profile", "distance", "", (), fast)
    except records._ReadAgain:
        return "read again"
    except ValueError as exc:
        return str(exc)


def _same(a: object, b: object) -> bool:
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(
            a[k].dtype == b[k].dtype and a[k].tobytes() == b[k].tobytes() for k in a
        )
    return a == b


@settings(
    max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(text=record_text())
def test_the_fast_reader_gives_the_row_reader_s_numbers_to_the_bit_or_leaves_it_to_say_why(
    tmp_path, text
):
    """Whatever the record (numbers written every way, blank and comment lines, CRLF,
    tabs, semicolons, cells past the header's or missing, text, non-finite numbers, a
    distance that stops increasing): read_columns gives what the row reader gives, the
    same numbers to the bit or the same error; where NumPy's reader takes the rows, it
    agrees with it too."""
    body, _ = text
    path = tmp_path / "record.csv"
    path.write_text(body, encoding="utf-8", newline="")
    slow = _read(path, fast=False)
    fast = _read(path, fast=True)
    assert fast == "read again" or _same(fast, slow)
    try:
        whole = records.read_columns(path, COLUMNS, "profile", increasing="distance")
    except ValueError as exc:
        whole = str(exc)
    assert _same(whole, slow)


def test_a_long_record_is_read_by_numpy_s_reader(tmp_path, monkeypatch):
    """A plain record never reaches the row reader, nor one with comment lines and lines
    of spaces or tabs; an error in its last row sends it there, for the message naming
    that line."""
    path = tmp_path / "long.csv"
    distance = np.arange(5000) * 0.25
    level = np.sin(distance) * 1e-3
    rows = "".join(f"{float(d)!r},{float(v)!r}\n" for d, v in zip(distance, level, strict=True))
    path.write_text("distance,level\n# from the recording car\n \t \n" + rows + "   \n")
    calls = []
    row_numbers = records._row_numbers
    monkeypatch.setattr(records, "_row_numbers", lambda *a: calls.append(1) or row_numbers(*a))
    out = records.read_columns(path, COLUMNS, "profile", increasing="distance")
    assert calls == [] and out["level"].tobytes() == level.tobytes()
    # nor one whose lines end in a delimiter, or whose numbers are quoted, as some
    # loggers and spreadsheets write them
    pairs = zip(distance, level, strict=True)
    ended = "".join(f'"{float(d)!r}",{float(v)!r},\r\n' for d, v in pairs)
    path.write_text("distance,level,\r\n" + ended)
    out = records.read_columns(path, COLUMNS, "profile", increasing="distance")
    assert calls == [] and out["distance"].tobytes() == distance.tobytes()
    path.write_text("distance,level\n# from the recording car\n \t \n" + rows + "1250.0,oops\n")
    with pytest.raises(ValueError, match=r"long.csv:5004: expected numbers in columns"):
        records.read_columns(path, COLUMNS, "profile", increasing="distance")
    assert len(calls) == 5001  # the rows read, the last refused


def test_a_workbook_given_for_a_csv_is_named(tmp_path):
    """An Excel or LibreOffice workbook (a zip archive, as zipfile writes one; or the
    OLE2 file of Excel 97-2003, by its signature D0 CF 11 E0 A1 B1 1A E1) given where a
    CSV is asked: the error says what it is (it said "UTF-16 without its byte-order
    mark?", from the NUL bytes such files hold)."""
    import zipfile

    from rail_env.tracks import ProfileTrack

    book = tmp_path / "section.xlsx"
    with zipfile.ZipFile(book, "w") as archive:
        archive.writestr("[Content_Types].xml", "<Types/>")
    old = tmp_path / "section.xls"
    old.write_bytes(bytes.fromhex("D0CF11E0A1B11AE1") + bytes(504))
    for path, what in ((book, "a zip archive (an Excel .xlsx"), (old, "an OLE2 file (an Excel")):
        with pytest.raises(ValueError, match=rf"{path.name}: not text but {re.escape(what)}.*; "):
            ProfileTrack.from_csv(path, 30.0)
    text = tmp_path / "zipped.yml"
    text.write_bytes(book.read_bytes())
    from agents.ppo import load_hyperparams

    with pytest.raises(ValueError, match=r"zipped.yml is not text but a zip archive"):
        load_hyperparams("secondary", "ideal", text)


# Every unit a header may name, and its size in SI, typed in from the SI brochure
# (1 g = 9.80665 m/s², ISO 80000-3)
SIZES = [
    ("m", "m", 1.0),
    ("mm", "m", 1e-3),
    ("cm", "m", 1e-2),
    ("km", "m", 1e3),
    ("s", "s", 1.0),
    ("ms", "s", 1e-3),
    *[(unit, "m/s²", 1.0) for unit in ("m/s²", "m/s^2", "m/s2", "m s-2", "m·s-2")],
    ("mm/s²", "m/s²", 1e-3),
    ("mm/s^2", "m/s²", 1e-3),
    ("g", "m/s²", 9.80665),
]


@pytest.mark.parametrize(("unit", "si", "size"), SIZES, ids=[u for u, _, _ in SIZES])
def test_a_column_in_each_unit_reads_in_si(tmp_path, unit, si, size):
    path = tmp_path / "record.csv"
    path.write_text(f"x ({unit}),y\n0,0\n-19.4,1\n2.5e3,2\n")
    columns = records.read_columns(path, {"x": si, "y": "m"}, "record")
    np.testing.assert_allclose(columns["x"], [0.0, -19.4 * size, 2.5e3 * size], rtol=1e-15)


def test_every_unit_the_reader_takes_is_checked_above():
    assert {(u, si) for si, (units, _) in records.UNITS.items() for u in units} == {
        (u, si) for u, si, _ in SIZES
    }
