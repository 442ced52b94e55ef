"""Property tests of every importer on random and plausible-but-wrong input.

Whatever the bytes, an importer either returns a valid Recording or raises
DataError (the documented error type) naming the file; it never crashes
with another exception. The block-wise text reader gives the same result
whatever the block size.
"""

from __future__ import annotations

import io
import json
import tempfile
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import myogen.importers._text as text
from myogen.errors import DataError
from myogen.importers import MyogenWarning, load
from myogen.recording import Recording

SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# -- strategies ------------------------------------------------------------------
_INT_CELL = st.one_of(
    st.integers(-128, 127).map(str),
    st.integers(-(10**25), 10**25).map(str),
    st.sampled_from(["", " ", "nan", "NaN", "inf", "-inf", "1e9", "1.5", "+4", "--1", "0x10", "١٢", "\x00", "7 8"]),
)
_LABEL_CELL = st.one_of(
    st.sampled_from(["rest", "fist", "hand_close", "Neutral", "0", "1", "7", "", " ", "-", "é", "a b", "*/"]),
    st.text(max_size=8),
)


@st.composite
def csv_texts(draw) -> bytes:
    channels = draw(st.sampled_from([8, 8, 8, 7, 1]))
    head = []
    if draw(st.booleans()):
        head.append(draw(st.sampled_from(["# sample_rate: 200", "# sample_rate: 0", "# sample_rate: nan",
                                          "# sample_rate = 1e9", "# sample rate: 100 Hz", "# hello"])))
    if draw(st.integers(0, 9)):
        head.append(",".join([f"c{i}" for i in range(channels)] + ["label", "repetition"]))
    rows = []
    for _ in range(draw(st.integers(0, 30))):
        kind = draw(st.integers(0, 9))
        if kind < 7:
            cells = [draw(st.integers(-128, 127)) for _ in range(channels)]
            rows.append(",".join(map(str, cells)) + f",{draw(_LABEL_CELL)},{draw(st.integers(0, 3))}")
        elif kind < 9:
            n = draw(st.integers(0, channels + 3))
            rows.append(",".join(draw(st.one_of(_INT_CELL, _LABEL_CELL)) for _ in range(n)))
        else:
            rows.append("")
    return _encode(draw, head + rows)


def _encode(draw, lines: list[str]) -> bytes:
    end = draw(st.sampled_from(["\n", "\r\n"]))
    body = end.join(lines) + (end if draw(st.booleans()) else "")
    raw = body.encode("utf-8", errors="surrogatepass")
    if draw(st.booleans()):
        raw = b"\xef\xbb\xbf" + raw
    return raw


@st.composite
def int_line_texts(draw, fields: int, label: int | None = None) -> bytes:
    """Lines of ``fields`` integers (myo-readings: 9, the last a label; LibEMG: 8), some wrong."""
    rows = []
    for _ in range(draw(st.integers(0, 30))):
        kind = draw(st.integers(0, 9))
        if kind < 7:
            cells = [str(draw(st.integers(-128, 127))) for _ in range(fields)]
            if label is not None:
                cells[-1] = str(draw(st.sampled_from([0, label, label, 3])))
            rows.append(",".join(cells))
        elif kind < 9:
            rows.append(",".join(draw(_INT_CELL) for _ in range(draw(st.integers(0, fields + 2)))))
        else:
            rows.append(" ")
    return _encode(draw, rows)


