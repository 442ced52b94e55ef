"""Bad-input catalogue, cross-session evaluation: ``myogen evaluate --train SOURCE --test SOURCE ...``.

Every case is refused with one error line naming the option or the source
and the problem, exit 2, before any fitting, and nothing on disk changes:
``--json`` is not created (or, when it exists, not touched).

Test sources must have exactly the training data's gestures (matched by
name, in any order): one lacking a gesture is refused naming the gesture,
and so is one with extra gestures (the model would call them something;
``--gestures`` picks the shared ones, which test_cross_session.py checks).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from badinput import assert_refused, run_cli, snapshot
from myogen.importers import save_npz
from myogen.recording import Recording

from synthetic_sessions import GESTURES, make_recording

FAST = ["--methods", "rr", "-q"]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """a.npz and b.npz (two sessions), and the odd test sources."""
    root = tmp_path_factory.mktemp("across")
    a = make_recording(seed=1)
    recs = {
        "a.npz": a,
        "b.npz": make_recording(seed=2),
        "nofist.npz": make_recording(seed=3, gestures=GESTURES[:3]),
        "pronation.npz": make_recording(seed=4, gestures=GESTURES + ("pronation",),
                                        gesture_amp=(30.0, 20.0, 40.0, 25.0)),
        "slow.npz": dataclasses.replace(make_recording(seed=5), sample_rate=100.0),
        "seven.npz": dataclasses.replace(a, emg=a.emg[:, :7]),
    }
    # fist only in 0.3 s bursts: nothing left of it after the 0.5 s settle trim
    c = make_recording(seed=6)
    start = np.r_[True, np.diff(c.labels) != 0]
    block_start = np.maximum.accumulate(np.where(start, np.arange(len(start)), 0))
    keep = (c.labels != 3) | (np.arange(len(start)) - block_start < 60)
    recs["brief_fist.npz"] = Recording(c.emg[keep], c.labels[keep], c.repetitions[keep], c.segments[keep], 200.0,
                                       c.gestures)
    for name, rec in recs.items():
        save_npz(rec, root / name)
    return root


def _refused(root, *args, words, json_name="r.json"):
    before = snapshot(root)
    res = run_cli("evaluate", *args, *FAST, "--json", root / json_name)
    line = assert_refused(res, *words, before=before, after=snapshot(root))
    return line


def test_test_without_train(data):
    _refused(data, "--test", data / "b.npz", words=["--test", "--train"])


def test_train_without_test(data):
    _refused(data, "--train", data / "a.npz", words=["--train", "--test"])


def test_sources_with_train(data):
    line = _refused(data, data / "b.npz", "--train", data / "a.npz", "--test", data / "b.npz",
                    words=["SOURCES", "--train", "b.npz"])
    assert "cannot be combined" in line


def test_k_sweep_with_train(data):
    _refused(data, "--train", data / "a.npz", "--test", data / "b.npz", "--k-sweep", words=["--k-sweep", "--train"])


def test_test_lacks_a_gesture(data):
    _refused(data, "--train", data / "a.npz", "--test", data / "b.npz", "--test", data / "nofist.npz",
             words=["test source", "nofist.npz", "lacks gesture 'fist'", "training data has"])


def test_test_has_an_extra_gesture(data):
    _refused(data, "--train", data / "a.npz", "--test", data / "pronation.npz",
             words=["test source", "pronation.npz", "gesture 'pronation'", "training data has not", "--gestures"])


def test_test_at_another_sample_rate(data):
    _refused(data, "--train", data / "a.npz", "--test", data / "slow.npz",
             words=["test source", "slow.npz", "100 Hz", "200 Hz"])


def test_test_with_another_channel_count(data):
    _refused(data, "--train", data / "a.npz", "--test", data / "seven.npz", words=["seven.npz", "7", "8"])


def test_test_gesture_with_no_settled_frames(data):
    _refused(data, "--train", data / "a.npz", "--test", data / "brief_fist.npz",
             words=["test source", "brief_fist.npz", "'fist'", "no frames to score", "--settle 0.5"])


def test_test_source_missing(data):
    _refused(data, "--train", data / "a.npz", "--test", data / "nowhere.npz", words=["nowhere.npz"])


@pytest.mark.parametrize("which", ["--test", "--train"])
def test_json_is_a_source(data, which):
    """--json naming a source it reads is refused even with --force; the source is unchanged."""
    target = "b.npz" if which == "--test" else "a.npz"
    before = snapshot(data)
    res = run_cli("evaluate", "--train", data / "a.npz", "--test", data / "b.npz", *FAST, "--force",
                  "--json", data / target)
    assert_refused(res, "--json", target, before=before, after=snapshot(data))


def test_json_exists_without_force(data, tmp_path):
    out = tmp_path / "r.json"
    out.write_text("keep me\n")
    before = snapshot(data, tmp_path)
    res = run_cli("evaluate", "--train", data / "a.npz", "--test", data / "b.npz", *FAST, "--json", out)
    assert_refused(res, "--json", "r.json", before=before, after=snapshot(data, tmp_path))
    assert out.read_text() == "keep me\n"


def test_unknown_method(data):
    before = snapshot(data)
    res = run_cli("evaluate", "--train", data / "a.npz", "--test", data / "b.npz", "--methods", "svm", "-q")
    assert_refused(res, "--methods", "'svm'", before=before, after=snapshot(data))


def test_k_more_than_the_training_frames(data):
    before = snapshot(data)
    res = run_cli("evaluate", "--train", data / "a.npz", "--test", data / "b.npz", "--methods", "knn", "--k", 5000,
                  "-q", "--json", data / "r.json")
    assert_refused(res, "--k 5000", "2250 training frames", before=before, after=snapshot(data))
