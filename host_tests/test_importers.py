"""Recording importers: real data from ../shared/datasets and generated bad files."""

from __future__ import annotations

import json
import shutil
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from myogen.errors import DataError, MyogenError, ParameterError
from myogen.importers import (
    FORMATS,
    MyogenWarning,
    demo_path,
    detect_format,
    load_sources,
    save_npz,
)
from myogen.importers import myo_readings
from myogen.recording import Recording, check_repetitions

MYO_GESTURES = (
    "rest", "flexion", "extension", "radial_deviation",
    "ulnar_deviation", "pronation", "supination", "fist",
)
COTE_GESTURES = ("rest", "radial_deviation", "flexion", "ulnar_deviation", "extension", "fist", "hand_open")


# -- helpers -----------------------------------------------------------------
def _sub(root: Path, *parts: str) -> Path:
    path = root.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"{path} not present in the shared datasets")
    return path


@pytest.fixture(scope="module")
def myo_root(shared_datasets: Path) -> Path:
    return _sub(shared_datasets, "myo-readings-subset", "_readings_right_hand")


@pytest.fixture(scope="module")
def cote_root(shared_datasets: Path) -> Path:
    return _sub(shared_datasets, "cote-allard-myoarmband")


@pytest.fixture(scope="module")
def libemg_root(shared_datasets: Path) -> Path:
    return _sub(shared_datasets, "libemg-one-subject")


def _data_lines(path: Path) -> list[str]:
    return [line for line in path.read_text().splitlines() if line.strip()]


def _reps_of(rec: Recording, gesture: str, segment: int | None = None) -> np.ndarray:
    mask = rec.labels == rec.gestures.index(gesture)
    if segment is not None:
        mask &= rec.segments == segment
    return np.unique(rec.repetitions[mask])