def _check(path: Path, fmt: str, **kw) -> Recording | None:
    """Load; only DataError may come out, and what loads is a valid recording."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MyogenWarning)
        try:
            rec = load(path, fmt=fmt, **kw)
        except DataError as exc:
            assert path.name in str(exc) or str(path) in str(exc), exc
            return None
    assert isinstance(rec, Recording)
    assert rec.emg.dtype == np.int16 and rec.emg.ndim == 2
    n = rec.n_frames
    assert rec.labels.shape == rec.repetitions.shape == rec.segments.shape == (n,)
    if n:
        assert 0 <= rec.labels.min() and rec.labels.max() < len(rec.gestures)
        assert rec.repetitions.min() >= 0
    assert np.isfinite(rec.sample_rate) and rec.sample_rate > 0
    return rec


# -- every importer on random bytes --------------------------------------------------
@SETTINGS
@given(data=st.binary(max_size=600))
def test_csv_random_bytes(data: bytes) -> None:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "r.csv"
        path.write_bytes(data)
        _check(path, "csv")


@SETTINGS
@given(data=st.binary(max_size=600), name=st.sampled_from(["0.txt", "1.txt", "7.txt"]))
def test_myo_readings_random_bytes(data: bytes, name: str) -> None:
    with tempfile.TemporaryDirectory() as d:
        (Path(d) / name).write_bytes(data)
        _check(Path(d), "myo-readings")


@SETTINGS
@given(data=st.binary(max_size=600), meta=st.one_of(st.none(), st.binary(max_size=100)))
def test_libemg_random_bytes(data: bytes, meta: bytes | None) -> None:
    with tempfile.TemporaryDirectory() as d:
        (Path(d) / "R_0_C_0.csv").write_bytes(data)
        if meta is not None:
            (Path(d) / "metadata.json").write_bytes(meta)
        _check(Path(d), "libemg", class_names=("rest",))


@SETTINGS
@given(files=st.lists(st.binary(max_size=300), min_size=1, max_size=3))
def test_cote_allard_random_bytes(files: list[bytes]) -> None:
    with tempfile.TemporaryDirectory() as d:
        for i, data in enumerate(files):
            (Path(d) / f"classe_{i * 5}.dat").write_bytes(data)
        _check(Path(d), "cote-allard")


@SETTINGS
@given(data=st.binary(max_size=600))
def test_npz_random_bytes(data: bytes) -> None:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "r.npz"
        path.write_bytes(data)
        _check(path, "npz")


# -- plausible but wrong content ----------------------------------------------------------
@SETTINGS
@given(data=csv_texts(), numbered=st.booleans())
def test_csv_plausible_content(data: bytes, numbered: bool) -> None:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "r.csv"
        path.write_bytes(data)
        names = ("rest", "fist") if numbered else None
        _check(path, "csv", class_names=names)
        _check(path, "csv", class_names=names, select=("rest",), channels=8)


@SETTINGS
@given(files=st.dictionaries(st.integers(0, 9), st.data(), min_size=1, max_size=3))
def test_myo_readings_plausible_content(files) -> None:
    with tempfile.TemporaryDirectory() as d:
        for label, draw in files.items():
            (Path(d) / f"{label}.txt").write_bytes(draw.draw(int_line_texts(9, label=min(label, 7))))
        _check(Path(d), "myo-readings")
        _check(Path(d), "myo-readings", select=("rest", "flexion"))


_META = st.one_of(
    st.just({"R_0_C_0.csv": {"class_name": "rest"}, "R_0_C_1.csv": {"class_name": "fist"}}),
    st.dictionaries(st.sampled_from(["R_0_C_0.csv", "x/R_0_C_1.csv", "other"]),
                    st.one_of(st.dictionaries(st.just("class_name"), st.one_of(st.text(max_size=6), st.integers(),
                                                                          st.none(), st.lists(st.integers()))),
                              st.integers(), st.text(max_size=4)), max_size=3),
    st.lists(st.integers(), max_size=2),
)


@SETTINGS
@given(a=int_line_texts(8), b=int_line_texts(8), meta=st.one_of(st.none(), _META),
       names=st.sampled_from([None, ("rest",), ("rest", "fist")]))
def test_libemg_plausible_content(a: bytes, b: bytes, meta, names) -> None:
    with tempfile.TemporaryDirectory() as d:
        (Path(d) / "R_0_C_0.csv").write_bytes(a)
        (Path(d) / "R_0_C_1.csv").write_bytes(b)
        if meta is not None:
            (Path(d) / "metadata.json").write_text(json.dumps(meta))
        _check(Path(d), "libemg", class_names=names)
        _check(Path(d), "libemg", class_names=names, select=("fist",))


@SETTINGS
@given(frames=st.lists(st.lists(st.integers(-(2**15), 2**15 - 1), min_size=8, max_size=8), max_size=20),
       extra=st.integers(0, 15))
def test_cote_allard_plausible_content(frames, extra: int) -> None:
    with tempfile.TemporaryDirectory() as d:
        raw = np.array(frames, dtype="<i2").reshape(-1, 8).tobytes() + b"\x01" * extra
        (Path(d) / "classe_0.dat").write_bytes(raw)
        rec = _check(Path(d), "cote-allard")
        arr = np.array(frames, dtype=np.int64).reshape(-1, 8)
        valid = extra == 0 and len(frames) and arr.min() >= -128 and arr.max() <= 127
        assert (rec is not None) == bool(valid)


_DTYPES = st.one_of(st.sampled_from([np.int8, np.int16, np.int32, np.int64]),
                    st.sampled_from([np.uint64, np.float64, np.bool_, "U3", "S3"]))


def _rarely(draw, one_in: int) -> bool:
    """True about once in ``one_in`` draws (plain integer draws favour 0, the boundary)."""
    return draw(st.sampled_from([False] * (one_in - 1) + [True]))


@st.composite
def npz_files(draw) -> bytes:
    n = draw(st.integers(0, 6))
    keys = {"emg": (n, draw(st.sampled_from([8, 8, 7, 0]))), "labels": (n,), "repetitions": (n,), "segments": (n,),
            "sample_rate": (), "gestures": (draw(st.sampled_from([2, 3, 1, 0])),), "sources": (1,), "format_version": ()}
    arrays = {}
    for key, shape in keys.items():
        if _rarely(draw, 30):
            continue  # a key missing
        if _rarely(draw, 30):
            shape = tuple(draw(st.lists(st.integers(0, 4), max_size=3)))  # a wrong shape
        if key in ("gestures", "sources"):
            dtype = draw(st.sampled_from(["U8", "U8", np.int8, "S4"]))
            values = draw(st.lists(st.sampled_from(["rest", "fist", "", "x*/", "rest"]),
                                   min_size=int(np.prod(shape)), max_size=int(np.prod(shape))))
            if dtype == np.int8:
                values = list(range(len(values)))
            arrays[key] = np.array(values, dtype=object).reshape(shape).astype(dtype)
        elif key == "sample_rate":
            value = draw(st.sampled_from([200.0, 200.0, 200.0, 0.0, -1.0, np.nan, np.inf, 1e12, 100, 200, -5, "200", 1j]))
            arrays[key] = np.full(shape, value)
        else:
            dtype = draw(_DTYPES) if _rarely(draw, 4) else np.int16
            count = int(np.prod(shape))
            small = not _rarely(draw, 4)  # mostly plausible values: labels that index the names
            cell = st.integers(0, 1) if small else st.integers(-300, 300)
            values = draw(st.lists(cell, min_size=count, max_size=count))
            arrays[key] = np.array(values).reshape(shape).astype(dtype)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    raw = buf.getvalue()
    if _rarely(draw, 6):
        raw = raw[: draw(st.integers(0, len(raw)))]  # truncated
    return raw


@SETTINGS
@given(data=npz_files(), select=st.sampled_from([None, ("rest",)]))
def test_npz_plausible_content(data: bytes, select) -> None:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "r.npz"
        path.write_bytes(data)
        _check(path, "npz", select=select)


@SETTINGS
@given(junk=st.binary(min_size=1, max_size=200), member=st.sampled_from(["emg.npy", "labels.npy", "gestures.npy"]))
def test_npz_with_a_garbage_member(junk: bytes, member: str) -> None:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "r.npz"
        np.savez(path, emg=np.zeros((2, 8), np.int8), labels=np.zeros(2, np.int8), repetitions=np.zeros(2, np.int8),
                 segments=np.zeros(2, np.int8), sample_rate=np.array(200.0), gestures=np.array(["rest"]))
        with zipfile.ZipFile(path) as zf:
            members = {n: zf.read(n) for n in zf.namelist()}
        members[member] = junk if junk[:1] != b"\x93" else members[member][:10] + junk
        with zipfile.ZipFile(path, "w") as zf:
            for n, b in members.items():
                zf.writestr(n, b)
        _check(path, "npz")


# -- the block-wise reader does not depend on where blocks end --------------------------------
def _outcome(path: Path):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", MyogenWarning)
        try:
            rec = load(path, fmt="csv", class_names=("rest", "fist"))
        except DataError as exc:
            return ("error", str(exc))
    return ("ok", rec.emg.tobytes(), rec.labels.tolist(), rec.repetitions.tolist(), rec.gestures,
            [str(w.message) for w in caught])


@SETTINGS
@given(data=csv_texts(), block=st.integers(1, 200))
def test_block_size_does_not_change_the_outcome(data: bytes, block: int) -> None:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "r.csv"
        path.write_bytes(data)
        whole = _outcome(path)
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(text, "BLOCK_BYTES", block)
            assert _outcome(path) == whole
