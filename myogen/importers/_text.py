"""Shared parsing for the comma-separated text layouts.

The fast path hands the whole file to numpy's C parser; only when that
fails (or the lines do not all have the same number of fields) does a
line-by-line parse run, to find the bad lines and report them by number.

Bad-line rule (also in ``docs/data-formats.md``): a file whose malformed
lines number at most ``max(5, 0.1 % of its lines)`` loads with those lines
skipped and one :class:`MyogenWarning`; more than that is an error naming
the first bad line.
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..recording import INT8_MAX, INT8_MIN
from . import MyogenWarning

DOCS = "docs/data-formats.md"
_INT = re.compile(r"\s*[+-]?\d{1,18}\s*\Z")


def bad_line_limit(n_lines: int) -> int:
    """How many malformed lines a file of ``n_lines`` data lines may have."""
    return max(5, int(n_lines * 0.001))


@dataclass
class Lines:
    """The non-blank lines of a text file and their 1-based line numbers."""

    path: Path
    text: list[str]
    numbers: np.ndarray
    _counts: np.ndarray | None = None

    def field_counts(self) -> np.ndarray:
        """Comma-separated fields per line (vectorised, cached)."""
        if self._counts is None:
            data = np.frombuffer("\n".join(self.text).encode("utf-8", errors="replace"), dtype=np.uint8)
            commas = np.concatenate(([0], np.cumsum(data == ord(","))))
            ends = np.concatenate(([0], np.flatnonzero(data == ord("\n")), [len(data)]))
            self._counts = np.diff(commas[ends]) + 1 if self.text else np.zeros(0, dtype=np.int64)
        return self._counts

    def tail(self, start: int) -> "Lines":
        return Lines(self.path, self.text[start:], self.numbers[start:])


def read_lines(path: Path) -> Lines:
    """Non-blank lines of ``path`` with their line numbers."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise DataError(f"{path}: cannot read ({exc.strerror or exc})") from exc
    text = raw.decode("utf-8-sig", errors="replace").splitlines()
    if "" in text:
        numbers = [i for i, line in enumerate(text, start=1) if line]
        text = [line for line in text if line]
        return Lines(path, text, np.asarray(numbers, dtype=np.int64))
    return Lines(path, text, np.arange(1, len(text) + 1, dtype=np.int64))


def _fast_ints(lines: Lines, nfields: int) -> np.ndarray | None:
    """All lines as one int64 array, or None if anything is irregular."""
    n = len(lines.text)
    counts = lines.field_counts()
    if n == 0 or counts.min() != nfields or counts.max() != nfields:
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        try:
            values = np.fromstring(",".join(lines.text), dtype=np.int64, sep=",")
        except (ValueError, DeprecationWarning):
            return None
    if values.size != n * nfields:
        return None
    return values.reshape(n, nfields)


def _field_problem(fields: list[str], nfields: int, str_cols: frozenset[int]) -> str | None:
    if len(fields) != nfields:
        return f"{len(fields)} fields, expected {nfields}"
    for j, f in enumerate(fields):
        if j in str_cols:
            if not f.strip():
                return f"field {j + 1} is empty"
        elif not _INT.match(f):
            if not f.strip():
                return f"field {j + 1} is empty"
            return f"field {j + 1} is not an integer: {f.strip()[:20]!r}"
    return None


def check_field_count(lines: Lines, nfields: int, what: str) -> None:
    """Raise if most lines have another number of fields than ``nfields``.

    That is a file with the wrong number of channels (or columns), not a
    few malformed lines. ``what`` describes the expected fields.
    """
    counts = lines.field_counts()
    if counts.size == 0 or (counts.min() == counts.max() == nfields):
        return
    values, freq = np.unique(counts, return_counts=True)
    modal = int(values[np.argmax(freq)])
    if modal != nfields:
        first = int(lines.numbers[int(np.argmax(counts == modal))])
        raise DataError(
            f"{lines.path}, line {first}: {modal} comma-separated fields per line, expected "
            f"{nfields} ({what}); myogen supports only 8-channel Myo data"
        )


