"""Bad-input catalogue, model files: malformed model.json / fixed_model.json and stale artefacts.

Each case takes a trained model directory, damages one thing a user (or a
careless copy) could damage, runs ``predict`` or ``verify`` and asserts the
clean refusal of :mod:`badinput`: exit 2, one line naming the file and the
field or the stale artefact, no traceback, nothing on disk changed.
"""

from __future__ import annotations

import json
import os
import shutil

import pytest

from badinput import assert_refused, run_cli, snapshot
from myogen.firmware import BUILD_TOOLS, missing_tools
from myogen.importers import demo_path

_MISSING_BUILD = missing_tools(BUILD_TOOLS)
needs_toolchain = pytest.mark.skipif(bool(_MISSING_BUILD), reason="missing on PATH: " + ", ".join(_MISSING_BUILD))


def _train(out, *args):
    firmware = [] if not _MISSING_BUILD else ["--no-firmware"]
    result = run_cli("train", "--out", out, "--quiet", "--no-cv", *firmware, *args)
    assert result.exit_code == 0, result.output
    return out


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    """Model A (the demo defaults) and model B (another seed and size), with firmware when possible."""
    root = tmp_path_factory.mktemp("models")
    return _train(root / "a"), _train(root / "b", "--seed", "1", "--prototypes", "12")


@pytest.fixture
def model(models, tmp_path):
    """A private copy of model A to damage."""
    return shutil.copytree(models[0], tmp_path / "model")


def _edit_json(path, change):
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data, indent=1))


def _set(*keys_and_value):
    *keys, value = keys_and_value

    def change(d):
        for k in keys[:-1]:
            d = d[k]
        d[keys[-1]] = value
    return change


def _delete(key):
    return lambda d: d.pop(key)


def _predict(model, tmp_path):
    return run_cli("predict", model, demo_path(), "--csv", tmp_path / "out.csv", "--quiet")


# -- model.json: damaged contents ----------------------------------------------
MODEL_JSON_CASES = [
    # id, change to the parsed model.json, words of the error
    ("model-missing-gestures", _delete("gestures"), ["model.json", "'gestures'", "missing"]),
    ("model-prototype-row-short", lambda d: d["prototypes"][2].pop(), ["model.json", "prototypes[2]", "8 entries"]),
    ("model-prototypes-not-array", _set("prototypes", "many"), ["model.json", "'prototypes'", "array"]),
    ("model-prototype-nan", lambda d: d["prototypes"][1].__setitem__(3, float("nan")),
     ["model.json", "prototypes[1][3]", "finite"]),
    ("model-prototype-1e308", lambda d: d["prototypes"][0].__setitem__(0, 1e308),
     ["model.json", "prototypes[0][0]", "at most"]),
    ("model-gain-infinity", _set("gate", "gain", float("inf")), ["model.json", "gate.gain", "finite"]),
    ("model-label-out-of-range", lambda d: d["prototype_labels"].__setitem__(0, 6),
     ["model.json", "prototype_labels[0]", "0..5"]),
    ("model-rest-index-out-of-range", _set("gate", "rest_index", 9), ["model.json", "gate.rest_index", "0..5"]),
    ("model-channels-negative", _set("channels", -3), ["model.json", "'channels'", "1..16"]),
    ("model-channels-boolean", _set("channels", True), ["model.json", "'channels'", "boolean"]),
    ("model-unknown-metric", _set("metric", "cosine"), ["model.json", "'metric'", "cosine"]),
    ("model-unknown-normalisation", _set("normalization", "zscore"), ["model.json", "'normalization'", "zscore"]),
    ("model-negative-gate", _set("gate", "gain", -2.5), ["model.json", "gate.gain", "at least 0"]),
    ("model-threshold-edited", _set("gate", "threshold", 1.0), ["model.json", "gate.threshold", "edited"]),
    ("model-magnitudes-short", lambda d: d["gate"]["gesture_magnitude"].pop(),
     ["model.json", "gate.gesture_magnitude", "6 entries"]),
    ("model-cutoff-above-nyquist", _set("filter", "cutoff_hz", 150.0), ["model.json", "'filter'", "half the sample rate"]),
    ("model-filter-order-4", _set("filter", "order", 4), ["model.json", "filter.order", "2..2"]),
    ("model-newer-format", _set("format_version", 99), ["model.json", "newer"]),
    ("model-gestures-not-array", _set("gestures", "rest,fist"), ["model.json", "'gestures'", "array"]),
    ("model-parameters-not-object", _set("parameters", [1, 2]), ["model.json", "'parameters'", "object"]),
    ("model-65535-prototypes", lambda d: d.update(prototypes=[[0.0] * 8] * 65535, prototype_labels=[0] * 65535),
     ["model.json", "'prototypes'", "at most 65534"]),
    ("model-sample-rate-zero", _set("filter", "sample_rate", 0), ["model.json", "filter.sample_rate", "greater than 0"]),
    ("model-labels-boolean", lambda d: d["prototype_labels"].__setitem__(1, True),
     ["model.json", "prototype_labels[1]", "boolean"]),
]


