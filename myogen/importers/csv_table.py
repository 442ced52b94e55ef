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
from ..recording import MYO_SAMPLE_RATE, Recording, check_sample_rate
from . import is_selected
from ._files import make_recording
from ._text import Table, check_int8, open_text, read_head_line, read_table

_RATE = re.compile(r"#\s*sample[_ ]rate\s*[:=]\s*(\S+?)\s*(?:hz)?\s*\Z", re.IGNORECASE)
_NUMBER = re.compile(r"[+-]?\d+\Z", re.ASCII)


def _expected_header(n: int) -> str:
    return ",".join([f"c{i}" for i in range(n)] + ["label", "repetition"])


def _read_header(fh, path: Path, channels: int | None) -> tuple[float, int, int]:
    """(sample rate, channel count, number of the first data line); ``fh`` is left there."""
    rate = MYO_SAMPLE_RATE
    number = 0
    seen = False  # a non-blank line
    while True:
        number += 1
        raw = read_head_line(fh, path, number)
        if raw is None:
            if not seen:
                raise DataError(f"{path}: the file is empty (expected a header {_expected_header(8)})")
            raise DataError(f"{path}: no header line (expected {_expected_header(8)})")
        line = raw.decode("utf-8", errors="replace").strip()
        if not line:
            continue
        seen = True
        if not line.startswith("#"):
            break
        m = _RATE.match(line)
        if m:
            rate = check_sample_rate(m.group(1), f"{path}, line {number}")
    fields = [f.strip() for f in line.split(",")]
    n = len(fields) - 2
    if n < 1 or fields != _expected_header(n).split(","):
        hint = ""
        if re.match(r"R_\d+_C_\d+\.csv\Z", path.name):
            hint = " (this looks like a LibEMG file: pass its folder)"
        raise DataError(
            f"{path}, line {number}: header must be exactly c0,c1,...,c<n-1>,label,repetition "
            f"(for the Myo: {_expected_header(8)}), got {line[:80]!r}{hint}"
        )
    if channels is not None and n != channels:
        raise DataError(
            f"{path}, line {number}: the header names {n} EMG channel(s) (c0..c{n - 1}), "
            f"expected {channels}; myogen supports only {channels}-channel Myo data"
        )
    return rate, n, number + 1


def _gesture_names(table: Table, class_names: tuple[str, ...] | None, select: tuple[str, ...] | None) -> list[str | None]:
    """Gesture name of each label token (None: not selected), checked in the order of the lines."""
    names: list[str | None] = [None] * len(table.token_text)
    spelled: dict[str, tuple[object, int]] = {}  # gesture -> (how the file writes it, first line)
    for t in sorted(range(len(names)), key=lambda i: table.token_line[i]):
        token, line = table.token_text[t], table.token_line[t]
        where = f"{table.path}, line {line}"
        if _NUMBER.match(token):
            cls = int(token)
            if class_names is None:
                raise DataError(
                    f"{where}: label {token} is a class number; pass --gestures with the "
                    "class names in class-index order (or write gesture names in the file)"
                )
            if not 0 <= cls < len(class_names):
                if select is not None:  # a class --gestures does not name was not asked for
                    continue
                raise DataError(
                    f"{where}: label {token} has no name: --gestures lists {len(class_names)} "
                    f"name(s) ({', '.join(class_names)}), in class-index order from 0"
                )
            name, spelling = canonical_name(class_names[cls], "--gestures"), cls
        else:
            if not is_selected(token, select):
                continue
            name, spelling = canonical_name(token, where), gesture_key(token)
        if select is not None and name not in select:
            continue
        # two spellings of one gesture (rest and neutral) would silently merge two classes
        if name in spelled and spelled[name][0] != spelling:
            raise DataError(
                f"{where}: label {token!r} means gesture {name!r}, which line {spelled[name][1]} "
                f"writes as {spelled[name][0]!r}; write one name per gesture"
            )
        spelled.setdefault(name, (spelling, line))
        names[t] = name
    return names


def load(
    path: Path,
    class_names: tuple[str, ...] | None = None,
    *,
    select: tuple[str, ...] | None = None,
    channels: int | None = None,
    labelled: bool = True,
) -> Recording:
    """Load one CSV file (only the rows of ``select``'s gestures, when given).

    ``labelled=False`` (predict, verify): the label column is read but not
    interpreted, so class numbers need no ``--gestures``.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: not a file")
    with open_text(path) as fh:
        rate, n_ch, first = _read_header(fh, path, channels)
        table = read_table(
            path, n_ch + 2, f"{n_ch} channels, label and repetition", str_col=n_ch, fh=fh, first_line=first
        )
    names = _gesture_names(table, class_names, select) if labelled else ["unlabelled"] * len(table.token_text)
    # gesture order: class-name order when given, then first appearance
    present = [n for n in dict.fromkeys(n for _, n in sorted(zip(table.token_line, names)) if n is not None)]
    order = sorted(
        present,
        key=lambda g: class_names.index(g) if class_names and g in class_names else len(class_names or ()),
    )
    token_to_label = np.array([-1 if n is None else order.index(n) for n in names], dtype=np.int64)
    labels = token_to_label[table.tokens]
    if select is not None and (labels < 0).any():
        keep = labels >= 0
        table = Table(table.path, table.ints[keep], table.numbers[keep])
        labels = labels[keep]
    emg = table.ints[:, :n_ch]
    reps = table.ints[:, n_ch]
    check_int8(table, emg, str_col=n_ch)
    bad_rep = (reps < 0) | (reps == np.iinfo(np.int32).max)
    if bad_rep.any():
        row = int(np.flatnonzero(bad_rep)[0])
        raise DataError(
            f"{path}, line {int(table.numbers[row])}: repetition must be an integer from 0 to "
            f"{np.iinfo(np.int32).max - 1}, got {table.field_text(row, n_ch, str_col=n_ch)}"
        )
    return make_recording(
        path,
        emg=emg.astype(np.int16),
        labels=labels,
        repetitions=reps.astype(np.int64),
        segments=np.zeros(len(emg), dtype=np.int64),
        sample_rate=rate,
        gestures=tuple(order),
        sources=(str(path),),
    )
