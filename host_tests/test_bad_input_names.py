"""Bad-input catalogue, area ``names``: hostile, empty and duplicate gesture names.

Every entry point a gesture name comes through (a CSV label, LibEMG
metadata.json, ``--gestures``, a ``.npz`` recording, model.json,
fixed_model.json) refuses a name that breaks the rule of
:mod:`myogen.gestures`, or two names for one gesture, with one error line
naming the file (or option) and the name, and writes nothing.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from badinput import assert_refused, run_cli, snapshot

FAST = ["--no-firmware", "--no-cv", "--quiet", "--iterations", "3"]
RULE_WORDS = "gesture names are 1-32 characters"


def _rows(labels, per=160, reps=2, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for rep in range(reps):
        for i, label in enumerate(labels):
            amp = 3 if i == 0 else 20 + 20 * i
            for _ in range(per):
                out.append(",".join(str(v) for v in rng.integers(-amp, amp + 1, 8)) + f",{label},{rep}")
    return out


def write_csv(path: Path, labels=("rest", "fist")) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("c0,c1,c2,c3,c4,c5,c6,c7,label,repetition\n" + "\n".join(_rows(labels)) + "\n",
                    encoding="utf-8")
    return path


def write_libemg(folder: Path, class_names: list[object], reps: int = 2, per: int = 160,
                 renamed: dict[str, str] | None = None) -> Path:
    """R_<rep>_C_<class>.csv files and a metadata.json naming each file's class
    (``renamed``: file name -> another class_name for that one file)."""
    folder.mkdir(parents=True)
    rng = np.random.default_rng(2)
    meta = {}
    for rep in range(reps):
        for cls, name in enumerate(class_names):
            amp = 3 if cls == 0 else 60
            file = folder / f"R_{rep}_C_{cls}.csv"
            file.write_text("\n".join(",".join(str(v) for v in rng.integers(-amp, amp + 1, 8))
                                      for _ in range(per)) + "\n")
            meta[f"data/{file.name}"] = {"class_name": (renamed or {}).get(file.name, name), "rep": rep}
    (folder / "metadata.json").write_text(json.dumps(meta))
    return folder


def write_npz(path: Path, names: list[str], per: int = 320, reps: int = 2) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(1)
    classes = len(names)
    labels = np.repeat(np.tile(np.arange(classes), reps), per)
    np.savez_compressed(
        path, format_version=np.array(1), sample_rate=np.array(200.0),
        emg=rng.integers(-60, 61, (len(labels), 8)).astype(np.int8),
        labels=labels.astype(np.int8), repetitions=np.repeat(np.arange(reps), classes * per).astype(np.int8),
        segments=np.zeros(len(labels), dtype=np.int8), gestures=np.array(names, dtype=str),
        sources=np.array([], dtype=str))
    return path


# -- train: names in the recording or in --gestures ---------------------------

TRAIN_CASES = [
    # id, how to make the source in a folder, extra options, words of the one error line
    ("csv-label-quote", lambda d: write_csv(d / "rec.csv", ("rest", 'fi"st')), [],
     ["rec.csv", "line", "'fi\"st'", RULE_WORDS]),
    ("csv-label-comment-end", lambda d: write_csv(d / "rec.csv", ("rest", "fist */ int x; /*")), [],
     ["rec.csv", "line", "'fist */ int x; /*'"]),
    ("csv-label-trigraph", lambda d: write_csv(d / "rec.csv", ("rest", "fist??/")), [],
     ["rec.csv", "line", "'fist??/'"]),
    ("csv-label-backslash", lambda d: write_csv(d / "rec.csv", ("rest", "fist\\")), [],
     ["rec.csv", "line", "'fist\\\\'"]),
    ("csv-label-preprocessor", lambda d: write_csv(d / "rec.csv", ("rest", "#include <stdio.h>")), [],
     ["rec.csv", "line", "'#include <stdio.h>'"]),
    ("csv-label-escape-sequence", lambda d: write_csv(d / "rec.csv", ("rest", "fist\x1b[2J")), [],
     ["rec.csv", "line", "'fist\\x1b[2J'", "control or non-ascii"]),
    ("csv-label-non-ascii", lambda d: write_csv(d / "rec.csv", ("rest", "Faust\u00e4")), [],
     ["rec.csv", "line", "'faust\u00e4'", "non-ascii"]),
    ("csv-label-too-long", lambda d: write_csv(d / "rec.csv", ("rest", "g" * 40)), [],
     ["rec.csv", "line", "longer than 32"]),
    ("csv-label-two-spellings", lambda d: write_csv(d / "rec.csv", ("rest", "fist", "neutral")), [],
     ["rec.csv", "line", "'neutral'", "'rest'", "one name per gesture"]),
    ("libemg-metadata-newline-include",
     lambda d: write_libemg(d / "sess", ["rest", 'fist\n#include "evil.h"']), [],
     ["metadata.json", "R_0_C_1.csv", "'fist\\n#include \"evil.h\"'"]),
    ("libemg-metadata-two-classes-one-name", lambda d: write_libemg(d / "sess", ["rest", "fist", "Hand Close"]), [],
     ["metadata.json", "classes 1", "2", "'fist'"]),
    ("libemg-metadata-alias-of-rest", lambda d: write_libemg(d / "sess", ["rest", "neutral"]), [],
     ["metadata.json", "classes 0", "1", "'rest'"]),
    ("libemg-metadata-class-renamed",
     lambda d: write_libemg(d / "sess", ["rest", "fist"], renamed={"R_1_C_1.csv": "flexion"}), [],
     ["metadata.json", "class 1 is 'fist' for R_0_C_1.csv but 'flexion' for R_1_C_1.csv"]),
    ("libemg-metadata-empty-name", lambda d: write_libemg(d / "sess", ["rest", " - "]), [],
     ["metadata.json", "R_0_C_1.csv", "is empty"]),
    ("libemg-metadata-null-name", lambda d: write_libemg(d / "sess", ["rest", None]), [],
     ["metadata.json", "class_name", "must be a string", "None"]),
    ("gestures-option-quote", lambda d: write_csv(d / "rec.csv", ("0", "1")), ["--gestures", 'rest,fi"st'],
     ["--gestures", "'fi\"st'", RULE_WORDS]),
    ("gestures-option-newline-error", lambda d: write_csv(d / "rec.csv", ("0", "1")),
     ["--gestures", "rest,fist\n#error boom"], ["--gestures", "'fist\\n#error boom'", "control"]),
    ("gestures-option-alias-twice", lambda d: write_csv(d / "rec.csv"), ["--gestures", "rest,neutral"],
     ["--gestures", "'neutral'", "same gesture as 'rest'"]),
    ("gestures-option-empty-entry", lambda d: write_csv(d / "rec.csv"), ["--gestures", "rest,,fist"],
     ["--gestures", "gesture 2 of 3 is empty"]),
    ("npz-name-twice", lambda d: write_npz(d / "rec.npz", ["rest", "fist", "fist"]), [],
     ["rec.npz", "'fist'", "listed twice"]),
    ("npz-alias-twice", lambda d: write_npz(d / "rec.npz", ["rest", "fist", "power grasp"]), [],
     ["rec.npz", "'fist'", "listed twice"]),
    ("npz-hostile-name", lambda d: write_npz(d / "rec.npz", ["rest", 'fist";\n#include <x>']), [],
     ["rec.npz", "'fist\";\\n#include <x>'"]),
    ("npz-empty-name", lambda d: write_npz(d / "rec.npz", ["rest", ""]), [],
     ["rec.npz", "''", "is empty"]),
]


@pytest.mark.parametrize("make,options,words", [c[1:] for c in TRAIN_CASES], ids=[c[0] for c in TRAIN_CASES])
def test_train_refuses_bad_gesture_names(tmp_path, make, options, words):
    source = make(tmp_path / "data")
    before = snapshot(tmp_path)
    result = run_cli("train", source, "--out", tmp_path / "model", *options, *FAST)
    assert_refused(result, *words, before=before, after=snapshot(tmp_path))


# -- generate and predict: names in model.json and fixed_model.json -------------

@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("names-model")
    source = write_csv(root / "rec.csv")
    result = run_cli("train", source, "--out", root / "model", *FAST)
    assert result.exit_code == 0, result.output
    return root


def _tampered_copy(trained: Path, tmp_path: Path, file: str, gestures: list[object]) -> Path:
    shutil.copytree(trained, tmp_path / "work")
    path = tmp_path / "work" / "model" / file
    doc = json.loads(path.read_text())
    assert len(doc["gestures"]) == len(gestures) == 2
    doc["gestures"] = gestures
    path.write_text(json.dumps(doc, indent=1))
    return tmp_path / "work"


MODEL_CASES = [
    ("model-json-hostile-name", ["rest", "fist*/\n#error boom"], ["model.json", "'fist*/\\n#error boom'"]),
    ("model-json-name-twice", ["rest", "rest"], ["model.json", "'rest'", "listed twice"]),
    ("model-json-alias-twice", ["rest", "neutral"], ["model.json", "'neutral'", "same gesture as 'rest'"]),
    ("model-json-empty-name", ["rest", ""], ["model.json", "''", "is empty"]),
    ("model-json-name-not-text", ["rest", 7], ["model.json", "7", "not text"]),
]


@pytest.mark.parametrize("gestures,words", [c[1:] for c in MODEL_CASES], ids=[c[0] for c in MODEL_CASES])
def test_generate_refuses_bad_names_in_model_json(trained, tmp_path, gestures, words):
    work = _tampered_copy(trained, tmp_path, "model.json", gestures)
    before = snapshot(tmp_path)
    result = run_cli("generate", work / "model", "--out", work / "gen")
    assert_refused(result, *words, before=before, after=snapshot(tmp_path))


FIXED_CASES = [
    ("fixed-model-json-hostile-name", ["rest", 'fi"st??/'], ["fixed_model.json", "'fi\"st??/'"]),
    ("fixed-model-json-name-twice", ["fist", "fist"], ["fixed_model.json", "'fist'", "listed twice"]),
    ("fixed-model-json-empty-name", ["", "fist"], ["fixed_model.json", "''", "is empty"]),
]


@pytest.mark.parametrize("gestures,words", [c[1:] for c in FIXED_CASES], ids=[c[0] for c in FIXED_CASES])
def test_predict_refuses_bad_names_in_fixed_model_json(trained, tmp_path, gestures, words):
    work = _tampered_copy(trained, tmp_path, "generated/fixed_model.json", gestures)
    before = snapshot(tmp_path)
    result = run_cli("predict", work / "model", work / "rec.csv", "--csv", work / "out.csv")
    assert_refused(result, *words, before=before, after=snapshot(tmp_path))
