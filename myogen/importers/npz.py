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
from ..limits import MAX_FRAMES
from ..recording import INT8_MAX, INT8_MIN, Recording, check_sample_rate
from . import is_selected
from ._files import make_recording

FORMAT_VERSION = 1
_KEYS = ("emg", "labels", "repetitions", "segments", "sample_rate", "gestures")
I16, I32 = np.iinfo(np.int16), np.iinfo(np.int32)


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


_MAX_CHANNELS = 256  # far beyond any armband; bounds what the header may ask for
_MAX_NAMES = 10_000  # gesture and source entries


def _headers(path: Path) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """Shape and dtype of every array in the archive, read from the .npy headers alone."""
    out = {}
    with zipfile.ZipFile(path) as zf:
        for info in zf.infolist():
            if not info.filename.endswith(".npy"):
                continue
            with zf.open(info) as fh:
                version = np.lib.format.read_magic(fh)
                if version == (1, 0):
                    shape, _, dtype = np.lib.format.read_array_header_1_0(fh)
                elif version == (2, 0):
                    shape, _, dtype = np.lib.format.read_array_header_2_0(fh)
                else:
                    raise ValueError(f"unsupported .npy version {version}")
            out[info.filename[: -len(".npy")]] = (tuple(shape), dtype)
    return out


def _check_sizes(path: Path, headers: dict, channels: int | None) -> None:
    """Refuse, before anything is decompressed, arrays larger than a recording can be."""
    shape, _ = headers["emg"]
    if len(shape) != 2:
        raise DataError(f"{path}: emg must be a 2-D array (frames x channels), got shape {shape}")
    n, c = shape
    if n > MAX_FRAMES:
        raise DataError(f"{path}: {n} frames, more than the {MAX_FRAMES} myogen reads from one recording")
    if channels is not None and c != channels:
        raise DataError(f"{path}: {c} EMG channel(s), expected {channels}")
    if c > _MAX_CHANNELS:
        raise DataError(f"{path}: {c} EMG channels is not a recording (at most {_MAX_CHANNELS})")
    for key in ("labels", "repetitions", "segments"):
        if headers[key][0] != (n,):
            raise DataError(f"{path}: {key} must have one entry per frame ({n}), got shape {headers[key][0]}")
    for key in ("gestures", "sources"):
        if key in headers:
            shape, dtype = headers[key]
            if int(np.prod(shape)) > _MAX_NAMES or dtype.itemsize > 4 * 4096:
                raise DataError(f"{path}: {key} is not a list of names (shape {shape}, {dtype})")
    if headers["sample_rate"][0] != ():
        raise DataError(f"{path}: sample_rate must be a number")


def load(
    path: Path,
    class_names: tuple[str, ...] | None = None,
    *,
    select: tuple[str, ...] | None = None,
    channels: int | None = None,
) -> Recording:
    """Read a file written by :func:`save_npz`. ``class_names`` is ignored.

    Array sizes are checked from the headers before anything is read; with
    ``select``, only the frames of those gestures are kept (the names of
    the others are not validated).
    """
    path = Path(path)
    try:
        headers = _headers(path)
        missing = [k for k in _KEYS if k not in headers]
        if missing:
            raise DataError(f"{path}: not a myogen recording (missing {', '.join(missing)})")
        _check_sizes(path, headers, channels)
        with np.load(path, allow_pickle=False) as data:
            version = data["format_version"] if "format_version" in data.files else np.array(FORMAT_VERSION)
            if version.shape != () or not np.issubdtype(version.dtype, np.integer):
                raise DataError(f"{path}: format_version must be an integer")
            if int(version) > FORMAT_VERSION:
                raise DataError(
                    f"{path}: recording format version {int(version)} is newer than this myogen reads "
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
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError, RuntimeError) as exc:
        raise DataError(f"{path}: cannot read as a myogen .npz recording ({exc})") from exc
    for name, arr in (("emg", emg), ("labels", labels), ("repetitions", repetitions), ("segments", segments)):
        if not np.issubdtype(arr.dtype, np.integer):
            raise DataError(f"{path}: {name} must be integers, found {arr.dtype}")
    if gestures.ndim != 1 or gestures.dtype.kind != "U" or sources.dtype.kind not in "U":
        raise DataError(f"{path}: gestures and sources must be 1-D string arrays")
    if not np.issubdtype(sample_rate.dtype, np.number) or np.iscomplexobj(sample_rate):
        raise DataError(f"{path}: sample_rate must be a number")
    rate = check_sample_rate(sample_rate.item(), str(path))
    if emg.size and (emg.min() < I16.min or emg.max() > I16.max):
        bad = emg.min() if emg.min() < I16.min else emg.max()
        raise DataError(f"{path}: EMG value {int(bad)} does not fit int16 (raw Myo samples are -128..127)")
    names = [str(g) for g in gestures.tolist()]
    if labels.size and (labels.min() < 0 or labels.max() >= len(names)):
        bad = labels.min() if labels.min() < 0 else labels.max()
        raise DataError(f"{path}: label {int(bad)} does not index the {len(names)} gesture name(s)")
    for name, arr in (("repetitions", repetitions), ("segments", segments)):
        if arr.size and (arr.min() < 0 or arr.max() > I32.max):
            bad = arr.min() if arr.min() < 0 else arr.max()
            raise DataError(f"{path}: {name} must be integers from 0 to {I32.max}, found {int(bad)}")
    labels = labels.astype(np.int64)
    if select is not None:  # only the selected gestures' frames and names are kept, and checked
        wanted = [i for i, g in enumerate(names) if is_selected(g, select)]
        remap = np.full(len(names), -1, dtype=np.int64)
        remap[wanted] = np.arange(len(wanted))
        new = remap[labels]
        keep = new >= 0
        emg, labels, repetitions, segments = emg[keep], new[keep], repetitions[keep], segments[keep]
        names = [names[i] for i in wanted]
    where = f"{path}: gestures"
    names = check_names((canonical_name(g, where) for g in names), where)
    return make_recording(
        path,
        emg=emg.astype(np.int16),
        labels=labels,
        repetitions=repetitions.astype(np.int64),
        segments=segments.astype(np.int64),
        sample_rate=rate,
        gestures=names,
        sources=tuple(str(s) for s in sources.reshape(-1).tolist()),
    )
