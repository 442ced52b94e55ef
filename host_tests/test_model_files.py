"""model.json and fixed_model.json: round trips, paths, model ids, and property tests of loading.

* every model the pipeline and the quantiser write is read back unchanged;
* model.json and the model id do not depend on where the data was (no
  absolute paths stored; the same data in two folders gives the same bytes);
* the generated header and the image carry the ids that ``verify`` checks;
* hypothesis: random bytes and randomly damaged real documents give either
  a DataError or a valid model, and a damaged fixed_model.json that is
  accepted generates C that compiles and is bit-exact with the reference.
"""

from __future__ import annotations

import copy
import json
import math
import re
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from badinput import run_cli
from myogen.artefacts import read_fixed_model
from myogen.codegen import render, write_generated
from myogen.errors import DataError, MyogenError
from myogen.firmware import BUILD_TOOLS, missing_tools
from myogen.fixed_validation import INT_RANGES
from myogen.importers import demo_path, load
from myogen.model import Model, load_model
from myogen.pipeline import TrainingConfig, extract_features, fit_model
from myogen.quantize import FixedModel, quantize
from myogen.reference import predict_stream
from synthetic import make_model, make_stream

FAST = ("--quiet", "--no-cv", "--no-firmware")
_MISSING_BUILD = missing_tools(BUILD_TOOLS)


@pytest.fixture(scope="module")
def demo_features():
    return extract_features(load(demo_path()), TrainingConfig())


@pytest.fixture(scope="module")
def trained(demo_features) -> Model:
    return fit_model(demo_features, TrainingConfig(), {"sources": ["demo.npz"], "files": ["demo.npz"]})


# -- round trips ---------------------------------------------------------------------
@pytest.mark.parametrize("normalization", ["none", "l1", "l2", "max"])
@pytest.mark.parametrize("metric", ["euclidean", "manhattan", "chebyshev"])
def test_every_written_model_reads_back_unchanged(demo_features, normalization, metric):
    config = TrainingConfig(normalize=normalization, metric=metric)
    model = fit_model(demo_features, config)
    back = Model.from_dict(json.loads(model.to_json()), where="model.json")
    assert back.to_json() == model.to_json() and back.content_hash() == model.content_hash()
    for bits in (None, 64):
        fixed = quantize(model, bits)
        assert FixedModel.from_dict(json.loads(fixed.to_json()), where="fixed_model.json") == fixed


@pytest.mark.parametrize("seed,kwargs", [(0, {}), (1, {"n_prototypes": 40, "metric": "manhattan"}),
                                         (2, {"gain": 0.0}), (3, {"normalization": "l2", "ties": True}),
                                         (4, {"gestures": ("flexion", "extension")})])
def test_synthetic_quantised_models_read_back(seed, kwargs):
    fixed = quantize(make_model(seed, **kwargs))
    assert FixedModel.from_dict(json.loads(fixed.to_json())) == fixed


def test_a_fixed_model_of_other_sample_rates_reads_back():
    from dataclasses import replace

    from myogen.envelope import LowpassDesign

    for rate in (100.0, 1000.0, 2000.0):
        fixed = quantize(replace(make_model(5), design=LowpassDesign(rate)))
        assert FixedModel.from_dict(json.loads(fixed.to_json())) == fixed


@pytest.mark.parametrize("kwargs,words", [
    ({"sample_rate": float("nan")}, "finite"), ({"sample_rate": -200.0}, "positive"),
    ({"sample_rate": 200.0, "cutoff_hz": 100.0}, "half the sample rate"),
    ({"sample_rate": 200.0, "cutoff_hz": float("inf")}, "finite"),
    ({"sample_rate": 200.0, "order": 4}, "order must be 2"), ({"sample_rate": 200.0, "order": True}, "order"),
    ({"sample_rate": "200"}, "finite number"),
])
def test_impossible_filters_are_refused(kwargs, words):
    from myogen.envelope import LowpassDesign
    from myogen.errors import ParameterError

    with pytest.raises(ParameterError, match=words):
        LowpassDesign(**kwargs)


def test_filter_beyond_the_representable_ratio_is_refused():
    from myogen.envelope import MAX_RATE_PER_CUTOFF, LowpassDesign
    from myogen.errors import ParameterError

    LowpassDesign(MAX_RATE_PER_CUTOFF)
    with pytest.raises(ParameterError, match="too low"):
        LowpassDesign(MAX_RATE_PER_CUTOFF * 1.5)


