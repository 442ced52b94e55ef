"""A plain CSV table, the format to convert anything else into.

::

    # sample_rate: 200          (optional; 200 Hz when absent)
    c0,c1,c2,c3,c4,c5,c6,c7,label,repetition
    -3,5,0,1,-2,7,4,0,rest,0
    ...

The header must be exactly ``c0,...,c<n-1>,label,repetition`` (any channel
count n >= 1 parses; the 8-channel check comes later). A label is a gesture
name (canonicalised, so ``hand_close`` is ``fist``) or a class number, which
needs ``class_names`` (``--gestures``) to name it. The file is one segment.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..gestures import canonical_name, gesture_key
from ..recording import MYO_SAMPLE_RATE, Recording
from ._text import Lines, check_int8, parse_with_strings, read_lines, require_rows

_RATE = re.compile(r"#\s*sample[_ ]rate\s*[:=]\s*([0-9.eE+-]+)\s*(?:hz)?\s*\Z", re.IGNORECASE)
_NUMBER = re.compile(r"[+-]?\d+\Z")


def _expected_header(n: int) -> str:
    return ",".join([f"c{i}" for i in range(n)] + ["label", "repetition"])


def _read_header(lines: Lines) -> tuple[float, int, int]:
    """(sample rate, channel count, index of the first data line)."""
    path = lines.path
    rate = MYO_SAMPLE_RATE
    k = 0
    while k < len(lines.text) and lines.text[k].lstrip().startswith("#"):
        m = _RATE.match(lines.text[k].strip())
        if m:
            try:
                rate = float(m.group(1))
            except ValueError:
                rate = float("nan")
            if not (rate > 0 and np.isfinite(rate)):
                raise DataError(f"{path}, line {lines.numbers[k]}: sample rate must be a positive number of Hz")
        k += 1
    if k >= len(lines.text):
        raise DataError(f"{path}: no header line (expected {_expected_header(8)})")
    fields = [f.strip() for f in lines.text[k].split(",")]
    n = len(fields) - 2
    if n < 1 or fields != _expected_header(n).split(","):
        got = lines.text[k].strip()
        hint = ""
        if re.match(r"R_\d+_C_\d+\.csv\Z", path.name):
            hint = " (this looks like a LibEMG file: pass its folder)"
        raise DataError(
            f"{path}, line {lines.numbers[k]}: header must be exactly c0,c1,...,c<n-1>,label,repetition "
            f"(for the Myo: {_expected_header(8)}), got {got[:80]!r}{hint}"
        )
    return rate, n, k + 1


def load(path: Path, class_names: tuple[str, ...] | None = None) -> Recording:
    """Load one CSV file."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: not a file")
    lines = read_lines(path)
    if not lines.text:
        raise DataError(f"{path}: the file is empty (expected a header {_expected_header(8)})")
    rate, n_ch, start = _read_header(lines)
    body = lines.tail(start)
    values, label_text, numbers = parse_with_strings(body, n_ch + 2, str_col=n_ch)
    require_rows(body, len(values))
    emg = values[:, :n_ch]
    reps = values[:, n_ch]
    check_int8(path, emg, numbers)
    if (reps < 0).any():
        row = int(np.flatnonzero(reps < 0)[0])
        raise DataError(f"{path}, line {int(numbers[row])}: repetition must be >= 0, got {int(reps[row])}")

    uniq, first, inverse = np.unique(label_text, return_index=True, return_inverse=True)
    names = []
    spelled: dict[str, tuple[object, int]] = {}  # gesture -> (how the file writes it, first line)
    for token, row in zip(uniq.tolist(), first.tolist()):
        line = int(numbers[row])
        where = f"{path}, line {line}"
        if _NUMBER.match(token):
            if class_names is None:
                raise DataError(
                    f"{where}: label {token} is a class number; pass --gestures with the "
                    "class names in class-index order (or write gesture names in the file)"
                )
            cls = int(token)
            if not 0 <= cls < len(class_names):
                raise DataError(
                    f"{where}: label {cls} has no name: --gestures lists {len(class_names)} "
                    f"name(s) ({', '.join(class_names)}), in class-index order from 0"
                )
            name, spelling = canonical_name(class_names[cls], "--gestures"), cls
        else:
            name, spelling = canonical_name(token, where), gesture_key(token)
        # two spellings of one gesture (rest and neutral) would silently merge two classes
        if name in spelled and spelled[name][0] != spelling:
            raise DataError(
                f"{where}: label {token!r} means gesture {name!r}, which line {spelled[name][1]} "
                f"writes as {spelled[name][0]!r}; write one name per gesture"
            )
        spelled.setdefault(name, (spelling, line))
        names.append(name)
    # gesture order: class-name order when given, then first appearance
    order = sorted(
        set(names),
        key=lambda g: (
            class_names.index(g) if class_names and g in class_names else len(class_names or ()),
            min(int(first[i]) for i, name in enumerate(names) if name == g),
        ),
    )
    token_to_label = np.array([order.index(name) for name in names], dtype=np.int64)
    return Recording(
        emg=emg.astype(np.int16),
        labels=token_to_label[inverse.reshape(-1)],
        repetitions=reps.astype(np.int64),
        segments=np.zeros(len(emg), dtype=np.int64),
        sample_rate=rate,
        gestures=tuple(order),
        sources=(str(path),),
    )
