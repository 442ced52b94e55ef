"""Shared parsing for the comma-separated text layouts, in bounded memory.

A file is read in blocks of whole lines (:data:`BLOCK_BYTES`); each block is
parsed by numpy's C parser straight from its bytes (lines with a wrong field
count are found and set aside vectorised), and only a block that numpy
still cannot take (a malformed field in it) is parsed line by line, to find
the bad lines and report them by number. Integer fields are kept as int32
(saturated: anything beyond is out of every range myogen accepts), so
memory follows the file's content, never a Python object per line or field.

Bad-line rule (also in ``docs/data-formats.md``): a file whose malformed
lines number at most ``max(5, 0.1 % of its lines)`` loads with those lines
skipped and one :class:`MyogenWarning`; more than that is an error naming
the first bad line.
"""

from __future__ import annotations

import os
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..limits import MAX_FRAMES, MAX_LINE_BYTES, MAX_TEXT_BYTES
from ..recording import INT8_MAX, INT8_MIN
from . import MyogenWarning

DOCS = "docs/data-formats.md"

BLOCK_BYTES = 1 << 20  # bytes parsed at a time

_INT = re.compile(r"\s*[+-]?\d+\s*\Z", re.ASCII)
_WHITESPACE = np.zeros(256, dtype=bool)
_WHITESPACE[[9, 10, 11, 12, 13, 32]] = True
_NUMERIC = np.zeros(256, dtype=bool)  # bytes numpy's integer parser may see
_NUMERIC[[ord(c) for c in "0123456789+-, \t\r\n"]] = True
_I32 = np.iinfo(np.int32)


def bad_line_limit(n_lines: int) -> int:
    """How many malformed lines a file of ``n_lines`` data lines may have."""
    return max(5, int(n_lines * 0.001))


def open_text(path: Path):
    """``path`` opened for binary reading, refused first if it is too large to be a recording."""
    try:
        size = os.stat(path).st_size
        if size > MAX_TEXT_BYTES:
            raise DataError(
                f"{path}: {size} bytes is more than the {MAX_TEXT_BYTES >> 30} GiB a text "
                f"recording may have (see {DOCS})"
            )
        return open(path, "rb")
    except OSError as exc:
        raise DataError(f"{path}: cannot read ({exc.strerror or exc})") from exc


def _line_too_long(path: Path, line: int) -> DataError:
    return DataError(
        f"{path}, line {line}: a line longer than {MAX_LINE_BYTES >> 10} KiB; this is not a "
        "text recording (or a newline is missing)"
    )


def read_head_line(fh, path: Path, line: int) -> bytes | None:
    """One line (without its end) from ``fh``, None at the end of the file; bounded length."""
    raw = fh.readline(MAX_LINE_BYTES + 1)
    if not raw:
        return None
    if len(raw) > MAX_LINE_BYTES and not raw.endswith(b"\n"):
        raise _line_too_long(path, line)
    if line == 1 and raw.startswith(b"\xef\xbb\xbf"):
        raw = raw[3:]
    return raw.rstrip(b"\r\n")


def _blocks(fh, path: Path, first_line: int):
    """(bytes of whole lines, number of their first line) until the end of ``fh``."""
    carry = b""
    line = first_line
    at_start = fh.tell() == 0
    while True:
        try:
            chunk = fh.read(BLOCK_BYTES)
        except OSError as exc:
            raise DataError(f"{path}: cannot read ({exc.strerror or exc})") from exc
        if at_start:
            if chunk.startswith(b"\xef\xbb\xbf"):
                chunk = chunk[3:]
            at_start = False
        if not chunk:
            break
        data = carry + chunk
        cut = data.rfind(b"\n")
        if cut < 0:
            carry = data
            if len(carry) > MAX_LINE_BYTES:
                raise _line_too_long(path, line)
            continue
        block, carry = data[: cut + 1], data[cut + 1 :]
        yield block, line
        line += block.count(b"\n")
    if carry:
        if len(carry) > MAX_LINE_BYTES:
            raise _line_too_long(path, line)
        yield carry, line


@dataclass
class Table:
    """The parsed data lines of one file.

    ``ints`` holds the integer fields (the text column removed) as int32,
    saturated; ``numbers`` the 1-based line number of each row; ``tokens``
    the index into ``token_text`` of each row's text field (when there is one).
    """

    path: Path
    ints: np.ndarray
    numbers: np.ndarray
    tokens: np.ndarray | None = None
    token_text: list[str] = field(default_factory=list)
    token_line: list[int] = field(default_factory=list)  # line of each token's first appearance

    def __len__(self) -> int:
        return len(self.ints)

    def field_text(self, row: int, column: int, str_col: int | None = None) -> str:
        """The text of integer column ``column`` of ``row`` as written in the file."""
        text = line_text(self.path, int(self.numbers[row]))
        fields = text.split(",")
        j = column if str_col is None or column < str_col else column + 1
        return fields[j].strip() if j < len(fields) else "?"