def test_subnormal_and_zero_prototype_values_are_numbers_like_any_other(trained):
    doc = json.loads(trained.to_json())
    doc["prototypes"][0][:3] = [5e-324, -0.0, 2.2250738585072014e-308]
    model = Model.from_dict(doc, where="model.json")
    assert quantize(model).prototypes[0][:3] == (0, 0, 0)


@dataclass(frozen=True)
class _FixedModelWithNewFields(FixedModel):
    """What another change may add to FixedModel: the reader checks new fields by their declared types."""

    frame_budget: int = 200
    taps: tuple[int, ...] = ()
    label: str = ""


@pytest.mark.parametrize("field,value,words", [
    ("frame_budget", 2**40, "integer in -2147483648..2147483647"),
    ("frame_budget", True, "boolean"),
    ("taps", [1, 2, "3"], "taps[2]"),
    ("taps", 7, "array"),
    ("label", 5, "string"),
])
def test_new_fields_are_checked_by_their_declared_types(trained, field, value, words):
    doc = json.loads(quantize(trained).to_json())
    accepted = _FixedModelWithNewFields.from_dict({**doc, "frame_budget": 1000, "taps": [1, -2]})
    assert (accepted.frame_budget, accepted.taps) == (1000, (1, -2))
    assert _FixedModelWithNewFields.from_dict(doc).frame_budget == 200  # absent: its default
    with pytest.raises(DataError, match=re.escape(words)):
        _FixedModelWithNewFields.from_dict({**doc, field: value}, where="fixed_model.json")
    with pytest.raises(DataError, match="not a field"):
        FixedModel.from_dict({**doc, field: value})  # unknown to the real FixedModel


# -- no absolute paths; the model id ignores where the data was ----------------------
def _myo_session(folder: Path) -> Path:
    """A small myo-readings session (``<label>.txt``): quiet rest, then loud gesture runs."""
    folder.mkdir(parents=True)
    rng = np.random.default_rng(7)
    for label in (0, 1, 5):
        lines = []
        for i in range(1200):
            lab = 0 if label == 0 or (i // 200) % 2 == 0 else label
            amp = 4 if lab == 0 else 30 + 15 * label
            vals = rng.integers(-amp, amp + 1, 8)
            lines.append(",".join(str(v) for v in vals) + f",{lab}")
        (folder / f"{label}.txt").write_text("\n".join(lines) + "\n")
    return folder


def _train(source, out):
    result = run_cli("train", source, "--out", out, *FAST)
    assert result.exit_code == 0, result.output
    return out


def _same_tree(a: Path, b: Path) -> None:
    names = sorted(p.relative_to(a) for p in a.rglob("*"))
    assert names == sorted(p.relative_to(b) for p in b.rglob("*"))
    for name in names:
        if (a / name).is_file():
            assert (a / name).read_bytes() == (b / name).read_bytes(), name


def test_same_session_in_two_folders_gives_identical_model(tmp_path):
    one = _myo_session(tmp_path / "patient-anna-smith" / "session")
    two = tmp_path / "elsewhere" / "copy" / "session"
    shutil.copytree(one, two)
    a, b = _train(one, tmp_path / "a"), _train(two, tmp_path / "b")
    _same_tree(a, b)
    text = (a / "model.json").read_text()
    assert "anna" not in text and str(tmp_path) not in text
    provenance = json.loads(text)["provenance"]
    assert provenance["sources"] == ["session"] and provenance["files"] == ["session"]


def test_folder_name_changes_the_record_not_the_model_id(tmp_path):
    one = _myo_session(tmp_path / "session")
    two = tmp_path / "renamed-session"
    shutil.copytree(one, two)
    a, b = _train(one, tmp_path / "a"), _train(two, tmp_path / "b")
    assert (a / "model.json").read_bytes() != (b / "model.json").read_bytes()
    assert load_model(a).content_hash() == load_model(b).content_hash()
    for name in ("myogen.c", "myogen.h", "myogen_model.h", "fixed_model.json"):
        assert (a / "generated" / name).read_bytes() == (b / "generated" / name).read_bytes()


def test_demo_file_copied_to_two_folders_gives_identical_model(tmp_path):
    sources = []
    for parent in ("x/patient-1", "y"):
        (tmp_path / parent).mkdir(parents=True)
        sources.append(shutil.copy(demo_path(), tmp_path / parent / "demo.npz"))
    a, b = _train(sources[0], tmp_path / "a"), _train(sources[1], tmp_path / "b")
    _same_tree(a, b)
    assert "patient-1" not in (a / "model.json").read_text()


def test_provenance_names_are_relative_to_their_source(tmp_path):
    from myogen.api import file_name as _file_name, source_name as _source_name

    session = tmp_path / "patient-anna" / "session"
    (session / "sub").mkdir(parents=True)
    (session / "sub" / "3.txt").write_text("")
    assert _source_name(session) == "session"
    assert _file_name(str(session / "sub" / "3.txt"), [session]) == "session/sub/3.txt"
    assert _file_name(str(session), [session]) == "session"
    assert _file_name("/home/someone/else.csv", [session]) == "else.csv"  # absolute, from elsewhere
    note = "dataset@abc123 right hand, files 0,1 " + "x" * 300  # a recording's note, not a path
    assert _file_name(note, [session]) == note


def test_model_id_covers_what_the_firmware_is_made_of(trained):
    from dataclasses import replace

    moved = replace(trained, provenance={**trained.provenance, "sources": ["elsewhere"], "files": ["x/y.txt"]})
    assert moved.content_hash() == trained.content_hash()
    protos = trained.prototypes.copy()
    protos[0, 0] += 1e-3
    assert replace(trained, prototypes=protos).content_hash() != trained.content_hash()
    assert replace(trained, evaluation={"accuracy": 0.5}).content_hash() == trained.content_hash()


def test_generated_files_carry_both_ids(trained):
    fixed = quantize(trained)
    files = render(fixed)
    assert f'#define MYOGEN_MODEL_ID "{trained.content_hash()}"' in files["myogen_model.h"]
    assert f'#define MYOGEN_FIXED_MODEL_ID "{fixed.fingerprint()}"' in files["myogen_model.h"]
    assert "myogen_model_id[] = \"myogen-model-id:\" MYOGEN_MODEL_ID" in files["myogen.c"]


# -- property tests: random bytes -------------------------------------------------------
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=400))
def test_random_bytes_are_never_a_traceback(tmp_path, data):
    model_json = tmp_path / "model.json"
    model_json.write_bytes(data)
    with pytest.raises(DataError):  # no random bytes make a myogen model
        load_model(model_json)
    fixed_json = tmp_path / "fixed_model.json"
    fixed_json.write_bytes(data)
    with pytest.raises(DataError):
        read_fixed_model(fixed_json)