@pytest.mark.parametrize("change,words", [c[1:] for c in MODEL_JSON_CASES], ids=[c[0] for c in MODEL_JSON_CASES])
def test_damaged_model_json_is_refused(model, tmp_path, change, words):
    _edit_json(model / "model.json", change)
    before = snapshot(tmp_path)
    assert_refused(_predict(model, tmp_path), *words, before=before, after=snapshot(tmp_path))


# -- model.json: not a model at all ----------------------------------------------
def _sparse_gigabyte(path):
    with open(path, "wb") as fh:
        fh.truncate(1 << 30)  # a hole: no disk used


MODEL_FILE_CASES = [
    ("model-truncated-json", lambda p: p.write_text(p.read_text()[:500]), ["model.json", "cannot read"]),
    ("model-top-level-array", lambda p: p.write_text("[1, 2, 3]"), ["model.json", "top level", "array"]),
    ("model-binary-junk", lambda p: p.write_bytes(os.urandom(64) + b"\xff\xfe"), ["model.json", "cannot read"]),
    ("model-nested-too-deeply", lambda p: p.write_text("[" * 100_000), ["model.json", "nested too deeply"]),
    ("model-integer-of-5000-digits", lambda p: p.write_text('{"channels": ' + "9" * 5000 + "}"),
     ["model.json", "cannot read"]),
    ("model-one-gigabyte", _sparse_gigabyte, ["model.json", "too large"]),
]


@pytest.mark.parametrize("damage,words", [c[1:] for c in MODEL_FILE_CASES], ids=[c[0] for c in MODEL_FILE_CASES])
def test_model_json_that_is_not_a_model_is_refused(model, tmp_path, damage, words):
    damage(model / "model.json")
    before = snapshot(tmp_path)
    assert_refused(_predict(model, tmp_path), *words, before=before, after=snapshot(tmp_path))


# -- fixed_model.json --------------------------------------------------------------
def _prototype_beyond_vmax(d):
    d["prototypes"][0][0] = d["vmax"] + 1


def _unstable_filter(d):
    d["coefficients"][3] = 2**31 - 1  # -a1 ~ 2: a pole outside the unit circle
    d["coefficients"][4] = 0


