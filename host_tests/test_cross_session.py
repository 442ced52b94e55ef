"""Within- and cross-session scoring (myogen.cross_session), decision smoothing, and `evaluate --train/--test`."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from badinput import run_cli
from myogen.cross_session import (GatedNearestPrototype, Session, cross_session, evaluate_across_sessions,
                                  load_session, load_test_session, method_rule, paper_rule, score_session, scores,
                                  within_session)
from myogen.errors import DataError, ParameterError
from myogen.importers import save_npz
from myogen.pipeline import METHODS, TrainingConfig, evaluate
from myogen.proportional import RestGate
from myogen.recording import Recording
from myogen.smoothing import majority_vote

from synthetic_sessions import GESTURES, make_recording


@pytest.fixture(scope="module")
def session() -> Session:
    return load_session(make_recording(seed=1), TrainingConfig(), "s1")


class Constant:
    """A predictor that always answers the same gesture (hand-checkable figures)."""

    def __init__(self, label: int):
        self.label = label

    def predict(self, envelope):
        return np.full(len(envelope), self.label, dtype=np.int64)


def test_scores_by_hand():
    # rest = 0: 4 rest frames, 1 activated; 4 gesture frames, 2 right (one rejected, one confused)
    t = np.array([0, 0, 0, 0, 1, 1, 2, 2])
    p = np.array([0, 0, 0, 2, 1, 0, 2, 1])
    s = scores(t, p, rest_index=0)
    assert s["accuracy"] == 5 / 8
    assert s["false_activation"] == 1 / 4
    assert s["gesture_accuracy"] == 2 / 4
    assert s["balanced_accuracy"] == pytest.approx((3 / 4 + 1 / 2 + 1 / 2) / 3)
    assert scores(t, p, rest_index=None)["false_activation"] is None


def test_majority_vote_by_hand():
    d = np.array([0, 1, 1, 2, 2, 0, 1, 1])
    seg = np.array([0, 0, 0, 0, 0, 1, 1, 1])
    # window 3, restarting at the segment boundary (index 5); ties go to rest, then the lowest index
    out = majority_vote(d, seg, 3, n_classes=3, rest_index=0)
    #  t=0 {0}->0; t=1 {0,1} tie->0; t=2 {0,1,1}->1; t=3 {1,1,2}->1; t=4 {1,2,2}->2;
    #  t=5 {0}->0 (new segment); t=6 {0,1} tie->0; t=7 {0,1,1}->1
    assert out.tolist() == [0, 0, 1, 1, 2, 0, 0, 1]
    # without a rest class the tie goes to the lowest index; window 1 is the identity
    assert majority_vote(np.array([2, 1]), np.zeros(2), 2, 3, None).tolist() == [2, 1]
    assert majority_vote(d, seg, 1, 3, 0).tolist() == d.tolist()
    with pytest.raises(ParameterError, match="--smooth"):
        majority_vote(d, seg, 0, 3, 0)


def test_stream_settled_frames_are_the_training_features(session):
    s = session.stream
    assert np.array_equal(s.envelope[s.settled], session.features.envelope)
    assert np.array_equal(s.labels[s.settled], session.features.labels)
    assert not s.settled.all()  # the transitions are in the stream, not scored


def test_within_session_matches_pipeline_evaluate(session):
    config = TrainingConfig()
    ours = within_session(session, paper_rule(config))
    ref = evaluate(session.features, config, ("dsm-knn",), with_fixed=False)["methods"]["dsm-knn"]
    assert ours["accuracy"] == pytest.approx(ref["accuracy"], abs=1e-12)
    assert ours["balanced_accuracy"] == pytest.approx(ref["balanced_accuracy"], abs=1e-12)
    assert ours["confusion"] == ref["confusion"]
    assert len(ours["folds"]) == 3


def test_within_session_fits_on_training_repetitions_only(session):
    seen = []

    def rule(feats):
        seen.append(set(np.unique(feats.repetitions).tolist()))
        return Constant(0)

    out = within_session(session, rule)
    assert seen == [{1, 2}, {0, 2}, {0, 1}]
    assert [f["repetition"] for f in out["folds"]] == [0, 1, 2]
    # always rest: no false activation, no gesture right, balanced = 1 / 4 gestures
    assert out["false_activation"] == 0.0 and out["gesture_accuracy"] == 0.0
    assert out["balanced_accuracy"] == pytest.approx(0.25)


def test_cross_session_scores_each_test_source(session):
    other = load_session(make_recording(seed=2, scale=0.5), TrainingConfig(), "s2")
    out = cross_session(session, [other, session], paper_rule(TrainingConfig()))
    assert [s["source"] for s in out["sessions"]] == ["s2", "s1"]
    assert out["balanced_accuracy"] == pytest.approx(np.mean([s["balanced_accuracy"] for s in out["sessions"]]))
    assert out["sessions"][1]["balanced_accuracy"] > 0.95  # its own training data
    # an armband worn looser halves the amplitude: the g*t0 gate rejects more gesture frames
    assert out["sessions"][0]["gesture_accuracy"] < out["sessions"][1]["gesture_accuracy"]
    conf = np.asarray(out["confusion"])
    assert conf.sum() == other.stream.settled.sum() + session.stream.settled.sum()


def test_cross_session_maps_gestures_by_name(session):
    rec = make_recording(seed=3)
    # the same data with the gesture list in another order
    order = np.array([0, 2, 3, 1])  # old index -> new index
    names = ("rest", "fist", "flexion", "extension")
    shuffled = Recording(rec.emg, order[rec.labels], rec.repetitions, rec.segments, 200.0, names)
    a = cross_session(session, [load_session(rec, TrainingConfig(), "a")], paper_rule(TrainingConfig()))
    b = cross_session(session, [load_session(shuffled, TrainingConfig(), "b")], paper_rule(TrainingConfig()))
    assert a["confusion"] == b["confusion"]


def test_cross_session_refuses_a_gesture_mismatch(session):
    rec = make_recording(seed=4, gestures=("rest", "flexion", "extension", "pronation"))
    with pytest.raises(DataError, match="test source p: lacks fist and has pronation"):
        cross_session(session, [load_session(rec, TrainingConfig(), "p")], paper_rule(TrainingConfig()))


def test_score_session_restricts_repetitions(session):
    gate = RestGate(0.0, 5.0, 0, 1.0, (1.0,) * 4)
    pred = GatedNearestPrototype(np.zeros((1, 8)), np.array([1]), gate)  # every frame -> flexion
    fig, conf = score_session(pred, session, session.gestures, repetitions=[2])
    s = session.stream
    assert conf.sum() == int((s.settled & (s.repetitions == 2)).sum())
    assert fig["false_activation"] == 1.0


# -- evaluate --train/--test (evaluate_across_sessions and the CLI) ------------------------
def _permuted(rec: Recording, gesture: int, pairs=((0, 4), (1, 5))) -> Recording:
    """``rec`` with ``gesture``'s frames on other channels (fist's pair 4,5 moved onto flexion's 0,1)."""
    emg = rec.emg.copy()
    rows = rec.labels == gesture
    src = [a for a, b in pairs] + [b for a, b in pairs]
    dst = [b for a, b in pairs] + [a for a, b in pairs]
    emg[np.ix_(rows, src)] = emg[np.ix_(rows, dst)]
    return dataclasses.replace(rec, emg=emg)


