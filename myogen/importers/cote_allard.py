"""The Côté-Allard Myo armband layout (UlysseCoteAllard/MyoArmbandDataset).

A session folder (``EvaluationDataset/<person>/{training0,Test0,Test1}`` or
``PreTrainingDataset/<person>/training0``) holds ``classe_<i>.dat`` files:
int16 little-endian, 8 channels interleaved, 200 Hz. File ``i`` is gesture
``i % 7`` and repetition ``i // 7``; each file is one segment.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..limits import MAX_FRAMES
from ..recording import INT8_MAX, INT8_MIN, MYO_CHANNELS, Recording
from ._files import matching_files, stack_segments

LABELS = (
    "rest",
    "radial_deviation",
    "flexion",
    "ulnar_deviation",
    "extension",
    "fist",
    "hand_open",
)

_FILE = re.compile(r"classe_(\d+)\.dat\Z")
_FRAME_BYTES = 2 * MYO_CHANNELS


def frame_count(path: Path) -> int:
    """Frames in ``path`` from its size, checked before anything is read."""
    try:
        size = os.stat(path).st_size
    except OSError as exc:
        raise DataError(f"{path}: cannot read ({exc.strerror or exc})") from exc
    if size % _FRAME_BYTES:
        raise DataError(
            f"{path}: {size} bytes is not a whole number of frames "
            f"({_FRAME_BYTES} bytes each: {MYO_CHANNELS} channels of int16); the file is truncated or not this format"
        )
    if not size:
        raise DataError(f"{path}: the file is empty")
    return size // _FRAME_BYTES


def read_file(path: Path) -> np.ndarray:
    """(n, 8) int16 frames of one ``classe_<i>.dat``, checked."""
    n = frame_count(path)
    if n > MAX_FRAMES:
        raise DataError(f"{path}: {n} frames, more than the {MAX_FRAMES} myogen reads from one recording")
    try:
        emg = np.fromfile(path, dtype="<i2", count=n * MYO_CHANNELS)
    except (OSError, ValueError) as exc:
        raise DataError(f"{path}: cannot read ({getattr(exc, 'strerror', None) or exc})") from exc
    if emg.size != n * MYO_CHANNELS:
        raise DataError(f"{path}: the file changed size while it was read")
    emg = emg.reshape(n, MYO_CHANNELS)
    outside = (emg < INT8_MIN) | (emg > INT8_MAX)
    if outside.any():
        row = int(np.flatnonzero(outside.any(axis=1))[0])
        col = int(np.flatnonzero(outside[row])[0])
        raise DataError(
            f"{path}, frame {row}: value {int(emg[row, col])} (channel {col}) is outside the int8 range "
            f"{INT8_MIN}..{INT8_MAX}; myogen expects raw Myo samples"
        )
    return emg.astype(np.int16, copy=False)


def load(
    path: Path,
    class_names: tuple[str, ...] | None = None,
    *,
    select: tuple[str, ...] | None = None,
    channels: int | None = None,
) -> Recording:
    """Load one session folder; with ``select``, only the files of those gestures are read.

    ``class_names`` is ignored (labels are fixed), and so are the 8 channels.
    """
    path = Path(path)
    if not path.is_dir():
        raise DataError(f"{path}: a Côté-Allard session is a folder of classe_<i>.dat files")
    files = [(i, p) for (i,), p in matching_files(path, _FILE, "classe_<i>.dat", "Côté-Allard")]
    if select is not None:
        files = [(i, p) for i, p in files if LABELS[i % len(LABELS)] in select]
    total = sum(frame_count(p) for _, p in files)
    if total > MAX_FRAMES:
        raise DataError(f"{path}: {total} frames, more than the {MAX_FRAMES} myogen reads from one recording")
    present = sorted({i % len(LABELS) for i, _ in files})
    index = {lab: k for k, lab in enumerate(present)}
    parts = [(read_file(file), index[i % len(LABELS)], i // len(LABELS)) for i, file in files]
    return stack_segments(parts, tuple(LABELS[lab] for lab in present), path)
