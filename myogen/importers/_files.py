"""What every folder layout shares: finding its files, stacking them into a Recording.

Each file of a session is one segment (a continuous recording: the envelope
filter restarts there) with its own label and repetition, per frame.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..recording import MYO_CHANNELS, MYO_SAMPLE_RATE, Recording


def matching_files(
    folder: Path, pattern: re.Pattern, what: str, layout: str
) -> list[tuple[tuple[int, ...], Path]]:
    """Files of ``folder`` whose name matches ``pattern``, with the pattern's
    integer groups, sorted by them; an error naming ``what`` if there are none."""
    found = []
    try:
        entries = list(folder.iterdir())
    except OSError as exc:
        raise DataError(f"{folder}: cannot read the folder ({exc.strerror or exc})") from exc
    for p in entries:
        m = pattern.match(p.name)
        if m and p.is_file():
            found.append((tuple(int(g) for g in m.groups()), p))
    if not found:
        raise DataError(f"{folder}: no {what} files ({layout} layout)")
    return sorted(found)


def make_recording(source: Path, **fields) -> Recording:
    """A Recording of ``source``; a check it fails is an error naming the file."""
    try:
        return Recording(**fields)
    except DataError as exc:
        raise DataError(f"{source}: {exc}") from None


def stack_segments(
    parts: list[tuple[np.ndarray, np.ndarray | int, np.ndarray | int]],
    gestures: tuple[str, ...],
    source: Path,
) -> Recording:
    """One Recording from per-file ``(emg, labels, repetitions)``, each file a segment.

    ``labels`` and ``repetitions`` are per-frame arrays or one value for the file.
    """
    if not parts:  # nothing selected in this source
        parts = [(np.zeros((0, MYO_CHANNELS), dtype=np.int16), 0, 0)]
    emg, labels, reps, segs = [], [], [], []
    for segment, (frames, label, rep) in enumerate(parts):
        n = len(frames)
        emg.append(frames)
        labels.append(np.broadcast_to(np.asarray(label, dtype=np.int64), (n,)))
        reps.append(np.broadcast_to(np.asarray(rep, dtype=np.int64), (n,)))
        segs.append(np.full(n, segment, dtype=np.int64))
    return make_recording(
        source,
        emg=np.concatenate(emg).astype(np.int16, copy=False),
        labels=np.concatenate(labels),
        repetitions=np.concatenate(reps),
        segments=np.concatenate(segs),
        sample_rate=MYO_SAMPLE_RATE,
        gestures=gestures,
        sources=(str(source),),
    )
