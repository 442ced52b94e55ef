"""Bad-input catalogue, options: absurd and extreme option values, and CV that cannot run.

Every refused option gets one error line naming the option, the value and
(where there is one) the limit, exit 2, and nothing on disk: ``--out`` (or
``--json``) does not exist afterwards and its parent is unchanged. Values
that need no data are refused before the recording is read; values whose
cost depends on the data (presentations, distance evaluations, prototypes
per gesture, k against the training folds) once the frames are counted and
before the reduction allocates anything.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from badinput import assert_refused, assert_warned, run_cli, snapshot
from myogen.limits import MAX_PRESENTATIONS, MAX_PROTOTYPES, MAX_SEED

TRAIN = ["--no-firmware", "--quiet"]

# (id, options, words the error line must contain)
STATIC = [
    ("iterations-1e12", ["--iterations", 10**12], ["--iterations", str(10**12), str(MAX_PRESENTATIONS)]),
    ("iterations-negative", ["--iterations", -5], ["--iterations", "-5"]),
    ("iterations-sample-unit-1e9", ["--iteration-unit", "sample", "--iterations", 10**9],
     ["--iterations", str(10**9), str(MAX_PRESENTATIONS)]),
    ("prototypes-1e9", ["--prototypes", 10**9], ["--prototypes", str(10**9), str(MAX_PROTOTYPES), "uint16_t"]),
    ("prototypes-firmware-limit-plus-one", ["--prototypes", MAX_PROTOTYPES + 1],
     ["--prototypes", str(MAX_PROTOTYPES + 1), str(MAX_PROTOTYPES)]),
    ("feature-rate-1e308", ["--feature-rate", "1e308"], ["--feature-rate", "1e+308", "10000"]),
    ("feature-rate-subnormal", ["--feature-rate", "5e-324"], ["--feature-rate", "5e-324", "0.01"]),
    ("feature-rate-nan", ["--feature-rate", "nan"], ["--feature-rate", "nan"]),
    ("settle-1e308", ["--settle", "1e308"], ["--settle", "1e+308", "60"]),
    ("settle-inf", ["--settle", "inf"], ["--settle", "inf"]),
    ("settle-nan", ["--settle", "nan"], ["--settle", "nan"]),
    ("learning-rate-subnormal", ["--learning-rate", "1e-320"], ["--learning-rate", "1e-320", "1e-09"]),
    ("learning-rate-nan", ["--learning-rate", "nan"], ["--learning-rate", "nan"]),
    ("seed-negative", ["--seed", -1], ["--seed", "-1"]),
    ("seed-2-pow-70", ["--seed", 2**70], ["--seed", str(2**70), str(MAX_SEED)]),
    ("gain-nan", ["--gain", "nan"], ["--gain", "nan"]),
    ("gain-inf", ["--gain", "inf"], ["--gain", "inf"]),
    ("offset-divisor-nan", ["--offset-divisor", "nan"], ["--offset-divisor", "nan"]),
    ("offset-divisor-inf", ["--offset-divisor", "inf"], ["--offset-divisor", "inf"]),
]

# refused once the frames are counted (the bundled demo: 6 gestures, ~16 000 training frames)
COSTLY = [
    ("iterations-cost-presentations", ["--iterations", 10**7], ["--iterations", str(10**7), "presentations"]),
    ("prototypes-cost-distance-evaluations", ["--prototypes", 60000],
     ["--prototypes", "60000", "distance evaluations"]),
    ("prototypes-more-than-a-gesture-has", ["--prototypes", 60000, "--iterations", 1],
     ["--prototypes", "60000", "gesture", "training frame"]),
    ("settle-empties-every-gesture", ["--settle", 30], ["--settle", "30", "gesture", "no frames left"]),
    ("reduction-none-beyond-firmware-prototypes", ["--reduction", "none", "--feature-rate", 200, "--settle", 0],
     ["--reduction none", "training frames", str(MAX_PROTOTYPES)]),
    ("feature-rate-empties-a-gesture", ["--feature-rate", "0.01"], ["--feature-rate", "0.01", "gesture"]),
]


@pytest.mark.parametrize("options,words", [c[1:] for c in STATIC], ids=[c[0] for c in STATIC])
def test_train_refuses_before_reading_data(tmp_path, monkeypatch, options, words):
    import myogen.importers as importers

    def never(*a, **k):
        raise AssertionError("the data was read before the option was checked")

    monkeypatch.setattr(importers, "load_sources", never)
    out = tmp_path / "model"
    before = snapshot(tmp_path)
    result = run_cli("train", "--out", out, *TRAIN, *options)
    assert_refused(result, *words, before=before, after=snapshot(tmp_path))
    assert not out.exists()


@pytest.mark.parametrize("options,words", [c[1:] for c in COSTLY], ids=[c[0] for c in COSTLY])
def test_train_refuses_by_cost_before_allocating(tmp_path, monkeypatch, options, words):
    import myogen.reduction as reduction

    def never(*a, **k):
        raise AssertionError("the reduction started before its cost was checked")

    monkeypatch.setattr(reduction, "presentation_order", never)
    out = tmp_path / "model"
    before = snapshot(tmp_path)
    result = run_cli("train", "--out", out, *TRAIN, *options)
    assert_refused(result, *words, before=before, after=snapshot(tmp_path))
    assert not out.exists()


def _csv(path, parts, seed=0):
    """parts: (gesture, amplitude, repetition, frames) stretches, in order."""
    rng = np.random.default_rng(seed)
    rows = [[*rng.integers(-amp, amp + 1, 8), label, rep] for label, amp, rep, n in parts for _ in range(n)]
    path.write_text("c0,c1,c2,c3,c4,c5,c6,c7,label,repetition\n"
                    + "\n".join(",".join(str(v) for v in r) for r in rows) + "\n")
    return path


ONE_REPETITION = [("rest", 3, 0, 400), ("fist", 60, 0, 400)]
# rest in repetition 1 lasts 0.3 s: the 0.5 s settle trim empties it
SHORT_REST = [("rest", 3, 0, 400), ("fist", 60, 0, 400), ("rest", 3, 1, 60), ("fist", 60, 1, 400)]

EVALUATE = [
    ("evaluate-k-1e12", None, ["--k", 10**12], ["--k", str(10**12)]),
    ("evaluate-k-beyond-smallest-training-fold", None, ["--methods", "knn", "--k", 100000],
     ["--k", "100000", "smallest training fold"]),
    ("evaluate-one-repetition", ONE_REPETITION, [], ["no leave-one-repetition-out fold", "repetition 0",
                                                     "only one"]),
    ("evaluate-every-fold-lacks-a-gesture", [("rest", 3, 0, 400), ("fist", 60, 1, 400)], [],
     ["no leave-one-repetition-out fold", "'rest' was recorded only in repetition 0", "1 more"]),
]


@pytest.mark.parametrize("parts,options,words", [c[1:] for c in EVALUATE], ids=[c[0] for c in EVALUATE])
def test_evaluate_refuses_and_writes_no_json(tmp_path, parts, options, words):
    sources = [_csv(tmp_path / "rec.csv", parts)] if parts else []
    js = tmp_path / "r.json"
    before = snapshot(tmp_path)
    result = run_cli("evaluate", *sources, "--methods", "knn,dsm-knn", "--json", js, "--quiet", *options)
    assert_refused(result, *words, before=before, after=snapshot(tmp_path))
    assert not js.exists()


def test_train_with_one_repetition_warns_and_trains_without_cv(tmp_path):
    """The CV step's requirement is its own: train says it cannot cross-validate, and trains."""
    src = _csv(tmp_path / "rec.csv", ONE_REPETITION)
    result = run_cli("train", src, "--out", tmp_path / "m", *TRAIN)
    assert_warned(result, "without cross-validation", "repetition 0")
    assert (tmp_path / "m" / "model.json").is_file()
    assert "cross-validated" not in result.output