@pytest.fixture(scope="module")
def two_sessions():
    a = make_recording(seed=1)
    return a, _permuted(a, GESTURES.index("fist"))


@pytest.mark.parametrize("method", METHODS)
def test_across_a_permuted_gesture_scores_zero(two_sessions, method):
    a, b = two_sessions
    out = evaluate_across_sessions(a, [("A", a), ("B", b)], TrainingConfig(), (method,))
    r = out["methods"][method]
    # every block is 3 s at 50 Hz = 150 frames, 125 after the 0.5 s settle trim; 3 repetitions:
    # rest 9 blocks = 1125 frames, each gesture 3 blocks = 375 frames
    assert [s["frames"] for s in r["sessions"]] == [2250, 2250]
    on_a, on_b = r["sessions"]
    assert np.array_equal(on_a["confusion"], np.diag([1125, 375, 375, 375]))  # its own training data
    assert (on_a["accuracy"], on_a["balanced_accuracy"], on_a["false_activation"], on_a["gesture_accuracy"]) \
        == (1.0, 1.0, 0.0, 1.0)
    # B's fist looks like flexion: all of it goes there, the rest is untouched
    want_b = np.diag([1125, 375, 375, 0])
    want_b[3, 1] = 375
    assert np.array_equal(on_b["confusion"], want_b)
    assert on_b["accuracy"] == pytest.approx(1875 / 2250)
    assert on_b["balanced_accuracy"] == pytest.approx(3 / 4)
    assert on_b["false_activation"] == 0.0
    assert on_b["gesture_accuracy"] == pytest.approx(750 / 1125)
    # the average is the mean over the test sources, the confusion their sum
    assert r["balanced_accuracy"] == pytest.approx((1 + 3 / 4) / 2)
    assert r["gesture_accuracy"] == pytest.approx((1 + 2 / 3) / 2)
    assert np.array_equal(r["confusion"], np.asarray(on_a["confusion"]) + want_b)
    assert out["gestures"] == list(GESTURES) and out["test_sources"] == ["A", "B"]