JSON_SCALARS = st.one_of(
    st.none(), st.booleans(), st.integers(min_value=-(2**70), max_value=2**70),
    st.sampled_from([float("nan"), float("inf"), -float("inf"), 1e308, -1e308, 5e-324, -0.0, 2.0**31, 2.0**63]),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12),
)
JSON_VALUES = st.recursive(JSON_SCALARS, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                                 st.dictionaries(st.text(max_size=6), inner,
                                                                                 max_size=3)), max_leaves=8)


@settings(max_examples=100, deadline=None)
@given(doc=st.one_of(JSON_VALUES, st.dictionaries(st.text(max_size=10), JSON_VALUES, max_size=6)))
def test_random_json_documents_are_refused(doc):
    for reader in (lambda d: Model.from_dict(d, "model.json"), lambda d: FixedModel.from_dict(d, "fixed_model.json")):
        with pytest.raises(DataError):
            reader(doc)


# -- property tests: real documents, damaged at random -----------------------------------
def _paths(doc, prefix=()):
    """Every (container path, key) in a JSON document."""
    out = []
    items = doc.items() if isinstance(doc, dict) else enumerate(doc) if isinstance(doc, list) else ()
    for key, value in items:
        out.append((prefix, key))
        out.extend(_paths(value, (*prefix, key)))
    return out


@st.composite
def damaged(draw, doc):
    """``doc`` with one to three random damages: deleted keys, swapped types, NaN, huge ints, wrong nesting."""
    doc = copy.deepcopy(doc)
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(doc)
        if not paths:
            break
        where, key = draw(st.sampled_from(paths))
        parent = doc
        for k in where:
            parent = parent[k]
        old = parent[key]
        action = draw(st.sampled_from(["delete", "replace", "nest", "unnest", "numeric"]))
        if action == "delete":
            del parent[key]
        elif action == "replace":
            parent[key] = draw(JSON_VALUES)
        elif action == "nest":
            parent[key] = [old]
        elif action == "unnest" and isinstance(old, list) and old:
            parent[key] = old[0]
        elif isinstance(old, (int, float)) and not isinstance(old, bool):
            parent[key] = draw(st.sampled_from([old + 1, old - 1, -old, old * 2**20, 2**31, 2**32, -(2**63),
                                                float("nan"), old + 0.5, 0, True]))
        else:
            parent[key] = draw(JSON_SCALARS)
    return doc


