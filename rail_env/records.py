"""CSV records read by column: measured track profiles (distance, level) and measured
accelerations (time, acceleration), with errors that name the file and the line.

A header names the columns; a cell may give the unit, ``level (m)`` or ``level [mm]``.
A unit of :data:`UNITS` is converted to the one the column is read in (millimetres of
track level, kilometres of chainage, an accelerometer's g); another is refused. Lines
starting with ``#`` are comments, a UTF-8 byte-order mark (as spreadsheet programs
write) is skipped, a UTF-16 file with its mark (a spreadsheet's "Unicode text") is
read, other columns are ignored, and a file whose header is separated by tabs, not
commas, is read as tab-separated; one separated by semicolons is read with decimal
commas (``0,25``), as spreadsheets in German or French locales write CSV.
"""

from __future__ import annotations

import csv
import itertools
import math
import re
import warnings
from collections.abc import Iterator, Mapping
from decimal import Decimal
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rail_env.files import text_encoding

STANDARD_GRAVITY = 9.80665  # m/s² in a g (ISO 80000-3)

# Per unit a column is read in: the units its header may name, each with its size in
# that unit (the first is the unit's own spelling); and the unit's name in messages.
# Decimal: a cell is scaled as written, so "-19.4" mm reads as "-0.0194" m would.
UNITS: dict[str, tuple[dict[str, Decimal], str]] = {
    "m": (
        {"m": Decimal(1), "mm": Decimal("0.001"), "cm": Decimal("0.01"), "km": Decimal(1000)},
        "metres",
    ),
    "s": ({"s": Decimal(1), "ms": Decimal("0.001")}, "seconds"),
    "m/s²": (
        {
            "m/s²": Decimal(1),
            "m/s^2": Decimal(1),
            "m/s2": Decimal(1),
            "m s-2": Decimal(1),
            "m·s-2": Decimal(1),
            "mm/s²": Decimal("0.001"),
            "mm/s^2": Decimal("0.001"),
            "g": Decimal(str(STANDARD_GRAVITY)),
        },
        "m/s²",
    ),
}


def read_columns(
    path: Path,
    columns: Mapping[str, str],
    what: str,
    increasing: str | None = None,
    missing_hint: str = "",
    optional: tuple[str, ...] = (),
) -> dict[str, NDArray[np.float64]]:
    """The columns ``columns`` (name: unit, a key of :data:`UNITS`) of a CSV file.

    ``what`` names the record in messages ("profile"); the column ``increasing``, if
    given, must increase strictly from row to row; ``missing_hint`` ends the message of a
    missing column (what else the caller takes); the ``optional`` columns may be missing,
    and are then left out of the result. ValueError naming the file and line
    for a file that cannot be read, a missing column, a unit other than the column's, a
    cell that is not a finite number, or fewer than 2 data rows.

    Examples
    --------
    A column in millimetres, read in metres (the unit in the header):

    >>> import tempfile
    >>> from pathlib import Path
    >>> from rail_env.records import read_columns
    >>> with tempfile.TemporaryDirectory() as folder:
    ...     path = Path(folder) / "profile.csv"
    ...     _ = path.write_text("distance,level (mm)\\n0,0.5\\n0.25,-1.25\\n")
    ...     columns = read_columns(path, {"distance": "m", "level": "m"}, "profile")
    ...     try:
    ...         read_columns(path, {"distance": "m", "speed": "m"}, "profile")
    ...     except ValueError as error:
    ...         message = str(error)
    >>> columns
    {'distance': array([0.  , 0.25]), 'level': array([ 0.0005 , -0.00125])}
    >>> print(message.split(": ", 1)[1].replace("; ", ";\\n"))  # after the file and line
    missing column(s) ['speed'];
    the header must name 'distance' (m) and 'speed' (m), got ['distance', 'level (mm)']
    """

    def opened(**how: Any) -> Any:
        try:
            return path.open(**how)
        except OSError as exc:
            raise ValueError(f"{path}: cannot open {what} file ({exc.strerror})") from exc

    with opened(mode="rb") as raw:  # a spreadsheet's "Unicode text" is UTF-16, marked
        start = raw.read(4096)
    try:
        encoding = text_encoding(start)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}; save it as CSV UTF-8") from None
    try:
        try:
            with opened(newline="", encoding=encoding) as handle:
                return _read_rows(path, handle, columns, what, increasing, missing_hint, optional)
        except _ReadAgain:  # a row NumPy's reader refused: read one by one, to say which
            with opened(newline="", encoding=encoding) as handle:
                return _read_rows(
                    path, handle, columns, what, increasing, missing_hint, optional, fast=False
                )
    except UnicodeDecodeError as exc:
        raise ValueError(
            f"{path}: not UTF-8 text ({exc.encoding}: {exc.reason}); save it as "
            "CSV UTF-8 (UTF-16 is read when the file starts with its byte-order mark)"
        ) from None


