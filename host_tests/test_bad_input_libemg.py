"""Bad-input catalogue: LibEMG as it ships, and predict's stream input and --csv - output.

Each refusal asserts exit 2, one ``myogen: error:`` line naming the file
and the problem, no traceback and nothing written (the sources and the
output's folder unchanged; for ``--csv -``, nothing on stdout).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from badinput import assert_refused, assert_warned, run_cli, snapshot
from myogen.cli import main

FAST = ("--no-cv", "--no-firmware", "--quiet")


def _rows(frames) -> str:
    return "".join(",".join(str(v) for v in row) + "\n" for row in frames)


def _trial(folder: Path, names: list[str], reps: int = 2, per: int = 120, skip: tuple[str, ...] = ()) -> Path:
    folder.mkdir(parents=True)
    rng = np.random.default_rng(5)
    meta = {}
    for rep in range(reps):
        for cls, name in enumerate(names):
            file = f"R_{rep}_C_{cls}.csv"
            meta[f"data/{file}"] = {"rep_idx": rep, "class_idx": cls, "class_name": name}
            if file not in skip:
                (folder / file).write_text(_rows(rng.integers(-3 if cls == 0 else -60, 61 if cls else 4, (per, 8))))
    (folder / "metadata.json").write_text(json.dumps(meta))
    return folder


def _stream(path: Path, columns: int = 8, last: str | None = None) -> Path:
    rows = _rows(np.random.default_rng(6).integers(-50, 51, (200, columns)))
    path.write_text(rows + (last + "\n" if last else ""))
    return path


# -- train / evaluate on LibEMG data --------------------------------------------
def metadata_class_without_file(d):
    folder = _trial(d / "trial", ["No_Motion", "Hand_Close", "Wrist_Flexion"], skip=("R_0_C_2.csv", "R_1_C_2.csv"))
    return ["train", folder], ["metadata.json", "names 1 class(es) with no file", "'Wrist_Flexion'", "R_0_C_2.csv",
                               "--gestures"]


def emg_and_plain_name_for_one_file(d):
    folder = _trial(d / "trial", ["No_Motion", "Hand_Close"])
    (folder / "R_0_C_1_EMG.csv").write_bytes((folder / "R_0_C_1.csv").read_bytes())
    return ["train", folder], ["R_0_C_1.csv and R_0_C_1_EMG.csv", "both repetition 0 of class 1"]


def stream_file_to_train(d):
    return ["train", _stream(d / "raw_emg.csv")], ["raw_emg.csv", "headerless libemg file has no labels", "trial folder"]


def stream_file_to_evaluate(d):
    return (["evaluate", _stream(d / "raw_emg.csv"), "--json", d / "r.json"],
            ["raw_emg.csv", "has no labels"])


def one_trial_file_to_train(d):
    folder = _trial(d / "trial", ["No_Motion", "Hand_Close"])
    return ["train", folder / "R_0_C_1.csv"], ["R_0_C_1.csv", "has no labels", "pass its trial folder"]


def headerless_table_to_train(d):
    path = d / "table.csv"
    path.write_text("1,2,3,4,5,6,7,8,0,0\n" * 50)
    return ["train", path], ["table.csv", "10 integers and no header", "c0,c1,c2,c3,c4,c5,c6,c7,label,repetition"]


TRAIN_CASES = [metadata_class_without_file, emg_and_plain_name_for_one_file, stream_file_to_train,
               stream_file_to_evaluate, one_trial_file_to_train, headerless_table_to_train]


def _id(make) -> str:
    return "libemg-" + make.__name__.replace("_", "-")


@pytest.mark.parametrize("make", TRAIN_CASES, ids=[_id(c) for c in TRAIN_CASES])
def test_libemg_refusal(make, tmp_path: Path) -> None:
    args, words = make(tmp_path)
    before = snapshot(tmp_path)
    result = run_cli(*args, "--out", tmp_path / "m", *FAST) if args[0] == "train" else run_cli(*args, "--quiet")
    assert_refused(result, *words, before=before, after=snapshot(tmp_path))


def test_libemg_no_rest_class_warns(tmp_path: Path) -> None:
    """libemg-no-rest-class: trained, with one warning that the rest decision is off."""
    folder = _trial(tmp_path / "trial", ["Hand_Open", "Hand_Close"])
    result = run_cli("train", folder, "--out", tmp_path / "m", "--no-cv", "--no-firmware")
    assert_warned(result, "no rest class", "trial", "training without rest disables the rest decision")
    assert (tmp_path / "m" / "model.json").is_file()


# -- predict: stream input, --csv - ------------------------------------------------
@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("libemg-catalogue")
    result = run_cli("train", _trial(root / "trial", ["No_Motion", "Hand_Close"], per=300), "--out", root / "m", *FAST)
    assert result.exit_code == 0, result.output
    return root / "m"


def stream_seven_columns(d):
    return _stream(d / "seven.csv", columns=7), ["seven.csv", "line 1", "7 integers and no header", "has 8 per line"]


def stream_later_line_seven_columns(d):
    path = d / "short.csv"
    path.write_text("1,2,3,4,5,6,7,8\n" * 10000 + "1,2,3,4,5,6,7\n" * 20)
    return path, ["short.csv", "line 10001", "7 fields, expected 8"]


def headerless_table_with_labels(d):
    path = d / "table.csv"
    path.write_text("1,2,3,4,5,6,7,8,0,0\n" * 50)
    return path, ["table.csv", "line 1", "10 integers and no header", "c0,c1,c2,c3,c4,c5,c6,c7,label,repetition"]


def stream_value_300(d):
    return _stream(d / "loud.csv", last="1,2,3,4,5,6,7,300"), ["loud.csv", "line 201", "value 300"]


def stream_too_many_bad_lines(d):
    path = d / "broken.csv"
    path.write_text("1,2,3,4,5,6,7,8\n" * 20 + "1,2,3\n" * 10)
    return path, ["broken.csv", "line 21"]


PREDICT_CASES = [stream_seven_columns, stream_later_line_seven_columns, headerless_table_with_labels, stream_value_300,
                 stream_too_many_bad_lines]


@pytest.mark.parametrize("make", PREDICT_CASES, ids=[_id(c) for c in PREDICT_CASES])
@pytest.mark.parametrize("to", ["file", "stdout"])
def test_predict_stream_refusal(make, to, model: Path, tmp_path: Path) -> None:
    source, words = make(tmp_path)
    before = snapshot(tmp_path, model)
    csv = tmp_path / "p.csv" if to == "file" else "-"
    result = CliRunner().invoke(main, ["predict", str(model), str(source), "--csv", str(csv)])
    assert_refused(result, *words, before=before, after=snapshot(tmp_path, model))
    assert result.stdout == ""  # the one line is on stderr; nothing half-written on stdout either


def test_predict_stdout_without_a_model(tmp_path: Path) -> None:
    """libemg-predict-stdout-no-model: refused before anything is read, stdout empty."""
    stream = _stream(tmp_path / "raw_emg.csv")
    before = snapshot(tmp_path)
    result = CliRunner().invoke(main, ["predict", str(tmp_path / "nomodel"), str(stream), "--csv", "-"])
    assert_refused(result, "nomodel", before=before, after=snapshot(tmp_path))
    assert result.stdout == ""
