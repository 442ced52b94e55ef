"""Scoring a decision rule within a session and across sessions.

The way an armband is used: calibrate in one session, take it off, put it on
again and use it in the next. :func:`cross_session` fits a rule on one
source's features and scores it on other sources; :func:`within_session`
scores the same rule by leave-one-repetition-out on one source (the rule is
fitted on the training repetitions only). Both report the same figures
(:func:`scores`):

* ``accuracy`` and ``balanced_accuracy`` (mean recall over the true gestures);
* ``false_activation``: fraction of rest frames predicted as a gesture;
* ``gesture_accuracy``: fraction of gesture frames predicted right.

The settle rule applies to scoring exactly as to training: only the frames
:func:`myogen.pipeline.extract_features` keeps (settled, at the feature
rate) are scored. Decisions, though, are made on every frame at the feature
rate (a :class:`Stream`), so that short-window smoothing
(:mod:`myogen.smoothing`) sees the transitions the device sees.

A *rule* is any callable ``fit(features) -> predictor`` whose predictor has
``predict(envelope) -> gesture indices`` (envelope in raw units, one row per
frame). :func:`paper_rule` is the deployed one (1-NN over the configured
prototypes, then the ``g * t0`` rest gate); :mod:`myogen.decision` adds the
learned ones.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol, Sequence

import numpy as np

from .crossval import leave_one_repetition_out
from .errors import DataError
from .knn import nearest_index
from .metrics import balanced_accuracy, confusion_matrix, false_activation, gesture_accuracy
from .normalization import normalize
from .pipeline import Features, TrainingConfig, compute_envelope, extract_features, fit_prototypes
from .proportional import RestGate, magnitude
from .recording import Recording, settle_mask
from .smoothing import majority_vote

FIGURES = ("accuracy", "balanced_accuracy", "false_activation", "gesture_accuracy")


class Predictor(Protocol):
    def predict(self, envelope: np.ndarray) -> np.ndarray: ...


Rule = Callable[[Features], Predictor]


@dataclass(frozen=True)
class Stream:
    """Every frame at the feature rate, settled or not, in time order."""

    envelope: np.ndarray
    labels: np.ndarray
    repetitions: np.ndarray
    segments: np.ndarray
    settled: np.ndarray  # the frames extract_features keeps (the scored ones)


@dataclass(frozen=True)
class Session:
    """One source: its training features and its decision stream."""

    name: str
    features: Features
    stream: Stream

    @property
    def gestures(self) -> tuple[str, ...]:
        return self.features.gestures


def load_session(rec: Recording, config: TrainingConfig, name: str = "") -> Session:
    """Features (as :func:`extract_features` makes them) and the full-rate stream."""
    feats = extract_features(rec, config)
    env = compute_envelope(rec, feats.design, config.envelope)
    step = max(1, int(round(rec.sample_rate / config.feature_rate)))
    thin = (np.arange(rec.n_frames) % step) == 0
    settled = settle_mask(rec, config.settle)[thin]
    stream = Stream(env[thin], rec.labels[thin], rec.repetitions[thin], rec.segments[thin], settled)
    return Session(name or (rec.sources[0] if rec.sources else "session"), feats, stream)


def subset(feats: Features, index: np.ndarray) -> Features:
    """The training frames ``index`` of ``feats`` (same gestures and filter)."""
    return Features(
        envelope=feats.envelope[index],
        labels=feats.labels[index],
        repetitions=feats.repetitions[index],
        gestures=feats.gestures,
        design=feats.design,
        frames_total=feats.frames_total,
    )


# -- figures -----------------------------------------------------------------------------
def scores(y_true: np.ndarray, y_pred: np.ndarray, rest_index: int | None) -> dict:
    """The four figures; the two rest figures are None without a rest gesture (or its frames)."""
    t = np.asarray(y_true)
    p = np.asarray(y_pred)
    out = {
        "accuracy": float(np.mean(t == p)) if t.size else float("nan"),
        "balanced_accuracy": float(balanced_accuracy(t, p)),
        "false_activation": None,
        "gesture_accuracy": None,
    }
    if rest_index is not None and np.any(t == rest_index):
        out["false_activation"] = float(false_activation(t, p, rest_index))
    if rest_index is not None and np.any(t != rest_index):
        out["gesture_accuracy"] = float(gesture_accuracy(t, p, rest_index))
    return out


def mean_scores(parts: Sequence[dict]) -> dict:
    """Mean of each figure over folds or sessions (None entries left out)."""
    out = {}
    for key in FIGURES:
        vals = [p[key] for p in parts if p.get(key) is not None]
        out[key] = float(np.mean(vals)) if vals else None
    return out


# -- the deployed rule -------------------------------------------------------------------
@dataclass(frozen=True)
class GatedNearestPrototype:
    """1-NN over prototypes (squared Euclidean, ties to the lowest index), then the rest gate."""

    prototypes: np.ndarray
    prototype_labels: np.ndarray
    gate: RestGate
    normalization: str = "none"

    def predict(self, envelope: np.ndarray) -> np.ndarray:
        x = normalize(np.asarray(envelope, dtype=np.float64), self.normalization)
        out = np.asarray(self.prototype_labels)[nearest_index(x, self.prototypes)].astype(np.int64)
        if self.gate.enabled:
            out[self.gate.is_rest(magnitude(envelope))] = self.gate.rest_index
        return out


def paper_rule(config: TrainingConfig) -> Rule:
    """The model ``myogen train`` fits: ``config``'s prototypes and its ``g * t0`` gate."""

    def fit(feats: Features) -> GatedNearestPrototype:
        gate = RestGate.fit(magnitude(feats.envelope), feats.labels, len(feats.gestures), feats.rest_index,
                            config.gain, config.offset_divisor)
        x = normalize(feats.envelope, config.normalize)
        protos, labels = fit_prototypes(x, feats.labels, config.reduction, config)
        return GatedNearestPrototype(protos, labels, gate, config.normalize)

    return fit