def test_across_dsm_knn_is_the_deployed_rule(two_sessions):
    """dsm-knn across sessions decides exactly as paper_rule (the model train fits) on every frame."""
    a, b = two_sessions
    config = TrainingConfig(gain=3.0, rule="gain")  # 3 t0 rejects the weaker armband's extension: the gate is exercised
    feats = load_session(a, config, "A").features
    ours = method_rule("dsm-knn", config)(feats)
    deployed = paper_rule(config)(feats)
    test = load_test_session(_permuted(make_recording(seed=7, scale=0.8), 3), config, "x")
    env = test.stream.envelope
    assert np.array_equal(ours.predict(env), deployed.predict(env))
    settled = deployed.predict(env)[test.stream.settled]
    labels = test.stream.labels[test.stream.settled]
    assert np.mean(settled[labels == 2] == 0) > 0.5  # extension rejected as rest
    assert np.mean(settled[labels == 1] == 1) > 0.9  # flexion accepted


def test_across_scores_settled_frames_only(two_sessions):
    a, _ = two_sessions
    for settle, per_block in ((0.5, 125), (1.0, 100)):
        out = evaluate_across_sessions(a, [("A", a)], TrainingConfig(settle=settle), ("rr",))
        assert out["methods"]["rr"]["sessions"][0]["frames"] == 18 * per_block


def test_across_maps_test_gestures_by_name(two_sessions):
    a, b = two_sessions
    order = np.array([0, 2, 3, 1])  # old index -> new index
    shuffled = Recording(b.emg, order[b.labels], b.repetitions, b.segments, 200.0, ("rest", "fist", "flexion",
                                                                                       "extension"))
    one = evaluate_across_sessions(a, [("B", b)], TrainingConfig(), ("dsm-knn",))
    two = evaluate_across_sessions(a, [("B", shuffled)], TrainingConfig(), ("dsm-knn",))
    assert one["methods"] == two["methods"]


def test_across_refuses_before_fitting(two_sessions, monkeypatch):
    a, _ = two_sessions
    lacking = make_recording(seed=2, gestures=("rest", "flexion", "extension"))
    import myogen.cross_session as cs

    monkeypatch.setattr(cs, "extract_features", lambda *a, **k: pytest.fail("fitted before checking"))
    with pytest.raises(DataError, match="test source short lacks gesture 'fist', which the training data has"):
        evaluate_across_sessions(a, [("ok", a), ("short", lacking)], TrainingConfig(), ("rr",))
    with pytest.raises(DataError, match="recorded at 100 Hz but the training data at 200 Hz"):
        evaluate_across_sessions(a, [("slow", dataclasses.replace(a, sample_rate=100.0))], TrainingConfig(), ("rr",))


def _save(rec: Recording, path):
    save_npz(rec, path)
    return path


