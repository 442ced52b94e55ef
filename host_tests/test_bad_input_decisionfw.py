"""Bad-input catalogue, the learned rest decision's fields in model.json and fixed_model.json.

A model trained on the demo is given per-gesture thresholds (as the
decision rules write them) and regenerated; then one field is damaged and
``predict`` / ``verify`` must refuse it cleanly (exit 2, one line naming
the file and the field, nothing written).
"""

from __future__ import annotations

import json
import shutil

import pytest

from badinput import assert_refused, run_cli, snapshot
from myogen.importers import demo_path

THRESHOLDS = [0.0, 4.0, 6.0, 8.0, 10.0, 12.0]


def _edit_json(path, change):
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data, indent=1))


@pytest.fixture(scope="module")
def learned(tmp_path_factory):
    """The demo model with a per-gesture rest decision and its generated C (an ACCEPT_SUM table)."""
    out = tmp_path_factory.mktemp("learned") / "model"
    result = run_cli("train", "--out", out, "--quiet", "--no-cv", "--no-firmware")
    assert result.exit_code == 0, result.output
    _edit_json(out / "model.json", lambda d: d["gate"].update(rule="per_gesture", thresholds=THRESHOLDS))
    result = run_cli("generate", out, "--out", out / "generated", "--force")
    assert result.exit_code == 0, result.output
    assert "accept_sum" in json.loads((out / "generated" / "fixed_model.json").read_text())
    return out


@pytest.fixture
def model(learned, tmp_path):
    return shutil.copytree(learned, tmp_path / "model")


def test_the_learned_model_is_accepted(model, tmp_path):
    result = run_cli("verify", model, demo_path(), "--no-qemu", "--quiet")
    assert result.exit_code == 0, result.output


def _gate(key, value):
    return lambda d: d["gate"].__setitem__(key, value)


def _thresholds(i, value):
    return lambda d: d["gate"]["thresholds"].__setitem__(i, value)


MODEL_CASES = [
    ("model-rule-unknown", _gate("rule", "vote"), ["model.json", "gate.rule", "one of", "vote"]),
    ("model-rule-number", _gate("rule", 2), ["model.json", "gate.rule", "string"]),
    ("model-thresholds-short", lambda d: d["gate"]["thresholds"].pop(), ["model.json", "gate.thresholds", "6 entries"]),
    ("model-thresholds-not-array", _gate("thresholds", 5.0), ["model.json", "gate.thresholds", "array"]),
    ("model-threshold-negative", _thresholds(2, -1.0), ["model.json", "gate.thresholds[2]", "at least 0"]),
    ("model-threshold-infinite", _thresholds(3, float("inf")), ["model.json", "gate.thresholds[3]", "finite"]),
    ("model-threshold-huge", _thresholds(4, 1e9), ["model.json", "gate.thresholds[4]", "at most"]),
    ("model-threshold-string", _thresholds(1, "4"), ["model.json", "gate.thresholds[1]", "number"]),
]


@pytest.mark.parametrize("change,words", [c[1:] for c in MODEL_CASES], ids=[c[0] for c in MODEL_CASES])
def test_damaged_decision_in_model_json_is_refused(model, tmp_path, change, words):
    _edit_json(model / "model.json", change)
    before = snapshot(tmp_path)
    result = run_cli("predict", model, demo_path(), "--csv", tmp_path / "out.csv", "--quiet")
    assert_refused(result, *words, before=before, after=snapshot(tmp_path))


def _accept(i, value):
    return lambda d: d["accept_sum"].__setitem__(i, value)


FIXED_CASES = [
    ("fixed-accept-sum-short", lambda d: d["accept_sum"].pop(), ["fixed_model.json", "accept_sum", "6 entries"]),
    ("fixed-accept-sum-rest-entry", _accept(0, 0), ["fixed_model.json", "accept_sum[0]", "lowest envelope sum"]),
    ("fixed-accept-sum-beyond-sums", _accept(3, 1 << 40), ["fixed_model.json", "accept_sum[3]", "outside"]),
    ("fixed-accept-sum-beyond-int64", _accept(3, 1 << 64), ["fixed_model.json", "accept_sum[3]", "integer"]),
    ("fixed-gate-sum-not-floor", lambda d: d.__setitem__("gate_sum", d["gate_sum"] - 1),
     ["fixed_model.json", "gate_sum", "lowest gesture entry"]),
    ("fixed-accept-sum-all-equal", lambda d: d.__setitem__("accept_sum", [d["accept_sum"][0]] + [d["gate_sum"]] * 5),
     ["fixed_model.json", "accept_sum", "no table"]),
]


@pytest.mark.parametrize("change,words", [c[1:] for c in FIXED_CASES], ids=[c[0] for c in FIXED_CASES])
def test_damaged_table_in_fixed_model_json_is_refused(model, tmp_path, change, words):
    _edit_json(model / "generated" / "fixed_model.json", change)
    before = snapshot(tmp_path)
    result = run_cli("verify", model, demo_path(), "--no-qemu", "--quiet")
    assert_refused(result, *words, before=before, after=snapshot(tmp_path))