def line_text(path: Path, number: int) -> str:
    """Line ``number`` (1-based) of ``path``, for an error message."""
    with open_text(path) as fh:
        for block, first in _blocks(fh, path, 1):
            lines = block.split(b"\n")
            if block.endswith(b"\n"):
                lines.pop()
            if number < first + len(lines):
                return lines[number - first].decode("utf-8", errors="replace").strip()
    return ""


class _Rows:
    """Rows appended block by block into one array, sized from an estimate.

    Collecting blocks in a list and concatenating them would hold every row
    twice at the end; this holds them once (plus the estimate's slack).
    """

    def __init__(self, shape_tail: tuple[int, ...], dtype, estimate: int):
        self.data = np.empty((max(estimate, 16),) + shape_tail, dtype=dtype)
        self.n = 0

    def add(self, rows: np.ndarray) -> None:
        end = self.n + len(rows)
        if end > len(self.data):
            grown = np.empty((max(end, len(self.data) * 5 // 4),) + self.data.shape[1:], dtype=self.data.dtype)
            grown[: self.n] = self.data[: self.n]
            self.data = grown
        self.data[self.n : end] = rows
        self.n = end

    def result(self) -> np.ndarray:
        return self.data[: self.n]


@dataclass
class _Scan:
    """What the blocks of one file add up to, besides the rows."""

    n_lines: int = 0
    bad_count: int = 0
    first_bad: tuple[int, str] | None = None
    count_lines: dict[int, int] = field(default_factory=dict)  # fields per line -> first line
    count_freq: dict[int, int] = field(default_factory=dict)  # fields per line -> how many lines

    def bad(self, number: int, reason: str) -> None:
        self.bad_count += 1
        if self.first_bad is None:
            self.first_bad = (number, reason)

    def wrong_counts(self, numbers: np.ndarray, counts: np.ndarray, nfields: int) -> None:
        """Lines (in file order) malformed by their field count alone."""
        if len(numbers):
            self.bad(int(numbers[0]), f"{int(counts[0])} fields, expected {nfields}")
            self.bad_count += len(numbers) - 1


def _field_problem(fields: list[str], nfields: int, str_col: int | None) -> str | None:
    if len(fields) != nfields:
        return f"{len(fields)} fields, expected {nfields}"
    for j, f in enumerate(fields):
        if not f.strip():
            return f"field {j + 1} is empty"
        if j != str_col and not _INT.match(f):
            return f"field {j + 1} is not an integer: {f.strip()[:20]!r}"
    return None


def _slow_block(lines: list[bytes], numbers: np.ndarray, nfields: int, str_col: int | None, scan: _Scan):
    rows, nums, texts = [], [], []
    for raw, num in zip(lines, numbers.tolist()):
        line = raw.decode("utf-8", errors="replace")
        fields = line.split(",")
        problem = _field_problem(fields, nfields, str_col)
        if problem is not None:
            scan.bad(num, problem)
            continue
        rows.append([max(_I32.min, min(_I32.max, int(f))) for j, f in enumerate(fields) if j != str_col])
        if str_col is not None:
            texts.append(fields[str_col].strip())
        nums.append(num)
    k = nfields - (str_col is not None)
    return np.array(rows, dtype=np.int32).reshape(len(rows), k), np.asarray(nums, dtype=np.int32), texts


def _fast_block(arr, starts, ends, commas, nfields: int, str_col: int | None):
    """Rows (int32) and text fields of a block whose lines are all well-formed, else None.

    ``arr`` is the block (blank lines already spaces), ``commas`` the comma
    positions. Temporaries stay within a few bytes per byte of the block.
    """
    m = len(starts)
    buf = arr.copy()
    texts = None
    if str_col is not None:
        at = commas.reshape(m, nfields - 1)
        lo = at[:, str_col - 1] + 1
        hi = at[:, str_col]  # the comma after the text field
        lengths = hi - lo
        width = int(lengths.max())
        if width == 0 or width * m > 4 * arr.size:
            return None
        raw = np.zeros((m, width), dtype=np.uint8)
        for w in range(width + 1):
            sel = lengths >= w
            if w < width:
                inside = lengths > w
                raw[inside, w] = arr[lo[inside] + w]
            buf[lo[sel] + w] = ord(" ")  # numpy then sees only the integer fields
        texts = raw.view(f"S{width}").reshape(m)
    if not _NUMERIC[buf].all():
        return None
    buf[buf == ord("\r")] = ord(" ")
    buf[buf == ord("\n")] = ord(",")
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        try:
            values = np.fromstring(buf[: int(ends[-1])].tobytes(), dtype=np.int64, sep=",")
        except (ValueError, DeprecationWarning):
            return None
    del buf
    k = nfields - (str_col is not None)
    if values.size != m * k:
        return None
    np.clip(values, _I32.min, _I32.max, out=values)
    ints = values.astype(np.int32).reshape(m, k)
    del values
    if texts is None:
        return ints, None
    uniq, inverse = np.unique(texts, return_inverse=True)
    words = [u.decode("utf-8", errors="replace").strip() for u in uniq.tolist()]
    if not all(words):
        return None
    return ints, (words, inverse.reshape(-1))


class _Tokens:
    """The distinct text fields of a file, each with the line it first appears on."""

    def __init__(self) -> None:
        self.ids: dict[str, int] = {}
        self.text: list[str] = []
        self.line: list[int] = []

    def id(self, word: str, line: int) -> int:
        got = self.ids.get(word)
        if got is None:
            got = self.ids[word] = len(self.text)
            self.text.append(word)
            self.line.append(line)
        return got


def _parse_block(block: bytes, first: int, nfields: int, str_col: int | None, scan: _Scan, tokens: _Tokens):
    """(int rows, their line numbers, their token ids or None) of one block of whole lines."""
    arr = np.frombuffer(block, dtype=np.uint8)
    nl = np.flatnonzero(arr == ord("\n"))
    starts = np.concatenate(([0], nl + 1))
    ends = np.concatenate((nl, [arr.size]))
    del nl
    numbers = np.arange(first, first + len(starts), dtype=np.int64)
    keep = np.zeros(len(starts), dtype=bool)  # non-blank lines
    real = starts < arr.size
    keep[real] = np.logical_or.reduceat(~_WHITESPACE[arr], starts[real])
    commas = np.flatnonzero(arr == ord(","))
    counts = (np.searchsorted(commas, ends) - np.searchsorted(commas, starts) + 1)[keep]
    lengths = np.diff(np.concatenate((starts, [arr.size])))  # with the newline
    starts, ends, numbers = starts[keep], ends[keep], numbers[keep]
    k = nfields - (str_col is not None)
    no_rows = np.zeros((0, k), dtype=np.int32), np.zeros(0, dtype=np.int32), None
    if not len(starts):
        return no_rows
    scan.n_lines += len(starts)
    vals, first_at = np.unique(counts, return_index=True)
    for c, at, freq in zip(vals.tolist(), first_at.tolist(), np.bincount(np.searchsorted(vals, counts))):
        scan.count_lines.setdefault(c, int(numbers[at]))
        scan.count_freq[c] = scan.count_freq.get(c, 0) + int(freq)

    fits = counts == nfields
    if not fits.any():
        scan.wrong_counts(numbers, counts, nfields)
        return no_rows
    # lines with another field count are malformed for certain: blank them (with the
    # blank lines) and let numpy parse the rest; any other fault takes the slow path
    used = keep.copy()
    used[keep] = fits
    work = arr
    if not used.all():
        work = arr.copy()
        work[np.repeat(~used, lengths)] = ord(" ")
    at = commas if fits.all() else np.flatnonzero(work == ord(","))
    parsed = _fast_block(work, starts[fits], ends[fits], at, nfields, str_col)
    del work, at, commas
    if parsed is None:
        lines = [block[s:e] for s, e in zip(starts.tolist(), ends.tolist())]
        ints, row_numbers, texts = _slow_block(lines, numbers, nfields, str_col, scan)
        ids = None
        if str_col is not None:
            ids = np.array([tokens.id(t, n) for t, n in zip(texts, row_numbers.tolist())], dtype=np.int32)
        return ints, row_numbers, ids
    if not fits.all():
        scan.wrong_counts(numbers[~fits], counts[~fits], nfields)
        numbers = numbers[fits]
    ints, text = parsed
    ids = None
    if text is not None:
        words, inverse = text
        firsts = np.full(len(words), len(inverse))
        np.minimum.at(firsts, inverse, np.arange(len(inverse)))
        local = np.array([tokens.id(w, int(numbers[f])) for w, f in zip(words, firsts.tolist())], dtype=np.int32)
        ids = local[inverse]
    return ints, numbers.astype(np.int32), ids


def read_table(
    path: Path,
    nfields: int,
    what: str,
    *,
    str_col: int | None = None,
    fh=None,
    first_line: int = 1,
    max_rows: int = MAX_FRAMES,
) -> Table:
    """Parse the data lines of ``path`` (or of the open ``fh``, from ``first_line`` on).

    Every line must have ``nfields`` comma-separated integers (one of them,
    ``str_col``, free text). Applies the bad-line rule; raises if most lines
    have another field count (``what`` names the expected fields), or if the
    file has more than ``max_rows`` rows.
    """
    own = fh is None
    if own:
        fh = open_text(path)
    scan = _Scan()
    tokens = _Tokens()
    k = nfields - (str_col is not None)
    rows = nums = ids = None  # _Rows, made once the first block tells the bytes per line
    try:
        try:
            remaining = os.fstat(fh.fileno()).st_size - fh.tell()
        except (OSError, AttributeError, ValueError):
            remaining = 0
        for block, first in _blocks(fh, path, first_line):
            block_rows, block_nums, block_ids = _parse_block(block, first, nfields, str_col, scan, tokens)
            if rows is None:
                per_line = len(block) / (block.count(b"\n") + 1)
                estimate = min(max_rows + 1, int(remaining / max(per_line, 1.0) * 1.05) + len(block_rows))
                rows, nums, ids = _Rows((k,), np.int32, estimate), _Rows((), np.int32, estimate), _Rows((), np.int32, estimate)
            if rows.n + len(block_rows) > max_rows:
                left = "" if max_rows == MAX_FRAMES else " left"
                raise DataError(
                    f"{path}: more than the {max_rows} frames{left} of the {MAX_FRAMES} that myogen "
                    f"reads from a recording (see {DOCS})"
                )
            rows.add(block_rows)
            nums.add(block_nums)
            if block_ids is not None:
                ids.add(block_ids)
    finally:
        if own:
            fh.close()

    _check_field_count(path, scan, nfields, what)
    _apply_bad_line_rule(path, scan)
    if rows is None or not rows.n:
        raise DataError(f"{path}: no data lines")
    table = Table(path=path, ints=rows.result(), numbers=nums.result())
    if str_col is not None:
        table.tokens = ids.result()
        table.token_text = tokens.text
        table.token_line = tokens.line
    return table


def _check_field_count(path: Path, scan: _Scan, nfields: int, what: str) -> None:
    """Raise if most lines have another number of fields than ``nfields``.

    That is a file with the wrong number of channels (or columns), not a
    few malformed lines.
    """
    if not scan.count_freq:
        return
    modal = max(scan.count_freq, key=lambda c: (scan.count_freq[c], -c))  # a tie: the fewer fields
    if modal != nfields:
        raise DataError(
            f"{path}, line {scan.count_lines[modal]}: {modal} comma-separated fields per line, "
            f"expected {nfields} ({what}); myogen supports only 8-channel Myo data"
        )


def _apply_bad_line_rule(path: Path, scan: _Scan) -> None:
    """Warn about a tolerable number of bad lines, raise on more."""
    if not scan.bad_count:
        return
    n = scan.n_lines
    first_line, reason = scan.first_bad
    limit = bad_line_limit(n)
    if scan.bad_count > limit:
        raise DataError(
            f"{path}, line {first_line}: malformed line ({reason}); "
            f"{scan.bad_count} of {n} lines are malformed, more than the {limit} that are "
            f"skipped (see {DOCS})"
        )
    warnings.warn(
        f"{path}: skipped {scan.bad_count} malformed line(s) of {n} "
        f"(first: line {first_line}: {reason})",
        MyogenWarning,
        stacklevel=4,
    )


def check_int8(table: Table, emg: np.ndarray, str_col: int | None = None) -> None:
    """Raise naming the first line with a value outside -128..127, quoting it as written."""
    if emg.size == 0:
        return
    outside = (emg < INT8_MIN) | (emg > INT8_MAX)
    if not outside.any():
        return
    row = int(np.flatnonzero(outside.any(axis=1))[0])
    col = int(np.flatnonzero(outside[row])[0])
    raise DataError(
        f"{table.path}, line {int(table.numbers[row])}: value {table.field_text(row, col, str_col)} "
        f"(channel {col}) is outside the int8 range {INT8_MIN}..{INT8_MAX}; myogen expects raw Myo samples"
    )