# Other names of a column, as recording cars and surveys head them.
SYNONYMS = {"distance": ("chainage", "kilometrage", "position")}


def _renames(header: list[str], missing: list[str]) -> str:
    """A hint naming the header cells that hold a ``missing`` column under another name
    (``Chainage (km)``; ``Longitudinal level left (mm)``), and the name that reads each,
    its unit kept; '' if none does.

    Examples
    --------
    >>> from rail_env.records import _renames
    >>> _renames(["Chainage (km)", "LL left [mm]", "Level right [mm]"], ["distance", "level"])
    "; to read 'Chainage (km)' as the distance, name it 'distance (km)'; to read \
'Level right [mm]' as the level, name it 'level [mm]'"
    """
    hints = []
    for name in missing:
        words = (name, *SYNONYMS.get(name, ()))
        cells = [c.strip() for c in header if any(w in c.lower() for w in words)]
        if not cells:
            continue
        unit = re.search(r"\s*([(\[][^)\]]*[)\]])\s*$", cells[0])
        listed = " or ".join(repr(c) for c in cells)
        hints.append(
            f"to read {'one of ' if len(cells) > 1 else ''}{listed} as the {name}, name it "
            f"'{name}{' ' + unit[1] if unit else ''}'"
        )
    return "".join(f"; {h}" for h in hints)


class NotIncreasing(ValueError):
    """:func:`read_columns`' column ``increasing`` fails to increase at a line (the
    message names it): a caller may read the file another way (a profile counted down)."""


class _ReadAgain(Exception):
    """NumPy's reader (:func:`_numbers_fast`) refused a row, or the numbers break a rule:
    the rows are read again, one by one, for the error naming the line."""