def test_cli_across_text_and_json(tmp_path, two_sessions):
    a, b = two_sessions
    pa, pb = _save(a, tmp_path / "a.npz"), _save(b, tmp_path / "b.npz")
    out = tmp_path / "r.json"
    res = run_cli("evaluate", "--train", pa, "--test", pa, "--test", pb, "--methods", "dsm-knn,rr", "--json", out, "-q")
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()
    assert lines[0].startswith("trained on a.npz (2250 frames)")
    row = next(ln for ln in lines if ln.startswith("dsm-knn") and " b.npz " in ln).split()
    assert row[2:] == ["83.3%", "75.0%", "0.0%", "66.7%"]
    mean = next(ln for ln in lines if ln.startswith("rr") and " mean " in ln).split()
    assert mean[2:] == ["91.7%", "87.5%", "0.0%", "83.3%"]
    assert "rr on b.npz: confusion, 2250 frames (rows = true gesture" in res.output
    fist_row = next(ln for ln in lines[lines.index(next(ln for ln in lines if ln.startswith("rr on b.npz"))):]
                    if ln.startswith("3 fist"))
    assert fist_row.split()[2:] == ["0", "375", "0", "0"]
    doc = json.loads(out.read_text())
    assert doc["mode"] == "cross_session" and doc["test_sources"] == ["a.npz", "b.npz"]
    assert doc["myogen_version"] and doc["parameters"]["gain"] == 2.5
    assert doc["provenance"]["train"]["sources"] == ["a.npz"]
    assert [p["sources"] for p in doc["provenance"]["test"]] == [["a.npz"], ["b.npz"]]
    for method in ("dsm-knn", "rr"):
        r = doc["methods"][method]
        for key in ("accuracy", "balanced_accuracy", "false_activation", "gesture_accuracy", "confusion"):
            assert key in r and all(key in s for s in r["sessions"])
        assert r["sessions"][1]["balanced_accuracy"] == pytest.approx(0.75)


def test_cli_across_gestures_option_picks_the_shared_gestures(tmp_path, two_sessions):
    a, _ = two_sessions
    more = make_recording(seed=3, gestures=GESTURES + ("pronation",), gesture_amp=(30.0, 20.0, 40.0, 25.0))
    pa, pm = _save(a, tmp_path / "a.npz"), _save(more, tmp_path / "more.npz")
    res = run_cli("evaluate", "--train", pa, "--test", pm, "--methods", "rr", "-q")
    assert res.exit_code == 2 and "'pronation'" in res.output
    res = run_cli("evaluate", "--train", pa, "--test", pm, "--methods", "rr", "-q", "--gestures", ",".join(GESTURES))
    assert res.exit_code == 0, res.output
    assert "rr        more.npz" in res.output


MYO = "myo-readings-subset/_readings_right_hand"


def test_cli_across_real_sessions_of_one_person(shared_datasets, tmp_path):
    """Train on 12345-1, score 12345-2 and 12345-3: figures in [0, 1], balanced far above chance (1/8)."""
    root = shared_datasets / MYO
    out = tmp_path / "across.json"
    res = run_cli("evaluate", "--train", root / "12345-1", "--test", root / "12345-2", "--test", root / "12345-3",
                  "--methods", "dsm-knn,rr-rff", "--json", out, "-q")
    assert res.exit_code == 0, res.output
    doc = json.loads(out.read_text())
    assert doc["test_sources"] == ["12345-2", "12345-3"] and len(doc["gestures"]) == 8
    for method, r in doc["methods"].items():
        assert len(r["sessions"]) == 2
        for s in r["sessions"] + [r]:
            for key in ("accuracy", "balanced_accuracy", "false_activation", "gesture_accuracy"):
                assert 0.0 <= s[key] <= 1.0, (method, key, s[key])
        for s in r["sessions"]:
            conf = np.asarray(s["confusion"])
            assert conf.shape == (8, 8) and conf.sum() == s["frames"] > 20000
            assert s["accuracy"] == pytest.approx(np.trace(conf) / conf.sum())
            assert s["balanced_accuracy"] > 0.4  # chance is 0.125
        assert r["balanced_accuracy"] == pytest.approx(np.mean([s["balanced_accuracy"] for s in r["sessions"]]))
        assert np.array_equal(r["confusion"], np.sum([s["confusion"] for s in r["sessions"]], axis=0))


def test_across_dsm_knn_with_the_default_rule_is_the_model_train_fits(two_sessions):
    """With the learned default (per-gesture thresholds, rest prototypes) dsm-knn across sessions is fit_model's."""
    from myogen.pipeline import fit_model

    a, b = two_sessions
    config = TrainingConfig()
    feats = load_session(a, config, "A").features
    ours = method_rule("dsm-knn", config)(feats)
    model = fit_model(feats, config)
    assert model.gate.rule == config.rule and model.gate.thresholds is not None
    test = load_test_session(_permuted(make_recording(seed=7, scale=0.8), 3), config, "x")
    env = test.stream.envelope
    gesture, _ = model.predict_envelope(env)
    assert np.array_equal(ours.predict(env), gesture)