# -- scoring -----------------------------------------------------------------------------
def decide(predictor: Predictor, stream: Stream, n_classes: int, rest_index: int | None,
           smooth: int = 1) -> np.ndarray:
    """The predictor's decision on every stream frame, majority-voted over ``smooth`` frames."""
    raw = predictor.predict(stream.envelope)
    return majority_vote(raw, stream.segments, smooth, n_classes, rest_index)


def align_labels(session: Session, gestures: tuple[str, ...]) -> np.ndarray:
    """Map ``session``'s label indices onto ``gestures`` (by name); refuse a gesture mismatch."""
    have = session.gestures
    missing = [g for g in gestures if g not in have]
    extra = [g for g in have if g not in gestures]
    if missing or extra:
        parts = []
        if missing:
            parts.append(f"lacks {', '.join(missing)}")
        if extra:
            parts.append(f"has {', '.join(extra)} that the training source has not")
        raise DataError(f"test source {session.name}: {' and '.join(parts)}")
    return np.asarray([gestures.index(g) for g in have], dtype=np.int64)


def score_session(predictor: Predictor, session: Session, gestures: tuple[str, ...], smooth: int = 1,
                  repetitions: Sequence[int] | None = None) -> tuple[dict, np.ndarray]:
    """Figures and confusion of ``predictor`` on ``session``'s settled frames.

    ``repetitions`` restricts scoring to those repetitions (e.g. all but the
    one a recalibration used); labels are mapped to ``gestures`` by name.
    """
    remap = align_labels(session, gestures)
    rest = gestures.index("rest") if "rest" in gestures else None
    s = session.stream
    pred = decide(predictor, s, len(gestures), rest, smooth)
    keep = s.settled.copy()
    if repetitions is not None:
        keep &= np.isin(s.repetitions, np.asarray(list(repetitions)))
    if not np.any(keep):
        raise DataError(f"test source {session.name}: no settled frames to score")
    truth = remap[s.labels[keep]]
    fig = scores(truth, pred[keep], rest)
    return fig, confusion_matrix(truth, pred[keep], len(gestures))


def within_session(session: Session, rule: Rule, smooth: int = 1,
                   progress: Callable[[str], None] | None = None) -> dict:
    """Leave-one-repetition-out: fit ``rule`` on the other repetitions, score the held-out one.

    Returns the mean of each figure over folds, the per-fold figures
    (``folds``) and the confusion matrix summed over folds (rows = true).
    """
    feats = session.features
    gestures = feats.gestures
    rest = feats.rest_index
    n = len(gestures)
    s = session.stream
    confusion = np.zeros((n, n), dtype=np.int64)
    folds = []
    for i, (tr, te) in enumerate(leave_one_repetition_out(feats.repetitions)):
        if progress:
            progress(f"{session.name} fold {i + 1}")
        rep = int(feats.repetitions[te][0])
        predictor = rule(subset(feats, tr))
        pred = decide(predictor, s, n, rest, smooth)
        keep = s.settled & (s.repetitions == rep)
        fig = scores(s.labels[keep], pred[keep], rest)
        confusion += confusion_matrix(s.labels[keep], pred[keep], n)
        folds.append({"repetition": rep, "test_frames": int(keep.sum()), **fig})
    return {**mean_scores(folds), "folds": folds, "confusion": confusion.tolist()}


def cross_session(train: Session, tests: Sequence[Session], rule: Rule, smooth: int = 1,
                  predictor: Predictor | None = None) -> dict:
    """Fit ``rule`` on all of ``train`` (or use ``predictor``), score every test session.

    Returns the mean of each figure over the test sessions, one entry per
    session (``sessions``) and the summed confusion (rows = true, in the
    training source's gesture order).
    """
    if not tests:
        raise DataError("cross-session evaluation needs at least one test source")
    gestures = train.gestures
    model = predictor if predictor is not None else rule(train.features)
    n = len(gestures)
    confusion = np.zeros((n, n), dtype=np.int64)
    per = []
    for sess in tests:
        fig, conf = score_session(model, sess, gestures, smooth)
        confusion += conf
        per.append({"source": sess.name, **fig})
    return {**mean_scores(per), "sessions": per, "confusion": confusion.tolist(), "train": train.name}
