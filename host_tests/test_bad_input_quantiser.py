"""Bad-input catalogue, quantiser: constants that cannot reach the firmware.

Options and model files whose values the firmware's constants cannot hold
(``--gain``, ``--offset-divisor``, the rest gate, magnitudes, prototypes,
sample rate, the header's limits) are refused with one line naming the
option or the model and the value, before anything is written; a value
that saturates to a decision the model then always takes (always rest, a
scale that never starts) is generated with a warning.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import pytest

from badinput import assert_refused, assert_warned, run_cli, snapshot


# -- train: the options --------------------------------------------------------

TRAIN_CASES = {
    "gain-1e12": (["--gain", "1e12"], ["--gain", "1000000000000.0", "0 to 1000"]),
    "gain-1e308": (["--gain", "1e308"], ["--gain", "1e+308"]),
    "gain-nan": (["--gain", "nan"], ["--gain", "nan"]),
    "gain-inf": (["--gain", "inf"], ["--gain", "inf"]),
    "offset-divisor-1e-300": (["--offset-divisor", "1e-300"], ["--offset-divisor", "1e-300", "0.01 to 1e+06"]),
    "offset-divisor-subnormal": (["--offset-divisor", "5e-324"], ["--offset-divisor", "5e-324"]),
    "offset-divisor-1e308": (["--offset-divisor", "1e308"], ["--offset-divisor", "1e+308"]),
    "offset-divisor-nan": (["--offset-divisor", "nan"], ["--offset-divisor", "nan"]),
}


@pytest.mark.parametrize("case", TRAIN_CASES, ids=list(TRAIN_CASES))
def test_train_refuses_gate_options_the_firmware_cannot_hold(tmp_path, case):
    args, words = TRAIN_CASES[case]
    before = snapshot(tmp_path)
    result = run_cli("train", "--out", tmp_path / "model", "--no-firmware", "--no-cv", *args)
    assert_refused(result, *words, before=before, after=snapshot(tmp_path))


# -- generate: a model.json whose values were changed ------------------------------


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    """model.json of the bundled demo, trained with the paper's gate (its --gain is what these cases vary)."""
    out = tmp_path_factory.mktemp("trained") / "model"
    result = run_cli("train", "--out", out, "--rule", "gain", "--no-firmware", "--no-cv", "--quiet")
    assert result.exit_code == 0, result.output
    return out / "model.json"


def _set(path: str, value):
    """An edit of model.json: set the key at a dotted path (list indices as numbers)."""
    def edit(d):
        keys = path.split(".")
        node = d
        for k in keys[:-1]:
            node = node[int(k)] if isinstance(node, list) else node[k]
        last = keys[-1]
        if isinstance(node, list):
            node[int(last)] = value
        else:
            node[last] = value
    return edit


def _channels(n: int):
    def edit(d):
        d["channels"] = n
        d["prototypes"] = [(row * 3)[:n] for row in d["prototypes"]]
    return edit


def _gestures(n: int):
    def edit(d):
        d["gestures"] = ["rest"] + [f"g{i}" for i in range(1, n)]
        d["gate"]["gesture_magnitude"] = (d["gate"]["gesture_magnitude"] * n)[:n]
        d["prototype_labels"] = [i % n for i in range(len(d["prototypes"]))]
    return edit


def _prototypes(n: int):
    def edit(d):
        rows, labels = d["prototypes"], d["prototype_labels"]
        d["prototypes"] = [rows[i % len(rows)] for i in range(n)]
        d["prototype_labels"] = [labels[i % len(labels)] for i in range(n)]
    return edit


GENERATE_CASES = {
    "model-gain-1e12": (_set("gate.gain", 1e12), [], ["gate.gain", "at most 1000", "1e+12"]),
    "model-offset-divisor-tiny": (_set("gate.offset_divisor", 1e-300), [], ["gate.offset_divisor", "0.01", "1e-300"]),
    "model-rest-magnitude-nan": (_set("gate.rest_magnitude", math.nan), [], ["rest", "nan"]),
    "model-rest-magnitude-1e308": (_set("gate.rest_magnitude", 1e308), [], ["gate.rest_magnitude", "1e+308"]),
    "model-gesture-magnitude-1e300": (_set("gate.gesture_magnitude.1", 1e300), [],
                                      ["gate.gesture_magnitude[1]", "1e+300"]),
    "model-prototype-1e12": (_set("prototypes.0.0", 1e12), [], ["prototypes[0][0]", "1e+12"]),
    "model-sample-rate-200.5": (_set("filter.sample_rate", 200.5), [], ["sample rate", "200.5 Hz", "whole number"]),
    "model-sample-rate-20000": (_set("filter.sample_rate", 20000.0), [], ["20000 Hz", "10000 times"]),
    "model-cutoff-1e-4-hz": (_set("filter.cutoff_hz", 1e-4), [], ["cut-off 0.0001 Hz", "10000 times"]),
    "model-17-channels": (_channels(17), [], ["channels", "1..16", "17"]),
    "model-256-gestures": (_gestures(256), [], ["gestures", "at most 255", "256"]),
    "model-65535-prototypes": (_prototypes(65535), [], ["prototypes", "at most 65534", "65535"]),
}


@pytest.mark.parametrize("case", GENERATE_CASES, ids=list(GENERATE_CASES))
def test_generate_refuses_a_model_the_firmware_cannot_hold(tmp_path, trained, case):
    edit, extra, words = GENERATE_CASES[case]
    model_dir = tmp_path / "model"
    model_dir.mkdir()
    d = json.loads(trained.read_text())
    edit(d)
    (model_dir / "model.json").write_text(json.dumps(d))
    before = snapshot(tmp_path)
    result = run_cli("generate", model_dir, "--out", tmp_path / "gen", *extra)
    assert_refused(result, str(model_dir), *words, before=before, after=snapshot(tmp_path))


def test_generate_warns_when_the_gate_always_rests(tmp_path, trained):
    """A threshold above every possible magnitude saturates: always rest, said once, C still agrees."""
    model_dir = tmp_path / "model"
    model_dir.mkdir()
    d = json.loads(trained.read_text())
    d["gate"]["rest_magnitude"] = 5000.0  # x gain 2.5: far above the filter's largest envelope (~133)
    d["gate"].pop("threshold", None)  # derived fields: model.json refuses stale copies
    d["gate"].pop("offset", None)
    (model_dir / "model.json").write_text(json.dumps(d))
    result = run_cli("generate", model_dir, "--out", tmp_path / "gen")
    assert_warned(result, "--gain", "always outputs rest")
    assert_warned(result, "--offset-divisor", "scale is always 0")
    fixed = json.loads((tmp_path / "gen" / "fixed_model.json").read_text())
    assert fixed["gate_sum"] == 8 * fixed["envelope_max"] + 1
    assert fixed["offset_q23"] == fixed["envelope_max"] + 1


def test_train_warns_when_a_legal_gain_makes_the_gate_always_rest(tmp_path):
    result = run_cli("train", "--out", tmp_path / "model", "--rule", "gain", "--no-firmware", "--no-cv",
                     "--gain", "1000")
    assert_warned(result, "--gain 1000", "always outputs rest")
    shutil.rmtree(tmp_path / "model")
