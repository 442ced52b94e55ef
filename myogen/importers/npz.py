"""myogen's own compressed recording format (``numpy.savez_compressed``).

Arrays: ``emg`` (n, channels) int8 (int16 if a value leaves the int8 range),
``labels``, ``repetitions``, ``segments`` (n,) integers, ``sample_rate``
(scalar float), ``gestures`` and ``sources`` (1-D unicode string arrays),
``format_version`` (scalar int). No pickled objects.
"""

from __future__ import annotations

import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..gestures import canonical_name, check_names
from ..recording import INT8_MAX, INT8_MIN, Recording

FORMAT_VERSION = 1
_KEYS = ("emg", "labels", "repetitions", "segments", "sample_rate", "gestures")


def _small_int(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a)
    if a.size == 0:
        return a.astype(np.int32)
    lo, hi = int(a.min()), int(a.max())
    for dtype in (np.int8, np.int16, np.int32):
        info = np.iinfo(dtype)
        if info.min <= lo and hi <= info.max:
            return a.astype(dtype)
    return a.astype(np.int64)


def save_npz(rec: Recording, path: str | Path) -> Path:
    """Write ``rec`` to ``path`` atomically (temp file beside it, then rename)."""
    path = Path(path)
    emg = np.asarray(rec.emg)
    in_int8 = emg.size == 0 or (emg.min() >= INT8_MIN and emg.max() <= INT8_MAX)
    arrays = {
        "format_version": np.array(FORMAT_VERSION, dtype=np.int32),
        "emg": emg.astype(np.int8 if in_int8 else np.int16),
        "labels": _small_int(rec.labels),
        "repetitions": _small_int(rec.repetitions),
        "segments": _small_int(rec.segments),
        "sample_rate": np.array(float(rec.sample_rate)),
        "gestures": np.array(list(rec.gestures), dtype=str),
        "sources": np.array(list(rec.sources), dtype=str),
    }
    directory = path.parent if str(path.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez_compressed(fh, **arrays)
            fh.flush()
            os.fsync(fh.fileno())
        # mkstemp makes the file 0600; give it the mode an ordinary file would get
        mode = path.stat().st_mode & 0o777 if path.exists() else 0o644
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path


def load(path: Path, class_names: tuple[str, ...] | None = None) -> Recording:
    """Read a file written by :func:`save_npz`. ``class_names`` is ignored."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            missing = [k for k in _KEYS if k not in data.files]
            if missing:
                raise DataError(f"{path}: not a myogen recording (missing {', '.join(missing)})")
            version = int(data["format_version"]) if "format_version" in data.files else FORMAT_VERSION
            if version > FORMAT_VERSION:
                raise DataError(
                    f"{path}: recording format version {version} is newer than this myogen reads "
                    f"({FORMAT_VERSION}); upgrade myogen"
                )
            emg = data["emg"]
            labels = data["labels"]
            repetitions = data["repetitions"]
            segments = data["segments"]
            sample_rate = data["sample_rate"]
            gestures = data["gestures"]
            sources = data["sources"] if "sources" in data.files else np.array([], dtype=str)
    except DataError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise DataError(f"{path}: cannot read as a myogen .npz recording ({exc})") from exc
    for name, arr in (("emg", emg), ("labels", labels), ("repetitions", repetitions), ("segments", segments)):
        if not np.issubdtype(arr.dtype, np.integer):
            raise DataError(f"{path}: {name} must be integers, found {arr.dtype}")
    if gestures.ndim != 1 or gestures.dtype.kind != "U" or sources.dtype.kind not in "U":
        raise DataError(f"{path}: gestures and sources must be 1-D string arrays")
    if sample_rate.shape != () or not np.issubdtype(sample_rate.dtype, np.number):
        raise DataError(f"{path}: sample_rate must be a number")
    where = f"{path}: gestures"
    names = check_names((canonical_name(str(g), where) for g in gestures.tolist()), where)
    return Recording(
        emg=emg.astype(np.int16),
        labels=labels.astype(np.int64),
        repetitions=repetitions.astype(np.int64),
        segments=segments.astype(np.int64),
        sample_rate=float(sample_rate),
        gestures=names,
        sources=tuple(str(s) for s in sources.reshape(-1).tolist()),
    )
