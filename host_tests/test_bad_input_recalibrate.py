"""Bad-input catalogue: `myogen recalibrate`.

A calibration that lacks a gesture of the model (or rest, even with
--allow-missing), another sample rate or channel count, a MODEL_DIR that is
no model, an --out that is the model or a source, impossible --iterations or
--repetitions: each is one `myogen: error:` line naming the problem, exit 2,
nothing written (the folders watched are unchanged).
"""

from __future__ import annotations

import numpy as np
import pytest

from badinput import assert_refused, run_cli, snapshot
from myogen.importers import demo_path, load_sources, save_npz
from myogen.recording import Recording


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("recal-catalogue")
    rec = load_sources([demo_path()])
    old = save_npz(rec.subset(np.isin(rec.repetitions, [0, 1, 2])), root / "old.npz")
    result = run_cli("train", old, "--out", root / "model", "--no-cv", "--no-firmware", "-q")
    assert result.exit_code == 0, result.output
    return root, rec.subset(rec.repetitions == 4)


def _save(rec: Recording, path, **changes):
    fields = dict(emg=rec.emg, labels=rec.labels, repetitions=rec.repetitions, segments=rec.segments,
                  sample_rate=rec.sample_rate, gestures=rec.gestures, sources=rec.sources)
    fields.update(changes)
    return save_npz(Recording(**fields), path)


def _refused(args, root, *words):
    before = snapshot(root)
    result = run_cli("recalibrate", *args)
    return assert_refused(result, *words, before=before, after=snapshot(root))


def _without(rec: Recording, gesture: str) -> Recording:
    return rec.subset(rec.labels != rec.gestures.index(gesture))


def test_recal_missing_gesture(trained, tmp_path):
    root, cal = trained
    src = save_npz(_without(cal, "fist"), tmp_path / "nofist.npz")
    _refused([root / "model", src, "--out", tmp_path / "new"], tmp_path, "nofist.npz", "lacks 'fist'",
             "--allow-missing")


def test_recal_missing_rest_even_with_allow_missing(trained, tmp_path):
    root, cal = trained
    src = save_npz(_without(cal, "rest"), tmp_path / "norest.npz")
    _refused([root / "model", src, "--allow-missing", "--out", tmp_path / "new"], tmp_path, "norest.npz",
             "no 'rest' frames")


def test_recal_other_sample_rate(trained, tmp_path):
    root, cal = trained
    src = _save(cal, tmp_path / "slow.npz", sample_rate=100.0)
    _refused([root / "model", src, "--out", tmp_path / "new"], tmp_path, "slow.npz", "100 Hz", "200 Hz")


def test_recal_other_channel_count(trained, tmp_path):
    root, cal = trained
    src = _save(cal, tmp_path / "four.npz", emg=cal.emg[:, :4])
    _refused([root / "model", src, "--out", tmp_path / "new"], tmp_path, "four.npz", "4", "8")


def test_recal_model_dir_is_not_a_model(trained, tmp_path):
    root, cal = trained
    src = save_npz(cal, tmp_path / "cal.npz")
    (tmp_path / "empty").mkdir()
    _refused([tmp_path / "empty", src, "--out", tmp_path / "new"], tmp_path, "empty", "no model file")


def test_recal_model_json_is_garbage(trained, tmp_path):
    root, cal = trained
    src = save_npz(cal, tmp_path / "cal.npz")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "model.json").write_text("{not json")
    _refused([tmp_path / "bad", src, "--out", tmp_path / "new"], tmp_path, "model.json")


@pytest.mark.parametrize("force", [(), ("--force",)])
def test_recal_out_is_the_model(trained, tmp_path, force):
    root, cal = trained
    src = save_npz(cal, tmp_path / "cal.npz")
    _refused([root / "model", src, "--out", root / "model", *force], root, "--out", "the model")


def test_recal_out_inside_the_model(trained, tmp_path):
    root, cal = trained
    src = save_npz(cal, tmp_path / "cal.npz")
    _refused([root / "model", src, "--out", root / "model" / "generated", "--force"], root, "--out", "the model")


def test_recal_out_is_the_source(trained, tmp_path):
    root, cal = trained
    folder = tmp_path / "session"
    folder.mkdir()
    save_npz(cal, folder / "cal.npz")
    _refused([root / "model", folder, "--out", folder, "--force"], tmp_path, "--out", "the source")


@pytest.mark.parametrize("value", ["-1", "100000000"])
def test_recal_bad_iterations(trained, tmp_path, value):
    root, cal = trained
    src = save_npz(cal, tmp_path / "cal.npz")
    _refused([root / "model", src, "--iterations", value, "--out", tmp_path / "new"], tmp_path, "--iterations",
             value)


def test_recal_bad_repetitions(trained, tmp_path):
    root, cal = trained
    src = save_npz(cal, tmp_path / "cal.npz")
    _refused([root / "model", src, "--repetitions", "0", "--out", tmp_path / "new"], tmp_path, "--repetitions", "0")


def test_recal_no_calibration_source(trained, tmp_path):
    root, _ = trained
    _refused([root / "model", "--out", tmp_path / "new"], tmp_path, "CALIBRATION_SOURCE")