FIXED_JSON_CASES = [
    ("fixed-prototype-beyond-vmax", _prototype_beyond_vmax, ["fixed_model.json", "prototypes[0]", "feature range"]),
    ("fixed-coefficient-beyond-int32", lambda d: d["coefficients"].__setitem__(0, 2**31),
     ["fixed_model.json", "coefficients[0]", "2147483647"]),
    ("fixed-gesture-index-out-of-range", lambda d: d["prototype_gesture"].__setitem__(0, 200),
     ["fixed_model.json", "prototype_gesture[0]", "only 6 gestures"]),
    ("fixed-accumulator-48-bits", _set("accumulator_bits", 48), ["fixed_model.json", "accumulator_bits", "32 or 64"]),
    ("fixed-distance-bound-edited", lambda d: d.__setitem__("distance_bound", d["distance_bound"] // 2),
     ["fixed_model.json", "distance_bound"]),
    ("fixed-scale-recip-negative", lambda d: d["scale_recip"].__setitem__(1, -5),
     ["fixed_model.json", "scale_recip[1]", "0..4294967295"]),
    ("fixed-missing-vmax", _delete("vmax"), ["fixed_model.json", "'vmax'", "missing"]),
    ("fixed-unstable-filter", _unstable_filter, ["fixed_model.json", "coefficients", "stable"]),
    ("fixed-gate-boolean-as-int", _set("gate_enabled", 1), ["fixed_model.json", "gate_enabled", "true or false"]),
    ("fixed-shift-as-string", _set("feature_shift", "17"), ["fixed_model.json", "feature_shift", "string"]),
]


FIXED_FILE_CASES = [
    ("fixed-truncated-json", lambda p: p.write_text(p.read_text()[:300]), ["fixed_model.json", "cannot read"]),
    ("fixed-top-level-string", lambda p: p.write_text('"fixed"'), ["fixed_model.json", "top level", "string"]),
    ("fixed-one-gigabyte", _sparse_gigabyte, ["fixed_model.json", "too large"]),
]


@pytest.mark.parametrize("damage,words", [c[1:] for c in FIXED_FILE_CASES], ids=[c[0] for c in FIXED_FILE_CASES])
def test_fixed_model_json_that_is_not_a_model_is_refused(model, tmp_path, damage, words):
    damage(model / "generated" / "fixed_model.json")
    before = snapshot(tmp_path)
    assert_refused(_predict(model, tmp_path), *words, before=before, after=snapshot(tmp_path))


@pytest.mark.parametrize("change,words", [c[1:] for c in FIXED_JSON_CASES], ids=[c[0] for c in FIXED_JSON_CASES])
def test_damaged_fixed_model_json_is_refused(model, tmp_path, change, words):
    _edit_json(model / "generated" / "fixed_model.json", change)
    before = snapshot(tmp_path)
    result = run_cli("verify", model, demo_path(), "--no-qemu", "--quiet")
    assert_refused(result, *words, before=before, after=snapshot(tmp_path))


# -- stale artefacts -----------------------------------------------------------------
def test_fixed_model_json_of_another_model_is_refused(models, model, tmp_path):
    shutil.copy(models[1] / "generated" / "fixed_model.json", model / "generated" / "fixed_model.json")
    before = snapshot(tmp_path)
    assert_refused(_predict(model, tmp_path), "fixed_model.json", "generated from another model",
                   "myogen generate", before=before, after=snapshot(tmp_path))


def test_generated_dir_of_another_model_is_refused(models, model, tmp_path):
    """A whole generated/ copied from another model: the first file checked names it."""
    shutil.rmtree(model / "generated")
    shutil.copytree(models[1] / "generated", model / "generated")
    before = snapshot(tmp_path)
    result = run_cli("verify", model, demo_path(), "--no-qemu", "--quiet")
    assert_refused(result, "generated from another model", "myogen generate", before=before, after=snapshot(tmp_path))


def test_hand_edited_fixed_model_json_is_refused_before_false_mismatches(model, tmp_path):
    """A prototype edited inside its range passes the field checks but no longer matches the C."""
    def nudge(d):
        row = d["prototypes"][0]
        row[0] = row[0] + 1 if row[0] < d["vmax"] else row[0] - 1
    _edit_json(model / "generated" / "fixed_model.json", nudge)
    before = snapshot(tmp_path)
    result = run_cli("verify", model, demo_path(), "--no-qemu", "--quiet")
    assert_refused(result, "myogen_model.h", "another fixed-point model", "fixed_model.json",
                   before=before, after=snapshot(tmp_path))


def test_header_of_another_model_is_refused(models, model, tmp_path):
    shutil.copy(models[1] / "generated" / "myogen_model.h", model / "generated" / "myogen_model.h")
    before = snapshot(tmp_path)
    result = run_cli("verify", model, demo_path(), "--no-qemu", "--quiet")
    assert_refused(result, "myogen_model.h", "generated from another model", before=before, after=snapshot(tmp_path))


def test_model_json_retrained_under_old_artefacts_is_refused(models, model, tmp_path):
    """model.json replaced by another model's: everything generated is now stale."""
    shutil.copy(models[1] / "model.json", model / "model.json")
    before = snapshot(tmp_path)
    assert_refused(_predict(model, tmp_path), "fixed_model.json", "another model", before=before,
                   after=snapshot(tmp_path))


def test_model_json_edited_after_generation_is_refused(model, tmp_path):
    """A valid edit of model.json (a prototype moved) leaves generated/ and firmware/ behind."""
    _edit_json(model / "model.json", lambda d: d["prototypes"][0].__setitem__(0, d["prototypes"][0][0] + 0.5))
    before = snapshot(tmp_path)
    assert_refused(_predict(model, tmp_path), "fixed_model.json", "generated from another model",
                   before=before, after=snapshot(tmp_path))


@needs_toolchain
def test_firmware_image_of_another_model_is_refused(models, model, tmp_path):
    shutil.copy(models[1] / "firmware" / "myogen-qemu.elf", model / "firmware" / "myogen-qemu.elf")
    before = snapshot(tmp_path)
    result = run_cli("verify", model, demo_path(), "--quiet")
    assert_refused(result, "myogen-qemu.elf", "built from another model", "myogen build",
                   before=before, after=snapshot(tmp_path))


@needs_toolchain
def test_firmware_image_without_model_id_is_refused(model, tmp_path):
    """An image from before model ids (or not a myogen image): its id is blanked out here."""
    elf = model / "firmware" / "myogen-mk22.elf"
    data = elf.read_bytes()
    elf.write_bytes(data.replace(b"myogen-model-id:", b"\0" * len(b"myogen-model-id:")))
    before = snapshot(tmp_path)
    assert_refused(_predict(model, tmp_path), "myogen-mk22.elf", "no model id", before=before,
                   after=snapshot(tmp_path))


@needs_toolchain
def test_firmware_image_of_another_accumulator_is_refused(model, tmp_path):
    """generated/ regenerated with a 64-bit accumulator, the image not rebuilt: same model, other integers."""
    from myogen.codegen import write_generated
    from myogen.model import load_model
    from myogen.quantize import quantize

    write_generated(quantize(load_model(model), 64), model / "generated")
    before = snapshot(tmp_path)
    result = run_cli("verify", model, demo_path(), "--quiet")
    assert_refused(result, "myogen-qemu.elf", "another fixed-point model", "myogen build",
                   before=before, after=snapshot(tmp_path))
