"""LibEMG as it ships: its file names, rest names, stream files; predict on every format; CA/AER/INS/CONF_MAT."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from badinput import assert_warned, run_cli
from myogen.errors import DataError
from myogen.importers import MyogenWarning, detect_format, load_sources, save_npz
from myogen.metrics import LIBEMG_NAMES
from myogen.recording import Recording

FAST = ("--no-cv", "--no-firmware", "--quiet")
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def libemg_root(shared_datasets: Path) -> Path:
    path = shared_datasets / "libemg-one-subject"
    if not path.exists():
        pytest.skip(f"{path} not present in the shared datasets")
    return path


def _rows(frames: np.ndarray) -> str:
    return "".join(",".join(str(v) for v in row) + "\n" for row in frames)


def _trial(folder: Path, names: list[str], reps: int = 2, per: int = 120, suffix: str = "",
           skip: tuple[str, ...] = ()) -> Path:
    """A LibEMG trial folder: R_<rep>_C_<class><suffix>.csv and a metadata.json naming every file
    (``skip``: files the metadata names that are not written)."""
    folder.mkdir(parents=True)
    rng = np.random.default_rng(3)
    meta = {"continuous": False}
    for rep in range(reps):
        for cls, name in enumerate(names):
            file = f"R_{rep}_C_{cls}{suffix}.csv"
            meta[f"data/subject1/sgt/trial_1/{file}"] = {"rep_idx": rep, "class_idx": cls, "class_name": name}
            if file not in skip:
                amp = 3 if "rest" in name.lower() or "motion" in name.lower() else 60
                (folder / file).write_text(_rows(rng.integers(-amp, amp + 1, (per, 8))))
    (folder / "metadata.json").write_text(json.dumps(meta))
    return folder


# -- file names ------------------------------------------------------------------
def test_emg_suffixed_files_read_as_the_plain_ones(libemg_root: Path, tmp_path: Path) -> None:
    """LibEMG's R_<rep>_C_<class>_EMG.csv (keys in metadata.json with or without _EMG) = R_<rep>_C_<class>.csv."""
    plain = libemg_root / "trial_1"
    for keyed in ("with", "without"):
        folder = tmp_path / keyed
        folder.mkdir()
        for f in plain.glob("R_*_C_*.csv"):
            shutil.copy(f, folder / f.name.replace(".csv", "_EMG.csv"))
        (folder / "R_0_C_0_IMU.csv").write_text("0.1,0.2,0.3\n")  # another modality: not read
        meta = json.loads((plain / "metadata.json").read_text())
        if keyed == "with":
            meta = {k.replace(".csv", "_EMG.csv"): v for k, v in meta.items()}
        (folder / "metadata.json").write_text(json.dumps(meta))
        assert detect_format(folder) == "libemg"
        a, b = load_sources([plain]), load_sources([folder])
        assert b.gestures == a.gestures == ("fist", "hand_open", "rest", "extension", "flexion")
        np.testing.assert_array_equal(b.emg, a.emg)
        np.testing.assert_array_equal(b.labels, a.labels)
        np.testing.assert_array_equal(b.repetitions, a.repetitions)


def test_one_repetition_under_two_names_is_refused(tmp_path: Path) -> None:
    folder = _trial(tmp_path / "t", ["rest", "fist"])
    shutil.copy(folder / "R_1_C_1.csv", folder / "R_1_C_1_EMG.csv")
    with pytest.raises(DataError, match=r"R_1_C_1\.csv and R_1_C_1_EMG\.csv are both repetition 1 of class 1"):
        load_sources([folder])


# -- rest names ------------------------------------------------------------------
@pytest.mark.parametrize("rest_name", ["z_rest", "No_Motion", "No Movement", "rest", "Neutral", "relax", "Resting"])
def test_libemg_rest_names_are_rest(tmp_path: Path, rest_name: str) -> None:
    rec = load_sources([_trial(tmp_path / "t", ["Hand_Open", rest_name, "Wrist_Flexion"])])
    assert rec.gestures == ("hand_open", "rest", "flexion")


def test_no_rest_class_warns_that_the_rest_decision_is_off(tmp_path: Path) -> None:
    folder = _trial(tmp_path / "t", ["Hand_Open", "Hand_Close"])
    result = run_cli("train", folder, "--out", tmp_path / "m", "--no-cv", "--no-firmware")
    line = assert_warned(result, "no rest class", str(folder), "disables the rest decision", "z_rest")
    assert "hand_open, fist" in line
    # with a rest class there is no such warning
    ok = run_cli("train", _trial(tmp_path / "r", ["Hand_Open", "z_rest"]), "--out", tmp_path / "m2", *FAST)
    assert ok.exit_code == 0 and "no rest class" not in ok.output, ok.output


