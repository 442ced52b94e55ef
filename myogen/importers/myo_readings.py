"""The myo-readings layout (aljazfrancic/myo-readings-dataset).

A session folder holds ``<label>.txt`` files, one line per 200 Hz sample:
``c0,...,c7,label``. Files 1..7 alternate about 5 s of rest (label 0) and
5 s of the file's gesture; ``0.txt`` is a minute of rest.

Repetitions come from the label runs: the k-th gesture run is repetition k
and the rest run just before it belongs to it too (a trailing rest run after
the last gesture run joins the last repetition). ``0.txt`` is cut into as
many equal contiguous blocks as the session has repetitions (the maximum
over its gesture files). Each file is one segment.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..limits import MAX_FRAMES
from ..recording import MYO_CHANNELS, Recording
from ._files import matching_files, stack_segments
from ._text import check_int8, read_table

LABELS = (
    "rest",
    "flexion",
    "extension",
    "radial_deviation",
    "ulnar_deviation",
    "pronation",
    "supination",
    "fist",
)

_FILE = re.compile(r"(\d+)\.txt\Z")
_FIELDS = MYO_CHANNELS + 1


def session_files(folder: Path, select: tuple[str, ...] | None = None) -> list[tuple[int, Path]]:
    """(label, path) of the ``<label>.txt`` files in ``folder``, by label.

    A file with an unknown label is an error, unless a gesture selection is
    given (that file cannot be of a selected gesture).
    """
    found = [(label, p) for (label,), p in matching_files(folder, _FILE, "<label>.txt", "myo-readings")]
    if select is not None:
        return [(label, p) for label, p in found if label < len(LABELS)]
    for label, p in found:
        if label >= len(LABELS):
            raise DataError(
                f"{p}: no myo-readings gesture has label {label} (0..{len(LABELS) - 1}: {', '.join(LABELS)})"
            )
    return found


def read_file(path: Path, label: int, max_rows: int = MAX_FRAMES) -> tuple[np.ndarray, np.ndarray]:
    """(emg (n, 8), labels (n,)) of one file, checked; at most ``max_rows`` frames."""
    table = read_table(path, _FIELDS, f"{MYO_CHANNELS} channels and the label", max_rows=max_rows)
    emg = table.ints[:, :MYO_CHANNELS]
    check_int8(table, emg)
    labels = table.ints[:, MYO_CHANNELS]
    foreign = (labels != 0) & (labels != label)
    if foreign.any():
        row = int(np.flatnonzero(foreign)[0])
        allowed = "0 (rest)" if label == 0 else f"0 (rest) or {label} ({LABELS[label]})"
        raise DataError(
            f"{path}, line {int(table.numbers[row])}: label {table.field_text(row, MYO_CHANNELS)} does not "
            f"belong in this file (its labels must be {allowed})"
        )
    return emg.astype(np.int16), labels.astype(np.int64)


def gesture_repetitions(labels: np.ndarray, label: int) -> np.ndarray:
    """Repetition index per frame of a rest/gesture file (see module doc)."""
    active = labels == label
    starts = active & ~np.concatenate(([False], active[:-1]))
    runs_before = np.cumsum(starts)  # gesture runs started up to this frame
    n_runs = int(runs_before[-1]) if len(runs_before) else 0
    if n_runs == 0:
        return np.zeros(len(labels), dtype=np.int64)
    reps = np.where(active, runs_before - 1, runs_before)
    return np.minimum(reps, n_runs - 1).astype(np.int64)


def load(
    path: Path,
    class_names: tuple[str, ...] | None = None,
    *,
    only: tuple[int, ...] | None = None,
    select: tuple[str, ...] | None = None,
    channels: int | None = None,
) -> Recording:
    """Load one session folder. ``class_names`` is ignored (labels are fixed).

    ``only`` restricts the import to those ``<label>.txt`` files; ``select``
    (gesture names) to the files of those gestures (``0.txt`` for rest): the
    others are not read, so a broken file of an unselected gesture does not
    matter. The 8 channels are fixed by the layout.
    """
    path = Path(path)
    if not path.is_dir():
        raise DataError(f"{path}: a myo-readings session is a folder of <label>.txt files")
    files = session_files(path, select)
    if select is not None:
        files = [(label, p) for label, p in files if LABELS[label] in select]
    if only is not None:
        missing = sorted(set(only) - {label for label, _ in files})
        if missing:
            raise DataError(f"{path}: no file {', '.join(f'{m}.txt' for m in missing)}")
        files = [(label, p) for label, p in files if label in only]
    parts = []
    max_reps = 1
    for label, file in files:
        emg, labels = read_file(file, label, MAX_FRAMES - sum(len(p[1]) for p in parts))
        if label == 0:
            reps = None
        else:
            if not (labels == label).any():
                raise DataError(
                    f"{file}: no line is labelled {label} ({LABELS[label]}); a gesture file "
                    "alternates rest (0) and its own gesture"
                )
            reps = gesture_repetitions(labels, label)
            max_reps = max(max_reps, int(reps.max()) + 1)
        parts.append((label, emg, labels, reps))

    present = sorted({0} | {label for label, *_ in parts})
    index = {lab: i for i, lab in enumerate(present)}
    remap = np.zeros(len(LABELS), dtype=np.int64)
    for lab, i in index.items():
        remap[lab] = i
    stacked = []
    for label, emg, labels, reps in parts:
        if reps is None:  # 0.txt: equal contiguous blocks, one per repetition
            reps = (np.arange(len(labels), dtype=np.int64) * max_reps) // len(labels)
        stacked.append((emg, remap[labels], reps))
    return stack_segments(stacked, tuple(LABELS[lab] for lab in present), path)