def _drop_bad(lines: Lines, bad: list[tuple[int, str]]) -> None:
    """Warn about a tolerable number of bad lines, raise on more."""
    if not bad:
        return
    n = len(lines.text)
    first_line, reason = bad[0]
    limit = bad_line_limit(n)
    if len(bad) > limit:
        raise DataError(
            f"{lines.path}, line {first_line}: malformed line ({reason}); "
            f"{len(bad)} of {n} lines are malformed, more than the {limit} that are "
            f"skipped (see {DOCS})"
        )
    warnings.warn(
        f"{lines.path}: skipped {len(bad)} malformed line(s) of {n} "
        f"(first: line {first_line}: {reason})",
        MyogenWarning,
        stacklevel=4,
    )


def parse_ints(lines: Lines, nfields: int) -> tuple[np.ndarray, np.ndarray]:
    """Parse lines of ``nfields`` integers: (values (n, nfields), line numbers)."""
    values = _fast_ints(lines, nfields)
    if values is not None:
        return values, lines.numbers
    rows, nums, bad = [], [], []
    no_str: frozenset[int] = frozenset()
    for line, num in zip(lines.text, lines.numbers.tolist()):
        if not line.strip():
            continue
        fields = line.split(",")
        problem = _field_problem(fields, nfields, no_str)
        if problem is None:
            rows.append([int(f) for f in fields])
            nums.append(num)
        else:
            bad.append((num, problem))
    _drop_bad(lines, bad)
    out = np.array(rows, dtype=np.int64).reshape(len(rows), nfields)
    return out, np.asarray(nums, dtype=np.int64)


def parse_with_strings(lines: Lines, nfields: int, str_col: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Like :func:`parse_ints` with one text column ``str_col``.

    Returns (int values (n, nfields - 1) without that column, the text
    column (n,) stripped, line numbers).
    """
    int_cols = [j for j in range(nfields) if j != str_col]
    # fast path: pull the text column out of every line, parse the rest at once
    counts = lines.field_counts()
    if counts.size and counts.min() == counts.max() == nfields:
        split = [line.split(",") for line in lines.text]
        labels = [fields[str_col].strip() for fields in split]
        rest = Lines(lines.path, [",".join(fields[j] for j in int_cols) for fields in split], lines.numbers)
        values = _fast_ints(rest, nfields - 1)
        if values is not None and all(labels):
            return values, np.array(labels, dtype=str), lines.numbers
    rows, texts, nums, bad = [], [], [], []
    str_cols = frozenset([str_col])
    for line, num in zip(lines.text, lines.numbers.tolist()):
        if not line.strip():
            continue
        fields = line.split(",")
        problem = _field_problem(fields, nfields, str_cols)
        if problem is None:
            rows.append([int(fields[j]) for j in int_cols])
            texts.append(fields[str_col].strip())
            nums.append(num)
        else:
            bad.append((num, problem))
    _drop_bad(lines, bad)
    out = np.array(rows, dtype=np.int64).reshape(len(rows), nfields - 1)
    return out, np.array(texts, dtype=str), np.asarray(nums, dtype=np.int64)


def check_int8(path: Path, emg: np.ndarray, numbers: np.ndarray, unit: str = "line") -> None:
    """Raise naming the first line (or frame) with a value outside -128..127."""
    if emg.size == 0:
        return
    outside = (emg < INT8_MIN) | (emg > INT8_MAX)
    if not outside.any():
        return
    row = int(np.flatnonzero(outside.any(axis=1))[0])
    col = int(np.flatnonzero(outside[row])[0])
    raise DataError(
        f"{path}, {unit} {int(numbers[row])}: value {int(emg[row, col])} (channel {col}) is outside "
        f"the int8 range {INT8_MIN}..{INT8_MAX}; myogen expects raw Myo samples"
    )


def require_rows(lines: Lines, n_rows: int) -> None:
    if n_rows == 0:
        raise DataError(f"{lines.path}: no data lines")