@pytest.fixture(scope="module")
def trained_doc(trained):
    return json.loads(trained.to_json())


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_damaged_model_json_is_a_data_error_or_a_valid_model(trained_doc, data):
    doc = data.draw(damaged(trained_doc))
    try:
        model = Model.from_dict(doc, where="model.json")
    except DataError as exc:
        assert str(exc).startswith("model.json: ")
        return
    # accepted: a model whose own file reads back to itself, and that predicts
    again = Model.from_dict(json.loads(model.to_json()), where="again")
    assert again.to_json() == model.to_json()
    assert all(math.isfinite(v) for v in model.prototypes.ravel())
    gesture, scale = model.predict_envelope(np.full((3, model.channels), 20.0))
    assert np.all((0 <= gesture) & (gesture < len(model.gestures))) and np.all((0 <= scale) & (scale <= 1))
    # and the quantiser either refuses it or makes a fixed model its own reader accepts
    try:
        fixed = quantize(model)
    except MyogenError:
        return
    assert FixedModel.from_dict(json.loads(fixed.to_json()), where="quantised") == fixed


@pytest.fixture(scope="module")
def fixed_doc(trained):
    return json.loads(quantize(trained).to_json())


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_damaged_fixed_model_json_is_a_data_error_or_a_valid_model(fixed_doc, data):
    doc = data.draw(damaged(fixed_doc))
    try:
        fixed = FixedModel.from_dict(doc, where="fixed_model.json")
    except DataError as exc:
        assert str(exc).startswith("fixed_model.json: ")
        return
    assert FixedModel.from_dict(json.loads(fixed.to_json())) == fixed
    render(fixed)  # every template renders


def _in_range_edit(doc, name, index, value):
    """Set integer field ``name`` (element ``index`` of a table) to ``value``."""
    doc = copy.deepcopy(doc)
    target = doc[name]
    if isinstance(target, list):
        flat = [(i, j) for i, row in enumerate(target) for j in range(len(row))] if isinstance(target[0], list) \
            else [(i, None) for i in range(len(target))]
        i, j = flat[index % len(flat)]
        if j is None:
            target[i] = value
        else:
            target[i][j] = value
    else:
        doc[name] = value
    return doc


@st.composite
def plausible_edit(draw, doc):
    """One integer field set to a random value of its C type: often accepted, so worth compiling."""
    name = draw(st.sampled_from(sorted(k for k in INT_RANGES if k in doc and k not in ("channels", "input_shift",
                                                                                        "post_shift"))))
    lo, hi = INT_RANGES[name]
    if name == "prototypes":
        lo, hi = doc["vmin"], doc["vmax"]
    value = draw(st.one_of(st.integers(lo, hi), st.sampled_from([lo, hi])))
    return name, _in_range_edit(doc, name, draw(st.integers(0, 200)), value)


_STREAM = np.concatenate([make_stream(3, 1500), load(demo_path()).emg[20000:21500].astype(np.int8)])


@pytest.mark.skipif(shutil.which("gcc") is None and shutil.which("cc") is None, reason="no host C compiler")
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_accepted_fixed_model_compiles_and_is_bit_exact(fixed_doc, tmp_path_factory, data):
    from myogen.native import load_native

    name, doc = data.draw(plausible_edit(fixed_doc))
    try:
        fixed = FixedModel.from_dict(doc, where="fixed_model.json")
    except DataError:
        return
    generated = write_generated(fixed, tmp_path_factory.mktemp("gen") / "generated")
    try:
        native = load_native(generated).run(_STREAM)
    except MyogenError as exc:  # pragma: no cover - a failure to compile is the bug this test hunts
        pytest.fail(f"accepted fixed model (edited {name}) does not compile: {exc}")
    reference = predict_stream(fixed, _STREAM)
    assert np.array_equal(native, reference), f"edited {name}: C and reference disagree"


@pytest.mark.skipif(bool(_MISSING_BUILD), reason="missing on PATH: " + ", ".join(_MISSING_BUILD))
def test_both_images_carry_the_model_ids_through_gc_sections(tmp_path):
    out = tmp_path / "m"
    result = run_cli("train", "--out", out, "--quiet", "--no-cv")
    assert result.exit_code == 0, result.output
    model_id = load_model(out).content_hash()
    fingerprint = read_fixed_model(out / "generated" / "fixed_model.json").fingerprint()
    marker = f"myogen-model-id:{model_id}:{fingerprint}\0".encode()
    for board in ("mk22", "qemu"):
        elf = out / "firmware" / f"myogen-{board}.elf"
        assert elf.read_bytes().count(marker) == 1, board
        assert marker in (out / "firmware" / f"myogen-{board}.bin").read_bytes(), f"{board}: not in flash"
