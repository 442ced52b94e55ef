"""The Côté-Allard Myo armband layout (UlysseCoteAllard/MyoArmbandDataset).

A session folder (``EvaluationDataset/<person>/{training0,Test0,Test1}`` or
``PreTrainingDataset/<person>/training0``) holds ``classe_<i>.dat`` files:
int16 little-endian, 8 channels interleaved, 200 Hz. File ``i`` is gesture
``i % 7`` and repetition ``i // 7``; each file is one segment.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..recording import MYO_CHANNELS, Recording
from ._files import matching_files, stack_segments
from ._text import check_int8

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


def read_file(path: Path) -> np.ndarray:
    """(n, 8) int16 frames of one ``classe_<i>.dat``, checked."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise DataError(f"{path}: cannot read ({exc.strerror or exc})") from exc
    if len(raw) % _FRAME_BYTES:
        raise DataError(
            f"{path}: {len(raw)} bytes is not a whole number of frames "
            f"({_FRAME_BYTES} bytes each: {MYO_CHANNELS} channels of int16); the file is truncated or not this format"
        )
    if not raw:
        raise DataError(f"{path}: the file is empty")
    emg = np.frombuffer(raw, dtype="<i2").reshape(-1, MYO_CHANNELS)
    check_int8(path, emg, np.arange(len(emg)), unit="frame")
    return emg


def load(path: Path, class_names: tuple[str, ...] | None = None) -> Recording:
    """Load one session folder. ``class_names`` is ignored (labels are fixed)."""
    path = Path(path)
    if not path.is_dir():
        raise DataError(f"{path}: a Côté-Allard session is a folder of classe_<i>.dat files")
    files = [(i, p) for (i,), p in matching_files(path, _FILE, "classe_<i>.dat", "Côté-Allard")]
    present = sorted({i % len(LABELS) for i, _ in files})
    index = {lab: k for k, lab in enumerate(present)}
    parts = [(read_file(file), index[i % len(LABELS)], i // len(LABELS)) for i, file in files]
    return stack_segments(parts, tuple(LABELS[lab] for lab in present), path)
