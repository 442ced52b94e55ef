"""Within- and cross-session scoring (myogen.cross_session) and decision smoothing."""

from __future__ import annotations

import numpy as np
import pytest

from myogen.cross_session import (GatedNearestPrototype, Session, cross_session, load_session, paper_rule,
                                  score_session, scores, within_session)
from myogen.errors import DataError, ParameterError
from myogen.pipeline import TrainingConfig, evaluate
from myogen.proportional import RestGate
from myogen.recording import Recording
from myogen.smoothing import majority_vote

from synthetic_sessions import make_recording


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