def test_train_no_cv_with_one_repetition_is_silent(tmp_path):
    src = _csv(tmp_path / "rec.csv", ONE_REPETITION)
    result = run_cli("train", src, "--out", tmp_path / "m", *TRAIN, "--no-cv")
    assert result.exit_code == 0, result.output
    assert "warning" not in result.output and "repetition" not in result.output
    assert (tmp_path / "m" / "model.json").is_file()


def test_train_skips_the_fold_the_settle_trim_emptied(tmp_path):
    src = _csv(tmp_path / "rec.csv", SHORT_REST)
    result = run_cli("train", src, "--out", tmp_path / "m", *TRAIN)
    assert_warned(result, "fold 1 (repetition 0) skipped", "no 'rest' frames", "0.5 s settle trim")
    assert "fold 2" not in result.output and "cross-validated (1 folds" in result.output
    evaluation = json.loads((tmp_path / "m" / "model.json").read_text())["evaluation"]
    assert evaluation["folds"] == 1 and [f["repetition"] for f in evaluation["skipped_folds"]] == [0]
    assert "'rest'" in evaluation["skipped_folds"][0]["reason"]


def test_evaluate_json_records_the_skipped_folds(tmp_path):
    src = _csv(tmp_path / "rec.csv", SHORT_REST)
    result = run_cli("evaluate", src, "--methods", "knn,rr", "--json", tmp_path / "r.json", "--quiet")
    assert_warned(result, "fold 1 (repetition 0) skipped")
    data = json.loads((tmp_path / "r.json").read_text())
    assert data["folds"] == 1 and data["skipped_folds"][0]["fold"] == 1
    assert [f["repetition"] for f in data["methods"]["knn"]["folds"]] == [1]


def test_train_with_no_usable_fold_records_why_in_the_model(tmp_path):
    src = _csv(tmp_path / "rec.csv", [("rest", 3, 0, 400), ("fist", 60, 1, 400)])
    result = run_cli("train", src, "--out", tmp_path / "m", *TRAIN)
    assert_warned(result, "no leave-one-repetition-out fold can be scored", "without cross-validation")
    evaluation = json.loads((tmp_path / "m" / "model.json").read_text())["evaluation"]
    assert evaluation["folds"] == 0 and len(evaluation["skipped_folds"]) == 2


def test_help_states_the_limits():
    from myogen.limits import MAX_K, MAX_REDUCTION_WORK, MAX_SETTLE_S, MIN_FEATURE_RATE_HZ, MIN_LEARNING_RATE

    train = " ".join(run_cli("train", "--help").output.split())
    for text in (f"0 to {MAX_SETTLE_S:g} s", f"{MIN_FEATURE_RATE_HZ:g} to", f"at most {MAX_PROTOTYPES}",
                 f"1 to {MAX_PRESENTATIONS:.0e}", f"{MAX_REDUCTION_WORK:.0e} distance evaluations",
                 f"{MIN_LEARNING_RATE:g} to below 1", f"0 to {MAX_SEED}"):
        assert text in train, text
    assert f"1 to {MAX_K:.0e}" in " ".join(run_cli("evaluate", "--help").output.split())