def _write_myo_file(path: Path, label: int, n: int = 1000, run: int = 100, bad: dict[int, str] | None = None) -> None:
    """A synthetic myo-readings file: rest/gesture runs of ``run`` lines."""
    rng = np.random.default_rng(label)
    lines = []
    for i in range(n):
        lab = 0 if label == 0 or (i // run) % 2 == 0 else label
        vals = rng.integers(-128, 128, 8)
        lines.append(",".join(str(v) for v in vals) + f",{lab}")
    for lineno, text in (bad or {}).items():
        lines[lineno - 1] = text
    path.write_text("\n".join(lines) + "\n")


def _myo_session(tmp_path: Path, labels=(0, 1, 7), **kw) -> Path:
    folder = tmp_path / "session"
    folder.mkdir()
    for label in labels:
        _write_myo_file(folder / f"{label}.txt", label, **kw)
    return folder


def _write_csv(path: Path, rows: list[str], header: str = "c0,c1,c2,c3,c4,c5,c6,c7,label,repetition",
               comment: str | None = None) -> Path:
    text = ([comment] if comment else []) + [header] + rows
    path.write_text("\n".join(text) + "\n")
    return path


def _row(vals, label, rep) -> str:
    return ",".join(str(v) for v in vals) + f",{label},{rep}"


# -- myo-readings, real data -------------------------------------------------------
def test_myo_readings_session(myo_root: Path) -> None:
    folder = myo_root / "12345-1"
    rec = load_sources([folder])
    assert detect_format(folder) == "myo-readings"
    files = [folder / f"{i}.txt" for i in range(8)]
    lengths = [len(_data_lines(f)) for f in files]
    assert rec.n_frames == sum(lengths)
    assert rec.n_channels == 8 and rec.sample_rate == 200.0
    assert rec.gestures == MYO_GESTURES
    # one segment per file, in file order, with the file's lengths
    assert [b - a for a, b in rec.segment_bounds()] == lengths
    # the first file's samples are exactly the text
    first = np.array([[int(v) for v in line.split(",")] for line in _data_lines(files[1])])
    a, b = rec.segment_bounds()[1]
    np.testing.assert_array_equal(rec.emg[a:b], first[:, :8])
    np.testing.assert_array_equal(np.array(rec.gestures)[rec.labels[a:b]],
                                  np.array(MYO_GESTURES)[first[:, 8]])
    for g in MYO_GESTURES:
        np.testing.assert_array_equal(_reps_of(rec, g), np.arange(6))
    assert rec.emg.min() >= -128 and rec.emg.max() <= 127


def test_myo_readings_repetitions_follow_runs(myo_root: Path) -> None:
    rec = load_sources([myo_root / "12345-1"])
    a, b = rec.segment_bounds()[1]  # 1.txt: rest, flexion, rest, flexion, ...
    labels, reps = rec.labels[a:b], rec.repetitions[a:b]
    change = np.flatnonzero(np.diff(labels)) + 1
    runs = np.split(np.arange(b - a), change)
    assert len(runs) == 12
    for k, run in enumerate(runs):
        # run 2j is the rest before gesture run j, run 2j+1 is gesture run j
        assert set(reps[run].tolist()) == {k // 2}
    # 0.txt: 6 equal contiguous blocks
    a0, b0 = rec.segment_bounds()[0]
    sizes = np.bincount(rec.repetitions[a0:b0])
    assert len(sizes) == 6 and sizes.max() - sizes.min() <= 1
    assert np.all(np.diff(rec.repetitions[a0:b0]) >= 0)


def test_myo_readings_trailing_rest_joins_last_repetition(tmp_path: Path) -> None:
    folder = tmp_path / "s"
    folder.mkdir()
    # rest, fist, rest, fist, rest(trailing)
    labels = [0] * 3 + [7] * 3 + [0] * 3 + [7] * 3 + [0] * 2
    (folder / "7.txt").write_text("\n".join(f"1,2,3,4,5,6,7,8,{lab}" for lab in labels))
    (folder / "0.txt").write_text("\n".join("0,0,0,0,0,0,0,0,0" for _ in range(10)))
    rec = load_sources([folder])
    assert rec.gestures == ("rest", "fist")
    a, b = rec.segment_bounds()[1]
    assert rec.repetitions[a:b].tolist() == [0] * 6 + [1] * 8
    a0, b0 = rec.segment_bounds()[0]
    assert rec.repetitions[a0:b0].tolist() == [0] * 5 + [1] * 5


def test_all_myo_sessions_fast_and_repetition_counts(myo_root: Path) -> None:
    sessions = sorted(p for p in myo_root.iterdir() if p.is_dir())
    assert len(sessions) == 12
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MyogenWarning)
        recs = [load_sources([s]) for s in sessions]
    elapsed = time.perf_counter() - start
    assert elapsed < 10.0, f"loading 12 sessions took {elapsed:.1f} s"
    special = {("45612-3", "supination"): 5, ("19999-2", "extension"): 7}
    for session, rec in zip(sessions, recs):
        assert rec.gestures == MYO_GESTURES
        for seg, g in enumerate(MYO_GESTURES[1:], start=1):
            expected = special.get((session.name, g), 6)
            assert len(_reps_of(rec, g, segment=seg)) == expected, (session.name, g)


def test_myo_readings_malformed_line_warns(myo_root: Path) -> None:
    folder = myo_root / "19999-2"
    with pytest.warns(MyogenWarning, match=r"2\.txt: skipped 1 malformed line.*line 12322") as record:
        rec = load_sources([folder])
    assert len([w for w in record if issubclass(w.category, MyogenWarning)]) == 1
    lengths = [len(_data_lines(folder / f"{i}.txt")) for i in range(8)]
    seg_sizes = [b - a for a, b in rec.segment_bounds()]
    assert seg_sizes[2] == lengths[2] - 1
    assert seg_sizes[:2] + seg_sizes[3:] == lengths[:2] + lengths[3:]


def test_combine_two_sessions(myo_root: Path) -> None:
    a = load_sources([myo_root / "12345-1"])
    b = load_sources([myo_root / "12345-2"])
    both = load_sources([myo_root / "12345-1", myo_root / "12345-2"])
    assert both.n_frames == a.n_frames + b.n_frames
    assert len(both.segment_bounds()) == 16
    assert both.gestures == MYO_GESTURES
    assert both.sources == (str(myo_root / "12345-1"), str(myo_root / "12345-2"))
    np.testing.assert_array_equal(both.emg[a.n_frames:], b.emg)
    for g in MYO_GESTURES:
        np.testing.assert_array_equal(_reps_of(both, g), np.arange(6))


# -- Côté-Allard, real data ---------------------------------------------------------
@pytest.mark.parametrize("session", [
    ("EvaluationDataset", "Male0", "training0"),
    ("EvaluationDataset", "Female1", "Test1"),
    ("PreTrainingDataset", "Male7", "training0"),
])
def test_cote_allard_session(cote_root: Path, session: tuple[str, ...]) -> None:
    folder = _sub(cote_root, *session)
    assert detect_format(folder) == "cote-allard"
    rec = load_sources([folder])
    files = sorted(folder.glob("classe_*.dat"), key=lambda p: int(p.stem.split("_")[1]))
    assert len(files) == 28
    assert rec.n_frames == sum(f.stat().st_size for f in files) // 16
    assert rec.gestures == COTE_GESTURES
    assert len(rec.segment_bounds()) == 28
    for g in COTE_GESTURES:
        np.testing.assert_array_equal(_reps_of(rec, g), np.arange(4))
    # classe_8 = radial deviation, repetition 1, segment 8
    a, b = rec.segment_bounds()[8]
    raw = np.fromfile(folder / "classe_8.dat", dtype="<i2").reshape(-1, 8)
    np.testing.assert_array_equal(rec.emg[a:b], raw)
    assert set(rec.labels[a:b].tolist()) == {COTE_GESTURES.index("radial_deviation")}
    assert set(rec.repetitions[a:b].tolist()) == {1}


def test_cote_allard_truncated_file(tmp_path: Path) -> None:
    folder = tmp_path / "training0"
    folder.mkdir()
    np.zeros((10, 8), dtype="<i2").tofile(folder / "classe_0.dat")
    (folder / "classe_1.dat").write_bytes(np.zeros(10 * 8 + 3, dtype="<i2").tobytes())
    with pytest.raises(DataError, match=r"classe_1\.dat: 166 bytes is not a whole number of frames"):
        load_sources([folder])


def test_cote_allard_out_of_range(tmp_path: Path) -> None:
    folder = tmp_path / "training0"
    folder.mkdir()
    data = np.zeros((10, 8), dtype="<i2")
    data[4, 2] = 300
    data.tofile(folder / "classe_0.dat")
    with pytest.raises(DataError, match=r"classe_0\.dat, frame 4: value 300"):
        load_sources([folder])


# -- LibEMG, real data ---------------------------------------------------------------
def test_libemg_trial_with_metadata(libemg_root: Path) -> None:
    folder = libemg_root / "trial_1"
    assert detect_format(folder) == "libemg"
    rec = load_sources([folder])
    files = sorted(folder.glob("R_*_C_*.csv"))
    assert rec.n_frames == sum(len(_data_lines(f)) for f in files)
    assert rec.gestures == ("fist", "hand_open", "rest", "extension", "flexion")
    assert len(rec.segment_bounds()) == 10
    for g in rec.gestures:
        np.testing.assert_array_equal(_reps_of(rec, g), [0, 1])
    # metadata wins over --gestures (trusted)
    other = load_sources([folder], class_names=("a", "b", "c", "d", "e"))
    assert other.gestures == rec.gestures
    # R_1_C_2.csv is the 8th file in (rep, class) order: No_Motion, repetition 1
    a, b = rec.segment_bounds()[7]
    raw = np.array([[int(v) for v in line.split(",")] for line in _data_lines(folder / "R_1_C_2.csv")])
    np.testing.assert_array_equal(rec.emg[a:b], raw)
    assert set(np.array(rec.gestures)[rec.labels[a:b]]) == {"rest"}


def test_libemg_without_metadata(libemg_root: Path, tmp_path: Path) -> None:
    folder = tmp_path / "trial"
    folder.mkdir()
    for f in (libemg_root / "trial_1").glob("R_*_C_*.csv"):
        shutil.copy(f, folder / f.name)
    with pytest.raises(DataError, match=r"metadata\.json is missing.*--gestures"):
        load_sources([folder])
    names = ("hand_close", "hand_open", "no_motion", "wrist_extension", "wrist_flexion")
    rec = load_sources([folder], class_names=names)
    assert rec.gestures == ("fist", "hand_open", "rest", "extension", "flexion")
    with pytest.raises(DataError, match=r"R_0_C_3\.csv: class 3 has no name: --gestures lists 3"):
        load_sources([folder], class_names=names[:3])


def test_libemg_metadata_key_by_file_name(tmp_path: Path) -> None:
    folder = tmp_path / "trial"
    folder.mkdir()
    (folder / "R_0_C_0.csv").write_text("1,2,3,4,5,6,7,8\r\n" * 5)
    (folder / "R_0_C_1.csv").write_text("1,2,3,4,5,6,7,8\r\n" * 4)
    meta = {"data/x/R_0_C_0.csv": {"class_name": "Wrist_Flexion"}, "data/x/R_0_C_1.csv": {"class_name": "Neutral"}}
    (folder / "metadata.json").write_text(json.dumps(meta))
    rec = load_sources([folder])
    assert rec.gestures == ("flexion", "rest")
    assert rec.counts() == {"flexion": 5, "rest": 4}


def test_libemg_wrong_channel_count(tmp_path: Path) -> None:
    folder = tmp_path / "trial"
    folder.mkdir()
    (folder / "R_0_C_0.csv").write_text("\n".join(",".join(["1"] * 16) for _ in range(20)))
    with pytest.raises(DataError, match=r"R_0_C_0\.csv, line 1: 16 comma-separated fields.*expected 8"):
        load_sources([folder], class_names=("rest",))


# -- bad lines, channel counts, ranges, labels (generated myo-readings files) ----------
def test_few_bad_lines_are_skipped_with_warning(tmp_path: Path) -> None:
    bad = {17: "1,2,3", 40: "1,2,3,4,5,6,7,x,0", 41: "1,,3,4,5,6,7,8,0", 300: "1,2,3,4,5,6,7,nan,0",
           301: "1,2,3,4,5,6,7,8,0,0,0"}
    folder = _myo_session(tmp_path, labels=(1,), bad=bad)
    with pytest.warns(MyogenWarning, match=r"1\.txt: skipped 5 malformed line\(s\) of 1000 \(first: line 17"):
        rec = load_sources([folder])
    assert rec.n_frames == 995


def test_too_many_bad_lines_is_an_error(tmp_path: Path) -> None:
    bad = {n: "1,2,3" for n in (50, 60, 70, 80, 90, 95)}  # 6 > max(5, 1000 * 0.1 %)
    folder = _myo_session(tmp_path, labels=(1,), bad=bad)
    with pytest.raises(DataError, match=r"1\.txt, line 50: malformed line \(3 fields, expected 9\); 6 of 1000"):
        load_sources([folder])


def test_empty_field_beyond_tolerance(tmp_path: Path) -> None:
    bad = {n: "1,2,,4,5,6,7,8,1" for n in range(101, 108)}
    folder = _myo_session(tmp_path, labels=(1,), bad=bad)
    with pytest.raises(DataError, match=r"line 101: malformed line \(field 3 is empty\)"):
        load_sources([folder])


def test_wrong_channel_count_myo_readings(tmp_path: Path) -> None:
    folder = tmp_path / "s"
    folder.mkdir()
    (folder / "1.txt").write_text("\n".join("1,2,3,4,5,6,7,1" for _ in range(50)))  # 7 channels + label
    with pytest.raises(DataError, match=r"1\.txt, line 1: 8 comma-separated fields per line, expected 9.*8-channel"):
        load_sources([folder])


def test_out_of_range_value(tmp_path: Path) -> None:
    folder = _myo_session(tmp_path, labels=(0,))
    _write_myo_file(folder / "1.txt", 1, bad={123: "1,2,3,4,128,6,7,8,0"})
    with pytest.raises(DataError, match=r"1\.txt, line 123: value 128 \(channel 4\) is outside the int8 range"):
        load_sources([folder])


def test_foreign_label(tmp_path: Path) -> None:
    folder = _myo_session(tmp_path, labels=(0,))
    _write_myo_file(folder / "5.txt", 5, bad={250: "1,2,3,4,5,6,7,8,3"})
    with pytest.raises(DataError, match=r"5\.txt, line 250: label 3 does not belong in this file"):
        load_sources([folder])


def test_unknown_label_file(tmp_path: Path) -> None:
    folder = _myo_session(tmp_path, labels=(0,))
    _write_myo_file(folder / "9.txt", 1)
    with pytest.raises(DataError, match=r"9\.txt: no myo-readings gesture has label 9"):
        load_sources([folder])


def test_gesture_file_without_gesture(tmp_path: Path) -> None:
    folder = tmp_path / "s"
    folder.mkdir()
    (folder / "2.txt").write_text("\n".join("1,2,3,4,5,6,7,8,0" for _ in range(20)))
    with pytest.raises(DataError, match=r"2\.txt: no line is labelled 2"):
        load_sources([folder])


def test_blank_lines_and_crlf_are_fine(tmp_path: Path) -> None:
    folder = tmp_path / "s"
    folder.mkdir()
    text = "1,2,3,4,5,6,7,8,0\r\n\r\n-1,-2,-3,-4,-5,-6,-7,-8,1\r\n1,1,1,1,1,1,1,1,1\r\n\r\n"
    (folder / "1.txt").write_text(text, newline="")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rec = load_sources([folder])
    assert rec.n_frames == 3
    assert rec.emg[1].tolist() == [-1, -2, -3, -4, -5, -6, -7, -8]


# -- CSV -------------------------------------------------------------------------------
def test_csv_names_numbers_and_rate(tmp_path: Path) -> None:
    rows = [_row([i % 5] * 8, "hand_close" if i % 2 else "Neutral", i // 4) for i in range(8)]
    path = _write_csv(tmp_path / "rec.csv", rows, comment="# sample_rate: 100")
    assert detect_format(path) == "csv"
    rec = load_sources([path])
    assert rec.sample_rate == 100.0
    assert rec.gestures == ("rest", "fist")
    assert rec.labels.tolist() == [0, 1] * 4
    assert rec.repetitions.tolist() == [0] * 4 + [1] * 4
    assert len(rec.segment_bounds()) == 1

    numeric = _write_csv(tmp_path / "num.csv", [_row([1] * 8, i % 3, 0) for i in range(6)])
    with pytest.raises(DataError, match=r"num\.csv, line 2: label 0 is a class number; pass --gestures"):
        load_sources([numeric])
    rec = load_sources([numeric], class_names=("rest", "flexion", "fist"))
    assert rec.gestures == ("rest", "flexion", "fist")
    assert rec.labels.tolist() == [0, 1, 2, 0, 1, 2]
    with pytest.raises(DataError, match=r"label 2 has no name"):
        load_sources([numeric], class_names=("rest", "flexion"))


def test_csv_other_channel_counts_parse(tmp_path: Path) -> None:
    path = _write_csv(tmp_path / "four.csv", [_row([1, 2, 3, 4], "rest", 0)] * 3, header="c0,c1,c2,c3,label,repetition")
    rec = load_sources([path])
    assert rec.n_channels == 4
    with pytest.raises(DataError, match=r"four\.csv: 4 EMG channel\(s\), expected 8"):
        rec.require_channels(8)
    with pytest.raises(DataError, match=r"four\.csv, line 1: the header names 4 EMG channel\(s\).*expected 8"):
        load_sources([path], channels=8)


@pytest.mark.parametrize("header", [
    "c0,c1,c2,c3,c4,c5,c6,c7,label",
    "ch0,ch1,ch2,ch3,ch4,ch5,ch6,ch7,label,repetition",
    "c1,c0,c2,c3,c4,c5,c6,c7,label,repetition",
    "label,repetition",
])
def test_csv_bad_header(tmp_path: Path, header: str) -> None:
    path = _write_csv(tmp_path / "bad.csv", [_row([1] * 8, "rest", 0)], header=header)
    with pytest.raises(DataError, match=r"bad\.csv, line 1: header must be exactly c0,c1,\.\.\.,c<n-1>,label,repetition"):
        load_sources([path])


def test_csv_bad_rows(tmp_path: Path) -> None:
    rows = [_row([1] * 8, "rest", 0) for _ in range(20)]
    rows[3] = _row([1] * 7 + [200], "rest", 0)
    path = _write_csv(tmp_path / "r.csv", rows, comment="# sample_rate=200")
    with pytest.raises(DataError, match=r"r\.csv, line 6: value 200"):
        load_sources([path])
    rows[3] = _row([1] * 8, "rest", 0)
    rows[5] = "1,2,3,4,5,6,7,8,,0"
    _write_csv(path, rows, comment="# sample_rate=200")
    with pytest.warns(MyogenWarning, match=r"skipped 1 malformed line.*line 8: field 9 is empty"):
        rec = load_sources([path])
    assert rec.n_frames == 19


# -- detection and paths -----------------------------------------------------------------
def test_missing_path(tmp_path: Path) -> None:
    missing = tmp_path / "nowhere"
    with pytest.raises(DataError, match=r"nowhere: no such file or folder"):
        load_sources([missing])
    with pytest.raises(DataError, match=r"nowhere: no such file or folder"):
        load_sources([missing], fmt="csv")
    with pytest.raises(DataError, match="no recording given"):
        load_sources([])


def test_unknown_format(tmp_path: Path) -> None:
    odd = tmp_path / "rec.json"
    odd.write_text("{}")
    with pytest.raises(DataError, match=r"rec\.json: unknown recording format \(formats: myo-readings, cote-allard"):
        load_sources([odd])
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(DataError, match=r"empty: the folder is empty"):
        load_sources([empty])
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("hello")
    with pytest.raises(DataError, match=r"other: no recognised recording files"):
        load_sources([other])
    with pytest.raises(ParameterError, match=r"--format: unknown format 'edf'"):
        load_sources([other], fmt="edf")
    assert set(FORMATS) == {"myo-readings", "cote-allard", "libemg", "csv", "npz"}


def test_person_folder_hints_at_sessions(tmp_path: Path) -> None:
    person = tmp_path / "Male0"
    for name in ("training0", "Test0"):
        (person / name).mkdir(parents=True)
        np.zeros((4, 8), dtype="<i2").tofile(person / name / "classe_0.dat")
    with pytest.raises(DataError, match=r"Male0: no recognised recording files.*session folders \(Test0, training0\)"):
        load_sources([person])


def test_forced_format_mismatch_is_a_data_error(tmp_path: Path) -> None:
    folder = _myo_session(tmp_path, labels=(1,))
    with pytest.raises(DataError, match="no classe_<i>.dat files"):
        load_sources([folder], fmt="cote-allard")


# -- npz -----------------------------------------------------------------------------------
def _small_recording(emg_scale: int = 1) -> Recording:
    rng = np.random.default_rng(0)
    n = 50
    return Recording(
        emg=(rng.integers(-128, 128, (n, 8)) * emg_scale).astype(np.int16),
        labels=np.repeat([0, 1], n // 2),
        repetitions=np.tile(np.repeat([0, 1], n // 4 + 1)[: n // 2], 2),
        segments=np.repeat([0, 1], n // 2),
        sample_rate=200.0,
        gestures=("rest", "fist"),
        sources=("a", "b"),
    )


@pytest.mark.parametrize("scale", [1, 3])
def test_npz_round_trip(tmp_path: Path, scale: int) -> None:
    rec = _small_recording(scale)
    path = tmp_path / "r.npz"
    save_npz(rec, path)
    assert detect_format(path) == "npz"
    assert [p.name for p in tmp_path.iterdir()] == ["r.npz"]  # no temp file left behind
    with np.load(path, allow_pickle=False) as data:
        assert data["emg"].dtype == (np.int8 if scale == 1 else np.int16)
    back = load_sources([path])
    for name in ("emg", "labels", "repetitions", "segments"):
        np.testing.assert_array_equal(getattr(back, name), getattr(rec, name))
    assert (back.sample_rate, back.gestures, back.sources) == (rec.sample_rate, rec.gestures, rec.sources)


def test_npz_bad_files(tmp_path: Path) -> None:
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip file")
    with pytest.raises(DataError, match=r"junk\.npz: cannot read"):
        load_sources([junk])
    partial = tmp_path / "partial.npz"
    np.savez(partial, emg=np.zeros((3, 8), dtype=np.int8))
    with pytest.raises(DataError, match=r"partial\.npz: not a myogen recording \(missing labels"):
        load_sources([partial])


def test_npz_save_failure_leaves_old_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "r.npz"
    save_npz(_small_recording(), path)
    before = path.read_bytes()

    def fail_half_way(fh, **arrays):
        fh.write(b"PK partial")
        raise OSError("disk full")

    import myogen.importers.npz as npz_module

    monkeypatch.setattr(npz_module.np, "savez_compressed", fail_half_way)
    with pytest.raises(OSError, match="disk full"):
        save_npz(_small_recording(3), path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["r.npz"]


# -- the bundled demo -------------------------------------------------------------------------
def test_demo_recording() -> None:
    path = demo_path()
    assert path.is_file() and path.stat().st_size < 400_000
    rec = load_sources([path])
    assert rec.gestures == ("rest", "flexion", "extension", "pronation", "supination", "fist")
    assert rec.n_channels == 8 and rec.sample_rate == 200.0
    for g in rec.gestures:
        assert len(_reps_of(rec, g)) >= 2
    check_repetitions(rec, minimum=2)
    assert len(rec.segment_bounds()) == 6
    rec.require_int8_range()
    licence = path.with_name("LICENSE-demo.txt").read_text()
    assert "MIT License" in licence and "12345-1" in licence and "aljazfrancic/myo-readings-dataset" in licence


def test_demo_matches_the_dataset(myo_root: Path) -> None:
    """make_demo.py reproduces the bundled arrays from the shared dataset."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_demo", demo_path().with_name("make_demo.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    made = module.make_demo(myo_root.parent)
    bundled = load_sources([demo_path()])
    for name in ("emg", "labels", "repetitions", "segments"):
        np.testing.assert_array_equal(getattr(made, name), getattr(bundled, name))
    assert made.gestures == bundled.gestures


def test_errors_are_myogen_errors() -> None:
    assert issubclass(DataError, MyogenError)
    assert issubclass(MyogenWarning, UserWarning)
    assert myo_readings.LABELS == MYO_GESTURES


# -- only what was asked for is read (issue 6, item 14) ------------------------------------
def test_myo_selection_skips_a_mislabelled_unselected_file(tmp_path: Path) -> None:
    folder = _myo_session(tmp_path, labels=(0, 1, 7))
    _write_myo_file(folder / "6.txt", 3)  # supination's file labelled as radial deviation
    with pytest.raises(DataError, match=r"6\.txt, line \d+: label 3 does not belong"):
        load_sources([folder])
    rec = load_sources([folder], select=("rest", "flexion", "fist"))
    assert set(rec.gestures) == {"rest", "flexion", "fist"}
    assert rec.n_frames == 3000


def test_myo_selection_does_not_read_unselected_files(tmp_path: Path) -> None:
    folder = _myo_session(tmp_path, labels=(0, 1))
    (folder / "5.txt").write_bytes(b"\xff\xfe garbage\n" * 100)
    (folder / "9.txt").write_text("not a myo-readings label\n")
    rec = load_sources([folder], select=("rest", "flexion"))
    assert rec.gestures == ("rest", "flexion")


def test_csv_selection_ignores_rows_of_other_gestures(tmp_path: Path) -> None:
    rows = [_row([i % 3] * 8, "rest" if i % 2 else "fist", i // 4) for i in range(8)]
    rows.append(_row([300] * 8, "hand_open", 0))  # out of range, but not selected
    rows.append(_row([1] * 8, "7", 0))  # a class number --gestures does not name
    path = _write_csv(tmp_path / "rec.csv", rows)
    with pytest.raises(DataError, match=r"rec\.csv, line 11: label 7 has no name"):
        load_sources([path], class_names=("rest", "fist"))
    with pytest.raises(DataError, match=r"rec\.csv, line 10: value 300"):
        load_sources([path], class_names=tuple(f"g{i}" for i in range(8)))
    rec = load_sources([path], class_names=("rest", "fist"), select=("rest", "fist"))
    assert rec.gestures == ("rest", "fist") and rec.n_frames == 8


def test_libemg_selection_skips_unselected_classes(tmp_path: Path) -> None:
    folder = tmp_path / "trial"
    folder.mkdir()
    for cls in range(2):
        for rep in range(2):
            (folder / f"R_{rep}_C_{cls}.csv").write_text("1,2,3,4,5,6,7,8\n" * 5)
    (folder / "R_0_C_2.csv").write_text("1,2,3\n" * 5)  # broken, class 2 not asked for
    with pytest.raises(DataError, match=r"R_0_C_2\.csv"):
        load_sources([folder], class_names=("rest", "fist", "hand_open"))
    rec = load_sources([folder], class_names=("rest", "fist"), select=("rest", "fist"))
    assert rec.gestures == ("rest", "fist") and rec.n_frames == 20


def test_cote_allard_selection_skips_unselected_files(tmp_path: Path) -> None:
    folder = tmp_path / "training0"
    folder.mkdir()
    for i in (0, 5, 7, 12):  # rest and fist, two repetitions
        np.ones((10, 8), dtype="<i2").tofile(folder / f"classe_{i}.dat")
    (folder / "classe_1.dat").write_bytes(b"\x01\x02\x03")  # truncated, radial deviation
    with pytest.raises(DataError, match=r"classe_1\.dat: 3 bytes"):
        load_sources([folder])
    rec = load_sources([folder], select=("rest", "fist"))
    assert rec.gestures == ("rest", "fist") and rec.n_frames == 40


def test_npz_selection_keeps_only_selected_frames(tmp_path: Path) -> None:
    rec = Recording(
        emg=np.arange(24, dtype=np.int16).reshape(6, 4) % 100, labels=np.array([0, 1, 2, 0, 1, 2]),
        repetitions=np.array([0, 0, 0, 1, 1, 1]), segments=np.zeros(6, dtype=np.int64),
        sample_rate=200.0, gestures=("rest", "fist", "hand_open"),
    )
    path = save_npz(rec, tmp_path / "r.npz")
    got = load_sources([path], select=("hand_open", "rest"))
    assert got.gestures == ("rest", "hand_open")
    assert got.labels.tolist() == [0, 1, 0, 1]


# -- bounded reading and limits (issue 6, item 8) ----------------------------------------
def _big_csv(path: Path, n: int) -> Path:
    rng = np.random.default_rng(0)
    emg = rng.integers(-128, 128, (n, 8))
    with path.open("w") as fh:
        fh.write("c0,c1,c2,c3,c4,c5,c6,c7,label,repetition\n")
        for k in range(0, n, 10000):
            block = emg[k:k + 10000]
            fh.write("".join(",".join(map(str, r)) + f",{'rest' if (k // 10000) % 2 else 'fist'},{k // 20000}\n"
                             for r in block.tolist()))
    return path


def test_reading_memory_follows_the_content(tmp_path: Path, monkeypatch) -> None:
    import tracemalloc

    import myogen.importers._text as text

    monkeypatch.setattr(text, "BLOCK_BYTES", 1 << 18)  # the per-block constant, small beside the file
    path = _big_csv(tmp_path / "big.csv", 100_000)
    size = path.stat().st_size
    tracemalloc.start()
    try:
        rec = load_sources([path])
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert rec.n_frames == 100_000
    # ~36 bytes of text per line; parsed rows plus the Recording ~84 bytes: no per-line Python objects
    # (the reader before issue 6 peaked at ~40 times the file's size)
    assert peak < 3.5 * size, (peak, size)


def test_block_boundaries_do_not_change_the_result(tmp_path: Path, monkeypatch) -> None:
    import myogen.importers._text as text

    rows = [_row([(i * 7) % 200 - 100] * 8, ("rest", "fist")[i % 2], i // 10) for i in range(60)]
    rows[17] = "1,2,3"  # one malformed line, skipped with a warning
    rows.insert(30, "")
    path = _write_csv(tmp_path / "r.csv", rows)
    with pytest.warns(MyogenWarning, match=r"line 19"):
        whole = load_sources([path])
    monkeypatch.setattr(text, "BLOCK_BYTES", 37)
    with pytest.warns(MyogenWarning, match=r"line 19"):
        pieces = load_sources([path])
    for name in ("emg", "labels", "repetitions"):
        np.testing.assert_array_equal(getattr(whole, name), getattr(pieces, name))
    assert whole.gestures == pieces.gestures


def test_frame_limit_is_checked_while_reading(tmp_path: Path, monkeypatch) -> None:
    import myogen.importers._text as text

    path = _big_csv(tmp_path / "big.csv", 30_000)
    monkeypatch.setattr(text, "BLOCK_BYTES", 1 << 16)
    with pytest.raises(DataError, match=r"big\.csv: more than the 10000 frames left of the 20000000"):
        text.read_table(path, 10, "x", str_col=8, max_rows=10_000)


def test_sparse_dat_file_is_refused_by_its_size(tmp_path: Path) -> None:
    folder = tmp_path / "training0"
    folder.mkdir()
    with (folder / "classe_0.dat").open("wb") as fh:
        fh.truncate(2 << 30)  # 2 GiB of nothing: 134 M frames claimed
    with pytest.raises(DataError, match=r"training0: 134217728 frames, more than the 20000000"):
        load_sources([folder])


def test_text_file_beyond_the_limit_is_refused_before_reading(tmp_path: Path) -> None:
    path = tmp_path / "huge.csv"
    with path.open("wb") as fh:
        fh.truncate((2 << 30) + 1)
    with pytest.raises(DataError, match=r"huge\.csv: 2147483649 bytes is more than the 2 GiB"):
        load_sources([path])


def test_a_line_without_end_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "r.csv"
    path.write_bytes(b"c0,c1,c2,c3,c4,c5,c6,c7,label,repetition\n" + b"1" * (100 << 10))
    with pytest.raises(DataError, match=r"r\.csv, line 2: a line longer than 64 KiB"):
        load_sources([path])


# -- messages (issue 6, item 11) ----------------------------------------------------------------
@pytest.mark.parametrize("value", ["300", "-129", "99999999999999999999", "+1000000000"])
def test_out_of_range_value_is_quoted_as_written(tmp_path: Path, value: str) -> None:
    rows = [_row([1] * 8, "rest", 0)] * 3 + [_row([1, 1, value, 1, 1, 1, 1, 1], "rest", 0)]
    path = _write_csv(tmp_path / "r.csv", rows)
    with pytest.raises(DataError) as info:
        load_sources([path])
    assert f"r.csv, line 5: value {value} (channel 2) is outside the int8 range" in str(info.value)


def test_myo_foreign_label_is_quoted_as_written(tmp_path: Path) -> None:
    folder = _myo_session(tmp_path, labels=(1,), bad={3: "1,2,3,4,5,6,7,8,99999999999"})
    with pytest.raises(DataError, match=r"1\.txt, line 3: label 99999999999 does not belong"):
        load_sources([folder])


def test_different_rates_name_the_sources(tmp_path: Path) -> None:
    rows = [_row([1] * 8, g, r) for r in range(2) for g in ("rest", "fist")]
    a = _write_csv(tmp_path / "a.csv", rows)
    b = _write_csv(tmp_path / "b.csv", rows, comment="# sample_rate: 1000")
    with pytest.raises(DataError, match=r"different sample rates.*a\.csv at 200 Hz; .*b\.csv at 1000 Hz"):
        load_sources([a, b])


@pytest.mark.parametrize("rate", ["0", "-5", "nan", "inf", "1e9", "abc"])
def test_csv_sample_rate_is_checked(tmp_path: Path, rate: str) -> None:
    path = _write_csv(tmp_path / "r.csv", [_row([1] * 8, "rest", 0)], comment=f"# sample_rate: {rate}")
    with pytest.raises(DataError, match=r"r\.csv, line 1: sample rate .* is not a plausible sample rate"):
        load_sources([path])


@pytest.mark.parametrize("rate", [0.0, -1.0, np.nan, np.inf, 1e12])
def test_npz_sample_rate_is_checked(tmp_path: Path, rate: float) -> None:
    path = tmp_path / "r.npz"
    np.savez(path, emg=np.zeros((2, 8), np.int8), labels=np.zeros(2, np.int8), repetitions=np.zeros(2, np.int8),
             segments=np.zeros(2, np.int8), sample_rate=np.array(rate), gestures=np.array(["rest"]))
    with pytest.raises(DataError, match=r"r\.npz: sample rate .* is not a plausible"):
        load_sources([path])


def test_npz_arrays_are_checked_from_their_headers(tmp_path: Path) -> None:
    path = tmp_path / "r.npz"
    np.savez(path, emg=np.zeros((2, 8), np.int8), labels=np.zeros(3, np.int8), repetitions=np.zeros(2, np.int8),
             segments=np.zeros(2, np.int8), sample_rate=np.array(200.0), gestures=np.array(["rest"]))
    with pytest.raises(DataError, match=r"r\.npz: labels must have one entry per frame \(2\), got shape \(3,\)"):
        load_sources([path])
    np.savez(path, emg=np.full((2, 8), 70000, np.int32), labels=np.zeros(2, np.int8),
             repetitions=np.zeros(2, np.int8), segments=np.zeros(2, np.int8), sample_rate=np.array(200.0),
             gestures=np.array(["rest"]))
    with pytest.raises(DataError, match=r"r\.npz: EMG value 70000 does not fit int16"):
        load_sources([path])


@pytest.mark.parametrize("block", [1, 23, 24, 25, 4096])
def test_quoted_value_found_whatever_the_block_size(tmp_path: Path, monkeypatch, block: int) -> None:
    import myogen.importers._text as text

    rows = [_row([1] * 8, "rest", 0)] * 6 + [_row([1, 1, 1, 1, 1, 300, 1, 1], "rest", 0)]
    path = _write_csv(tmp_path / "r.csv", rows)  # lines of 23 bytes after a 41-byte header
    monkeypatch.setattr(text, "BLOCK_BYTES", block)
    with pytest.raises(DataError, match=r"r\.csv, line 8: value 300 \(channel 5\)"):
        load_sources([path])


def test_frame_limit_counts_the_whole_folder(tmp_path: Path, monkeypatch) -> None:
    folder = _myo_session(tmp_path, labels=(0, 1))  # 1000 frames each
    monkeypatch.setattr(myo_readings, "MAX_FRAMES", 1500)
    with pytest.raises(DataError, match=r"1\.txt: more than the 500 frames left"):
        load_sources([folder])
