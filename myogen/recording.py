"""The in-memory labelled recording that every importer produces.

A :class:`Recording` is a stack of frames (one row per sample, one column
per EMG channel) with, per frame, a gesture label, a repetition index and a
segment index. A *segment* is one stretch of continuous recording (one file,
usually): the envelope filter starts from zero state at the start of each
segment, exactly as the device does when it is switched on.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import DataError, ParameterError
from .gestures import check_names
from .limits import MAX_FRAMES, MAX_SAMPLE_RATE_HZ, MIN_SAMPLE_RATE_HZ

MYO_CHANNELS = 8
MYO_SAMPLE_RATE = 200.0
INT8_MIN, INT8_MAX = -128, 127


def check_sample_rate(rate: float, where: str) -> float:
    """``rate`` as a float if it is a plausible sample rate, else an error naming ``where``."""
    try:
        value = float(rate)
    except (TypeError, ValueError, OverflowError):
        value = float("nan")
    if not (MIN_SAMPLE_RATE_HZ <= value <= MAX_SAMPLE_RATE_HZ):
        raise DataError(
            f"{where}: sample rate {rate} Hz is not a plausible sample rate "
            f"({MIN_SAMPLE_RATE_HZ:g}..{MAX_SAMPLE_RATE_HZ:g} Hz; the Myo records at {MYO_SAMPLE_RATE:g} Hz)"
        )
    return value


def _named(rec: "Recording") -> str:
    return ", ".join(rec.sources) if rec.sources else "(unnamed recording)"


@dataclass(frozen=True)
class Recording:
    """Labelled multi-channel EMG.

    Attributes:
        emg: (n, channels) int16 array of raw samples (int8 range for Myo).
        labels: (n,) int array, index into ``gestures``.
        repetitions: (n,) int array, repetition index (the CV block).
        segments: (n,) int array, id of the continuous stretch a frame is in;
            non-decreasing, frames of one segment are contiguous.
        sample_rate: samples per second.
        gestures: gesture names (canonical, see :mod:`myogen.gestures`).
        sources: where the data came from, one entry per file or folder.
    """

    emg: np.ndarray
    labels: np.ndarray
    repetitions: np.ndarray
    segments: np.ndarray
    sample_rate: float
    gestures: tuple[str, ...]
    sources: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        emg = np.asarray(self.emg)
        if emg.ndim != 2:
            raise DataError(f"EMG must be a 2-D array (frames x channels), got shape {emg.shape}")
        n = emg.shape[0]
        # the names reach the generated C: one rule, no duplicates (importers check first, naming the line)
        check_names(self.gestures, f"recording {self.sources[0]}" if self.sources else "recording")
        for name in ("labels", "repetitions", "segments"):
            arr = np.asarray(getattr(self, name))
            if arr.shape != (n,):
                raise DataError(f"{name} must have one entry per frame ({n}), got shape {arr.shape}")
        if n and (self.labels.min() < 0 or self.labels.max() >= len(self.gestures)):
            raise DataError("a label does not index the gesture list")
        if not np.all(np.isfinite(emg)):
            raise DataError("EMG contains NaN or infinite values")
        if not (self.sample_rate > 0 and np.isfinite(self.sample_rate)):
            raise DataError(f"sample rate must be positive, got {self.sample_rate}")
        if n and np.any(np.diff(self.segments) < 0):
            raise DataError("segments must be contiguous and non-decreasing")

    # -- shape ----------------------------------------------------------
    @property
    def n_frames(self) -> int:
        return int(self.emg.shape[0])

    @property
    def n_channels(self) -> int:
        return int(self.emg.shape[1])

    def segment_bounds(self) -> list[tuple[int, int]]:
        """(start, stop) frame indices of each segment, in order."""
        if self.n_frames == 0:
            return []
        change = np.flatnonzero(np.diff(self.segments)) + 1
        starts = np.concatenate(([0], change))
        stops = np.concatenate((change, [self.n_frames]))
        return list(zip(starts.tolist(), stops.tolist()))

    def counts(self) -> dict[str, int]:
        """Frames per gesture."""
        bins = np.bincount(self.labels, minlength=len(self.gestures))
        return {g: int(c) for g, c in zip(self.gestures, bins)}

    def subset(self, mask: np.ndarray) -> "Recording":
        """The frames where ``mask`` is true (segments keep their ids)."""
        mask = np.asarray(mask, dtype=bool)
        return Recording(
            emg=self.emg[mask],
            labels=self.labels[mask],
            repetitions=self.repetitions[mask],
            segments=self.segments[mask],
            sample_rate=self.sample_rate,
            gestures=self.gestures,
            sources=self.sources,
        )

    # -- checks ---------------------------------------------------------
    def require_channels(self, channels: int, where: str = "") -> None:
        if self.n_channels != channels:
            at = where or _named(self)
            raise DataError(f"{at}: {self.n_channels} EMG channel(s), expected {channels}")

    def require_int8_range(self, where: str = "") -> None:
        if self.n_frames and (self.emg.min() < INT8_MIN or self.emg.max() > INT8_MAX):
            at = f" in {where}" if where else ""
            raise DataError(
                f"EMG values{at} lie outside the int8 range -128..127 "
                f"(min {int(self.emg.min())}, max {int(self.emg.max())}); "
                "myogen expects raw Myo samples"
            )


def concatenate(recordings: list[Recording]) -> Recording:
    """Join recordings (e.g. several sessions of one person).

    Gesture lists are merged by name, in order of first appearance; segment
    ids are renumbered so segments of different inputs never merge.
    Repetition indices are kept: repetition r of every input forms CV block r.
    """
    if not recordings:
        raise DataError("no recordings to combine")
    rates = {r.sample_rate for r in recordings}
    if len(rates) != 1:
        listed = "; ".join(f"{_named(r)} at {r.sample_rate:g} Hz" for r in recordings)
        raise DataError(f"sources recorded at different sample rates cannot be combined: {listed}")
    channels = {r.n_channels for r in recordings}
    if len(channels) != 1:
        listed = "; ".join(f"{_named(r)} with {r.n_channels} channel(s)" for r in recordings)
        raise DataError(f"sources with different channel counts cannot be combined: {listed}")
    total = sum(r.n_frames for r in recordings)
    if total > MAX_FRAMES:
        raise DataError(
            f"the sources hold {total} frames together, more than the {MAX_FRAMES} myogen reads "
            f"({', '.join(_named(r) for r in recordings)})"
        )
    gestures: list[str] = []
    for rec in recordings:
        for g in rec.gestures:
            if g not in gestures:
                gestures.append(g)
    emg, labels, reps, segs, sources = [], [], [], [], []
    next_segment = 0
    for rec in recordings:
        remap = np.array([gestures.index(g) for g in rec.gestures], dtype=np.int64)
        emg.append(rec.emg)
        labels.append(remap[rec.labels] if rec.n_frames else rec.labels)
        reps.append(rec.repetitions)
        if rec.n_frames:
            _, dense = np.unique(rec.segments, return_inverse=True)
            segs.append(dense.astype(np.int64) + next_segment)
            next_segment += int(dense.max()) + 1
        else:
            segs.append(rec.segments)
        sources.extend(rec.sources)
    return Recording(
        emg=np.concatenate(emg).astype(np.int16, copy=False),
        labels=np.concatenate(labels).astype(np.int64, copy=False),
        repetitions=np.concatenate(reps).astype(np.int64, copy=False),
        segments=np.concatenate(segs).astype(np.int64, copy=False),
        sample_rate=rates.pop(),
        gestures=tuple(gestures),
        sources=tuple(sources),
    )


def select_gestures(rec: Recording, names: tuple[str, ...], option: str = "--gestures") -> Recording:
    """Keep only the named gestures (canonical names), in the order given.

    Raises if a name is not in the recording or has no frames.
    """
    missing = [g for g in names if g not in rec.gestures]
    if missing:
        raise DataError(
            f"{option}: gesture(s) {', '.join(missing)} not in the data "
            f"(it has: {', '.join(rec.gestures)})"
        )
    old_to_new = np.full(len(rec.gestures), -1, dtype=np.int64)
    for new, g in enumerate(names):
        old_to_new[rec.gestures.index(g)] = new
    new_labels = old_to_new[rec.labels]
    keep = new_labels >= 0
    out = Recording(
        emg=rec.emg[keep],
        labels=new_labels[keep],
        repetitions=rec.repetitions[keep],
        segments=rec.segments[keep],
        sample_rate=rec.sample_rate,
        gestures=tuple(names),
        sources=rec.sources,
    )
    empty = [g for g, c in out.counts().items() if c == 0]
    if empty:
        raise DataError(f"{option}: gesture(s) {', '.join(empty)} have no samples in the data")
    return out


def settle_mask(rec: Recording, seconds: float) -> np.ndarray:
    """Frames to keep after dropping ``seconds`` after every label change.

    The 1 Hz envelope lags the muscle by a few hundred milliseconds, so the
    frames right after a label change (and right after a segment starts, when
    the filter is still charging) carry the previous gesture's envelope.
    """
    if seconds < 0 or not np.isfinite(seconds):
        raise ParameterError(f"--settle must be a non-negative number of seconds, got {seconds}")
    n = rec.n_frames
    keep = np.ones(n, dtype=bool)
    width = int(round(seconds * rec.sample_rate))
    if width == 0 or n == 0:
        return keep
    boundary = np.zeros(n, dtype=bool)
    boundary[0] = True
    boundary[1:] = (np.diff(rec.labels) != 0) | (np.diff(rec.segments) != 0)
    # distance (in frames) since the most recent boundary
    idx = np.arange(n)
    last = np.maximum.accumulate(np.where(boundary, idx, 0))
    keep = (idx - last) >= width
    return keep


def check_repetitions(rec: Recording, minimum: int = 2) -> None:
    """Every gesture was recorded in at least ``minimum`` repetitions (any numbers, gaps allowed).

    A data-quality check, not a training requirement: cross-validation skips
    the folds it cannot score (:func:`myogen.pipeline.plan_folds`) and
    ``train --no-cv`` works on one repetition.
    """
    for gi, g in enumerate(rec.gestures):
        reps = np.unique(rec.repetitions[rec.labels == gi])
        if len(reps) < minimum:
            found = f" ({', '.join(str(r) for r in reps.tolist())})" if len(reps) else ""
            raise DataError(
                f"gesture {g!r} was recorded in {len(reps)} repetition(s){found}; "
                f"leave-one-repetition-out cross-validation needs at least {minimum}"
            )