# -- metadata naming classes that have no file -------------------------------------
def test_metadata_class_without_files_is_refused(tmp_path: Path) -> None:
    folder = _trial(tmp_path / "t", ["rest", "fist", "Wrist_Flexion"], skip=("R_0_C_2.csv", "R_1_C_2.csv"))
    with pytest.raises(DataError, match=r"metadata\.json: names 1 class\(es\) with no file in .*"
                                        r"'Wrist_Flexion' \(R_0_C_2\.csv, R_1_C_2\.csv\)"):
        load_sources([folder])
    # the classes that are there, picked with --gestures, read
    assert load_sources([folder], select=("rest", "fist")).gestures == ("rest", "fist")


def test_metadata_repetition_without_file_warns(tmp_path: Path) -> None:
    folder = _trial(tmp_path / "t", ["rest", "fist"], reps=3, skip=("R_2_C_1.csv",))
    with pytest.warns(MyogenWarning, match=r"metadata\.json: 1 file\(s\) it names are not in .*R_2_C_1\.csv"):
        rec = load_sources([folder])
    assert sorted(set(rec.repetitions[rec.labels == rec.gestures.index("fist")].tolist())) == [0, 1]


# -- stream files ------------------------------------------------------------------
def test_stream_file_detected_and_read_only_without_labels(libemg_root: Path) -> None:
    stream = libemg_root / "stream" / "raw_emg.csv"
    assert detect_format(stream) == "libemg"
    rec = load_sources([stream], labelled=False, channels=8)
    raw = np.loadtxt(stream, delimiter=",", dtype=np.int64)
    np.testing.assert_array_equal(rec.emg, raw)
    assert len(rec.segment_bounds()) == 1
    with pytest.raises(DataError, match=r"raw_emg\.csv: a headerless LibEMG file has no labels"):
        load_sources([stream])