def _numbers_fast(
    lines: Iterator[str],
    delimiter: str,
    width: int,
    where: list[int],
    k_up: int | None,
    scaled: Mapping[int, Decimal],
) -> list[NDArray[np.float64]]:
    """The columns ``where`` of the data ``lines`` split by NumPy's C reader, 13 times
    faster than row by row (2.7 s a million rows; ``benchmarks/bench_records.py``): if
    every row holds as many numbers (cells, if a column is ``scaled``), no more than the
    header's ``width`` and the wanted ones among them, those finite and column ``k_up``
    (if any) increasing, with at least 2 rows; else :class:`_ReadAgain`. ``float`` and
    NumPy read a decimal alike, to the bit (both round correctly); a ``scaled`` column
    (its position in ``where``: its unit's size) is read as text and scaled exactly, as
    the row reader scales it. Cells in double quotes ("1.5") are read as csv reads them."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # "input contained no data"
            table = np.loadtxt(
                lines,
                delimiter=delimiter,
                comments=None,
                quotechar='"',
                ndmin=2,
                dtype=str if scaled else float,
            )
    except (ValueError, UserWarning):
        raise _ReadAgain from None
    if table.shape[0] < 2 or table.shape[1] > width or max(where) >= table.shape[1]:
        raise _ReadAgain
    try:  # the numbers as written, checked as the row reader checks them
        out = [
            np.array([float(t) for t in table[:, i].tolist()])
            if scaled
            else np.ascontiguousarray(table[:, i])
            for i in where
        ]
    except ValueError:
        raise _ReadAgain from None
    if not all(np.isfinite(column).all() for column in out):
        raise _ReadAgain
    if k_up is not None and not (np.diff(out[k_up]) > 0).all():
        raise _ReadAgain
    for j, size in scaled.items():  # then converted, from the text
        try:
            out[j] = np.array([float(Decimal(t) * size) for t in table[:, where[j]].tolist()])
        except ArithmeticError:  # decimal.InvalidOperation, which the row reader meets too
            raise _ReadAgain from None
        if not np.isfinite(out[j]).all():  # 1e306 km: the row reader says so
            raise _ReadAgain
    return out


def _column_name(
    cell: str, columns: Mapping[str, str], what: str, path: Path, line: int
) -> tuple[str, Decimal]:
    """A header cell as a column name and its unit's size in the unit it is read in:
    ``Level (m)`` and ``level [mm]`` are ``level``, 1 and 0.001; a unit :data:`UNITS`
    does not list for one of ``columns`` is a ValueError."""
    text = cell.strip()
    wanted = "|".join(re.escape(c) for c in columns)
    unit = re.fullmatch(rf"({wanted})\s*[(\[]\s*([^)\]]*?)\s*[)\]]", text, re.IGNORECASE)
    if unit is None:
        return text.lower(), Decimal(1)
    name, written = unit[1].lower(), unit[2]
    sizes, word = UNITS[columns[name]]
    # "MM" is mm, but "Mm" is not, and "G" is not g: a unit as written, or in capitals.
    shouted = written.isupper() and written != "G"
    size = sizes.get(written, sizes.get(written.lower()) if shouted else None)
    if size is None:
        raise ValueError(
            f"{path}:{line}: column {text!r} is in {written!r}; the {what} is read in "
            f"{word}, from a column in {', '.join(sizes)}: convert it, or name it {name!r} "
            f"for {next(iter(sizes))}"
        )
    return name, size


def _row_numbers(
    row: list[str], where: list[int], header: list[str], decimal_comma: bool, path: Path, line: int
) -> tuple[list[str], list[float]] | None:
    """The cells of ``row`` at ``where`` and their numbers, or None if some are missing or
    not numbers; each cell is parsed once. ValueError for a row that holds more numbers
    than ``header`` names columns: 0,5 split by a decimal comma, say, which would read as
    0 (a text cell past the header's, a logger's flag, is kept). With ``decimal_comma``
    (a semicolon-separated file) 0,25 is 0.25, and a cell with both marks is refused:
    1.234,5 and 1,234.5 depend on a locale."""
    parsed = [_number(c) for c in row]
    if sum(v is not None for v in parsed) > len(header):
        raise ValueError(
            f"{path}:{line}: {row} holds more numbers than the header names columns "
            f"({len(header)}: {header}): a decimal comma? Separate the columns with "
            "semicolons, or write the decimals with a point"
        )
    if max(where) >= len(row):
        return None
    cells = [row[i] for i in where]
    numbers = [parsed[i] for i in where]
    if decimal_comma:
        both = next((c for c in cells if "," in c and "." in c), None)
        if both is not None:
            raise ValueError(
                f"{path}:{line}: {both.strip()!r} has both a comma and a point; in a "
                "semicolon-separated file the comma is read as the decimal mark: write the "
                "numbers without thousands separators"
            )
        cells = [c.replace(",", ".") for c in cells]
        numbers = [_number(c) for c in cells]
    if any(v is None for v in numbers):
        return None
    return cells, [float(v) for v in numbers if v is not None]


def _number(text: str) -> float | None:
    try:
        return float(text)
    except ValueError:
        return None


def _read_rows(
    path: Path,
    handle: Any,
    columns: Mapping[str, str],
    what: str,
    increasing: str | None,
    missing_hint: str,
    optional: tuple[str, ...],
    fast: bool = True,
) -> dict[str, NDArray[np.float64]]:
    names_wanted = list(columns)
    # Comment lines are blanked, not dropped, so reader.line_num stays the file's line.
    # Lines of spaces too: NumPy's reader would take one for a row of one cell.
    lines: Iterator[str] = (
        "\n" if line.isspace() or line.lstrip().startswith("#") else line for line in handle
    )
    before = []  # the lines up to the header's, to see how it separates its cells
    for line in lines:
        before.append(line)
        if line.strip():
            break
    # A tab-separated file (a logger's or a spreadsheet's export) is read as one, and so
    # is a semicolon-separated one (a spreadsheet's CSV where the comma is the decimal
    # mark): its numbers may be written 0,25.
    head = before[-1] if before else ""
    delimiter = ","
    if "," not in head and ("\t" in head or ";" in head):
        delimiter = "\t" if "\t" in head else ";"
    reader = csv.reader(itertools.chain(before, lines), delimiter=delimiter)
    decimal_comma = delimiter == ";"
    header = next((row for row in reader if row), None)
    if header is None:
        raise ValueError(
            f"{path}:{max(reader.line_num, 1)}: empty file (or only comments); "
            f"expected a header '{','.join(names_wanted)}'"
        )
    named = [_column_name(h, columns, what, path, reader.line_num) for h in header]
    names, sizes = [n for n, _ in named], [k for _, k in named]
    missing = [c for c in names_wanted if c not in names and c not in optional]
    names_wanted = [c for c in names_wanted if c in names or c not in optional]
    if increasing not in names_wanted:
        increasing = None
    if missing:
        other = ";" if ";" in header[0] and delimiter != ";" else None
        hint = f" (columns are separated by commas, not {other!r})" if other else ""
        if not other and all(_number(h) is not None for h in header):  # a logger's bare columns
            hint = " (a line of numbers: the file has no header; add a first line naming"
            hint += " its columns)"
        wanted = " and ".join(f"{c!r} ({u})" for c, u in columns.items() if c not in optional)
        raise ValueError(
            f"{path}:{reader.line_num}: missing column(s) {missing}; the header must name "
            f"{wanted}, got {header}{hint}{_renames(header, missing)}{missing_hint}"
        )
    twice = [c for c in names_wanted if names.count(c) > 1]
    if twice:
        cells = [h.strip() for h, n in zip(header, names, strict=True) if n == twice[0]]
        raise ValueError(
            f"{path}:{reader.line_num}: {len(cells)} columns are {twice[0]!r} ({cells}); "
            "keep one, or rename the others"
        )
    where = [names.index(c) for c in names_wanted]
    values: list[list[float]] = [[] for _ in names_wanted]
    scaled = {j: sizes[i] for j, i in enumerate(where) if sizes[i] != 1}
    written: dict[int, list[str]] = {j: [] for j in scaled}  # the cells, to scale exactly
    k_up = names_wanted.index(increasing) if increasing is not None else None
    if fast:
        if decimal_comma:  # 0,25 is 0.25; 1.234,5 is no number: the row reader says why
            lines = (line.replace(",", ".") for line in lines)
        # Empty cells at a line's end (1,2, as some loggers and spreadsheets write) hold
        # no number: the row reader passes over them, and NumPy's reader would refuse.
        # Stripped only where the first row has them: it costs a tenth of a second a
        # million rows (a file where only later rows have them goes to the row reader).
        first = next((line for line in lines if line.strip()), "")
        lines = itertools.chain([first], lines)
        if first.rstrip("\r\n").endswith(delimiter):
            lines = (line.rstrip("\r\n").rstrip(delimiter) + "\n" for line in lines)
        fast_columns = _numbers_fast(lines, delimiter, len(header), where, k_up, scaled)
        return dict(zip(names_wanted, fast_columns, strict=True))
    for row in reader:
        line_no = reader.line_num
        if not row or all(not c.strip() for c in row):
            continue
        read = _row_numbers(row, where, header, decimal_comma, path, line_no)
        if read is None:
            listed = " and ".join(repr(c) for c in names_wanted)
            raise ValueError(f"{path}:{line_no}: expected numbers in columns {listed}, got {row}")
        cells, numbers = read
        if not all(math.isfinite(v) for v in numbers):
            raise ValueError(f"{path}:{line_no}: non-finite value in {row}")
        if k_up is not None and values[k_up] and numbers[k_up] <= values[k_up][-1]:
            raise NotIncreasing(
                f"{path}:{line_no}: {increasing} {numbers[k_up]} does not increase (previous "
                f"{values[k_up][-1]})"
            )
        for column, v in zip(values, numbers, strict=True):
            column.append(v)
        for j, texts in written.items():
            texts.append(cells[j])
    if len(values[0]) < 2:
        raise ValueError(f"{path}: a {what} needs at least 2 data rows, got {len(values[0])}")
    out = {name: np.array(column) for name, column in zip(names_wanted, values, strict=True)}
    for j, size in scaled.items():
        name = names_wanted[j]
        out[name] = np.array([float(Decimal(t) * size) for t in written[j]])
        if not np.isfinite(out[name]).all():  # 1e306 km is no float of metres
            big = written[j][int(np.argmin(np.isfinite(out[name])))]
            raise ValueError(f"{path}: {name} {big.strip()} overflows a float once converted")
    return out