def test_headed_csv_is_still_a_table(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    path.write_text("\n# sample_rate: 200\nc0,c1,c2,c3,c4,c5,c6,c7,label,repetition\n1,2,3,4,5,6,7,8,rest,0\n")
    assert detect_format(path) == "csv"
    (tmp_path / "s.csv").write_text("\n\n 1, -2,3,4,5,6,7,8\n")
    assert detect_format(tmp_path / "s.csv") == "libemg"


# -- predict on every format -------------------------------------------------------
@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("libemg-model")
    folder = _trial(root / "trial", ["No_Motion", "Hand_Close", "Wrist_Flexion"], reps=3, per=300)
    result = run_cli("train", folder, "--out", root / "m", *FAST)
    assert result.exit_code == 0, result.output
    return root / "m"


def _one_frames(n: int = 700) -> np.ndarray:
    rng = np.random.default_rng(11)
    return np.concatenate([rng.integers(-3, 4, (n // 2, 8)), rng.integers(-70, 71, (n - n // 2, 8))])


def _as_every_format(frames: np.ndarray, root: Path) -> dict[str, Path]:
    """The same frames, one continuous segment, as each layout train reads (labels of any kind)."""
    out = {}
    out["libemg-stream"] = root / "stream.csv"
    out["libemg-stream"].write_text(_rows(frames))
    (root / "trial").mkdir()
    (root / "trial" / "R_0_C_3_EMG.csv").write_text(_rows(frames))  # no usable metadata: no class name needed
    out["libemg-folder"] = root / "trial"
    numbered = root / "numbered.csv"  # class numbers: predict needs no --gestures
    numbered.write_text("c0,c1,c2,c3,c4,c5,c6,c7,label,repetition\n"
                        + "".join(",".join(map(str, r)) + ",4,0\n" for r in frames))
    out["csv-numbered"] = numbered
    named = root / "named.csv"  # a label train would refuse: predict does not read labels as names
    named.write_text("c0,c1,c2,c3,c4,c5,c6,c7,label,repetition\n"
                     + "".join(",".join(map(str, r)) + ",not*a gesture,0\n" for r in frames))
    out["csv-unreadable-labels"] = named
    (root / "trial" / "metadata.json").write_text("{broken")  # ignored too: it only names classes
    (root / "myo").mkdir()
    (root / "myo" / "0.txt").write_text("".join(",".join(map(str, r)) + ",0\n" for r in frames))
    out["myo-readings"] = root / "myo"
    (root / "cote").mkdir()
    frames.astype("<i2").tofile(root / "cote" / "classe_0.dat")
    out["cote-allard"] = root / "cote"
    out["npz"] = save_npz(Recording(emg=frames.astype(np.int16), labels=np.zeros(len(frames), dtype=np.int64),
                                    repetitions=np.zeros(len(frames), dtype=np.int64),
                                    segments=np.zeros(len(frames), dtype=np.int64), sample_rate=200.0,
                                    gestures=("rest",)), root / "rec.npz")
    return out


def test_predict_reads_every_format_alike(model: Path, tmp_path: Path) -> None:
    frames = _one_frames()
    sources = _as_every_format(frames, tmp_path)
    outputs = {}
    for name, source in sources.items():
        csv_path = tmp_path / f"{name}.pred.csv"
        result = run_cli("predict", model, source, "--csv", csv_path, "--quiet")
        assert result.exit_code == 0, (name, result.output)
        outputs[name] = csv_path.read_bytes()
    reference = outputs["libemg-stream"]
    assert reference.count(b"\n") == len(frames) + 1
    assert len(set(reference.splitlines()[1:])) > 1  # rest and a gesture: a comparison that can fail
    for name, text in outputs.items():
        assert text == reference, name
    # train does read those labels
    refused = run_cli("train", sources["csv-unreadable-labels"], "--out", tmp_path / "m", *FAST)
    assert refused.exit_code == 2 and "not*a gesture" in refused.output, refused.output


def test_predict_to_stdout_is_the_csv_exactly(model: Path, libemg_root: Path, tmp_path: Path) -> None:
    stream = libemg_root / "stream" / "raw_emg.csv"
    to_file = run_cli("predict", model, stream, "--csv", tmp_path / "p.csv")
    assert to_file.exit_code == 0, to_file.output
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.run([sys.executable, "-m", "myogen.cli", "predict", str(model), str(stream), "--csv", "-"],
                          capture_output=True, env=env, cwd=tmp_path, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == (tmp_path / "p.csv").read_bytes()
    assert b"running" in proc.stderr and b"frames -> stdout" in proc.stderr
    assert not (tmp_path / "-").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.csv"]  # nothing staged, nothing left
    quiet = subprocess.run([sys.executable, "-m", "myogen.cli", "predict", str(model), str(stream), "--csv", "-",
                            "-q"], capture_output=True, env=env, cwd=tmp_path, timeout=120)
    assert quiet.returncode == 0 and quiet.stderr == b"" and quiet.stdout == proc.stdout


def test_predict_to_stdout_refusal_writes_nothing_to_stdout(model: Path, tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    bad = tmp_path / "seven.csv"
    bad.write_text(_rows(np.zeros((20, 7), dtype=int)))
    proc = subprocess.run([sys.executable, "-m", "myogen.cli", "predict", str(model), str(bad), "--csv", "-"],
                          capture_output=True, env=env, timeout=120)
    assert proc.returncode == 2 and proc.stdout == b""
    assert proc.stderr.decode().startswith("myogen: error: ") and "seven.csv" in proc.stderr.decode()


@pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None, reason="no host C compiler")
def test_verify_reads_a_stream_file(model: Path, libemg_root: Path) -> None:
    stream = libemg_root / "stream" / "raw_emg.csv"
    result = subprocess.run([sys.executable, "-m", "myogen.cli", "verify", str(model), str(stream), "--no-qemu",
                             "--json", "--quiet"], capture_output=True, env={**os.environ, "PYTHONPATH": str(REPO)},
                            timeout=300)
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["frames"] == 4900 and report["targets"]["native"]["compared"] == 4900
    assert report["mismatches"] == 0


# -- LibEMG's metric names in evaluate's JSON ---------------------------------------------
def _check_aliases(summary: dict) -> None:
    for alias, key in LIBEMG_NAMES.items():
        if key in summary:
            assert summary[alias] == summary[key], alias


def test_evaluate_json_has_libemg_metric_names(libemg_root: Path, tmp_path: Path) -> None:
    js = tmp_path / "r.json"
    result = run_cli("evaluate", libemg_root / "trial_1", "--methods", "knn,rr", "--json", js, "--quiet")
    assert result.exit_code == 0, result.output
    for summary in json.loads(js.read_text())["methods"].values():
        assert {"accuracy", "active_error", "instability", "confusion"} <= set(summary)  # myogen's keys stay
        assert {"CA", "AER", "INS", "CONF_MAT"} <= set(summary)
        _check_aliases(summary)
        assert 0 < summary["CA"] <= 1 and len(summary["CONF_MAT"]) == 5


def test_evaluate_across_json_has_libemg_metric_names(libemg_root: Path, tmp_path: Path) -> None:
    js = tmp_path / "r.json"
    result = run_cli("evaluate", "--train", libemg_root / "trial_1", "--test", libemg_root / "trial_2",
                     "--methods", "knn", "--json", js, "--quiet")
    assert result.exit_code == 0, result.output
    summary = json.loads(js.read_text())["methods"]["knn"]
    assert {"CA", "CONF_MAT"} <= set(summary) and "accuracy" in summary
    _check_aliases(summary)


def test_real_libemg_trains_with_a_rest_decision(libemg_root: Path, tmp_path: Path) -> None:
    """The shipped data: No_Motion is rest, so no warning and a rest gesture in the model."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", MyogenWarning)
        result = run_cli("train", libemg_root / "trial_1", libemg_root / "trial_2", "--out", tmp_path / "m", *FAST)
    assert result.exit_code == 0 and "warning" not in result.output, result.output
    assert "rest" in json.loads((tmp_path / "m" / "model.json").read_text())["gestures"]
