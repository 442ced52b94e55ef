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

:func:`evaluate_across_sessions` is ``myogen evaluate --train ... --test ...``:
each of evaluate's methods (:func:`method_rule`) trained on all of the
training data with the configured rest decision, scored on every test
source.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable, Protocol, Sequence

import numpy as np

from .baselines import RFFRidgeClassifier, RidgeClassifier
from .crossval import leave_one_repetition_out
from .decision import DecisionConfig, DecisionModel, fit_decision
from .envelope import LowpassDesign
from .errors import DataError, ParameterError
from .knn import KNNClassifier, mahalanobis_map, nearest_index
from .metrics import balanced_accuracy, confusion_matrix, false_activation, gesture_accuracy
from .normalization import normalize
from .pipeline import (METHODS, REDUCTION_OF_METHOD, Features, TrainingConfig, compute_envelope, extract_features,
                       feature_step, fit_prototypes)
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

    Returns :func:`score_sessions`'s figures and the training source's name (``train``).
    """
    if not tests:
        raise DataError("cross-session evaluation needs at least one test source")
    model = predictor if predictor is not None else rule(train.features)
    return {**score_sessions(model, tests, train.gestures, smooth), "train": train.name}


def score_sessions(model: Predictor, tests: Sequence[Session], gestures: tuple[str, ...],
                   smooth: int = 1) -> dict:
    """Score ``model`` on every test session.

    Returns the mean of each figure over the test sessions, one entry per
    session (``sessions``: its figures, scored ``frames`` and ``confusion``)
    and the confusion summed over them (rows = true, in ``gestures``' order).
    """
    if not tests:
        raise DataError("cross-session evaluation needs at least one test source")
    n = len(gestures)
    confusion = np.zeros((n, n), dtype=np.int64)
    per = []
    for sess in tests:
        fig, conf = score_session(model, sess, gestures, smooth)
        confusion += conf
        per.append({"source": sess.name, **fig, "frames": int(conf.sum()), "confusion": conf.tolist()})
    return {**mean_scores(per), "sessions": per, "confusion": confusion.tolist()}


# -- `myogen evaluate --train ... --test ...` ---------------------------------------------
def fit_rest_decision(feats: Features, config: TrainingConfig, reduction: str) -> DecisionModel:
    """The configured rest decision and its prototypes, fitted on all of ``feats``.

    The one place the cross-session evaluation fits a rest decision: the
    decision a trained model deploys (--rule, --max-false-activation,
    --rest-prototypes; see :meth:`myogen.decision.DecisionConfig.of`).
    """
    reduced = replace(config, reduction=reduction)
    return fit_decision(feats, reduced, DecisionConfig.of(reduced))


@dataclass(frozen=True)
class MethodPredictor:
    """One of evaluate's methods: its classifier's winner, then the rest decision's thresholds."""

    classify: Callable[[np.ndarray], np.ndarray]  # normalised features -> gesture indices
    thresholds: np.ndarray  # per gesture, raw magnitude units (the rest gesture's is 0)
    rest_index: int | None
    normalization: str = "none"

    def predict(self, envelope: np.ndarray) -> np.ndarray:
        env = np.asarray(envelope, dtype=np.float64)
        out = np.asarray(self.classify(normalize(env, self.normalization)), dtype=np.int64)
        if self.rest_index is not None:
            out[magnitude(env) < self.thresholds[out]] = self.rest_index
        return out


def method_rule(method: str, config: TrainingConfig) -> Rule:
    """``method`` (one of :data:`myogen.pipeline.METHODS`) as :func:`myogen.pipeline.evaluate` runs it.

    The 1-NN methods search their own prototypes (knn: every training
    frame, with --k and --weighting) with --metric; rr and rr-rff are the
    regression baselines. Every method then applies the configured rest
    decision (:func:`fit_rest_decision`; for rr and rr-rff the one fitted
    with the configured --reduction), like evaluate's gate on every method.
    """
    if method not in METHODS:
        raise ParameterError(f"--methods: unknown method {method!r} (choose from {', '.join(METHODS)})")

    def fit(feats: Features) -> MethodPredictor:
        rest = feats.rest_index
        decision = fit_rest_decision(feats, config, REDUCTION_OF_METHOD.get(method, config.reduction))
        if method in REDUCTION_OF_METHOD:
            k = config.k if method == "knn" else 1
            protos, labels = decision.prototypes, decision.prototype_labels
            if config.metric == "mahalanobis":
                # the covariance of the training data, not of the few prototypes (as evaluate does)
                _, whiten = mahalanobis_map(normalize(feats.envelope, config.normalize))
                clf = KNNClassifier(k=k, metric="euclidean", weighting=config.weighting).fit(protos @ whiten, labels)
                classify = lambda x: clf.predict(x @ whiten)  # noqa: E731
            else:
                clf = KNNClassifier(k=k, metric=config.metric, weighting=config.weighting).fit(protos, labels)
                classify = clf.predict
        else:
            if method == "rr":
                clf = RidgeClassifier(alpha=config.rr_alpha, rest_class=rest)
            else:
                clf = RFFRidgeClassifier(n_components=config.rff_components, alpha=config.rff_alpha,
                                         rest_class=rest, seed=config.seed)
            clf.fit(normalize(feats.envelope, config.normalize), feats.labels)
            classify = clf.predict
        return MethodPredictor(classify, np.asarray(decision.thresholds, dtype=np.float64), rest, config.normalize)

    return fit


def load_test_session(rec: Recording, config: TrainingConfig, name: str) -> Session:
    """A source to score: its full-rate stream and settled frames (nothing is fitted on it).

    Unlike :func:`load_session` it skips the training checks (prototype
    shares, reduction cost): only that every gesture has settled frames.
    """
    design = LowpassDesign(sample_rate=rec.sample_rate, cutoff_hz=config.cutoff_hz)
    env = compute_envelope(rec, design, config.envelope)
    thin = (np.arange(rec.n_frames) % feature_step(rec.sample_rate, config.feature_rate)) == 0
    settled = settle_mask(rec, config.settle)[thin]
    stream = Stream(env[thin], rec.labels[thin], rec.repetitions[thin], rec.segments[thin], settled)
    counts = np.bincount(stream.labels[settled], minlength=len(rec.gestures))
    for g, c in zip(rec.gestures, counts):
        if c == 0:
            raise DataError(f"test source {name}: gesture {g!r} has no frames to score after the "
                            f"--settle {config.settle:g} s trim at --feature-rate {config.feature_rate:g} Hz")
    feats = Features(stream.envelope[settled], stream.labels[settled], stream.repetitions[settled], rec.gestures,
                     design, rec.n_frames)
    return Session(name, feats, stream)


def check_test_source(train: Recording, test: Recording, name: str) -> None:
    """Refuse a test source the trained model cannot be scored on: another rate, other gestures.

    Gestures are matched by name; a test source must have exactly the
    training data's gestures (in any order). Extra gestures are refused
    rather than dropped: the model would call them something, and which
    gestures are compared should be the user's choice (--gestures).
    """
    if test.sample_rate != train.sample_rate:
        raise DataError(f"test source {name} is recorded at {test.sample_rate:g} Hz but the training data at "
                        f"{train.sample_rate:g} Hz; the model's filter is designed for one rate")
    missing = [g for g in train.gestures if g not in test.gestures]
    if missing:
        raise DataError(f"test source {name} lacks {_listed(missing)}, which the training data has")
    extra = [g for g in test.gestures if g not in train.gestures]
    if extra:
        raise DataError(f"test source {name} has {_listed(extra)}, which the training data has not "
                        "(choose the shared gestures with --gestures)")


def _listed(gestures: Sequence[str]) -> str:
    return ("gesture " if len(gestures) == 1 else "gestures ") + ", ".join(repr(g) for g in gestures)


def evaluate_across_sessions(train: Recording, tests: Sequence[tuple[str, Recording]], config: TrainingConfig,
                             methods: Sequence[str] = METHODS, progress: Callable[[str], None] | None = None) -> dict:
    """Train each method on all of ``train``; score every ``(name, recording)`` test source.

    Scoring uses the settled frames at the feature rate (decided on the
    full stream, as the device would). Per method: the mean over the test
    sources of ``accuracy``, ``balanced_accuracy``, ``false_activation``
    (rest frames predicted as a gesture) and ``gesture_accuracy`` (gesture
    frames predicted right), the ``confusion`` summed over them (rows =
    true gesture, in the training data's gesture order) and one entry per
    source under ``sessions``. Everything is checked before any fitting.
    """
    say = progress or (lambda message: None)
    config.check()
    for m in methods:
        if m not in METHODS:
            raise ParameterError(f"--methods: unknown method {m!r} (choose from {', '.join(METHODS)})")
    if not methods:
        raise ParameterError("--methods names no method")
    if not tests:
        raise DataError("cross-session evaluation needs at least one test source")
    for name, rec in tests:
        check_test_source(train, rec, name)
    feats = extract_features(train, config)
    if "knn" in methods and config.k > len(feats.labels):
        raise ParameterError(f"--k {config.k} is more than the {len(feats.labels)} training frames")
    reductions = {REDUCTION_OF_METHOD.get(m, config.reduction) for m in methods} - {"none"}
    for kind in sorted(reductions):
        config.check_cost(len(feats.labels), len(feats.gestures), kind)
    sessions = []
    for i, (name, rec) in enumerate(tests):
        say(f"envelope of test source {name} {i + 1}/{len(tests)}")
        sessions.append(load_test_session(rec, config, name))
    results = {}
    for i, method in enumerate(methods):
        say(f"{method}: training on {len(feats.labels)} frames, scoring {len(tests)} test source(s) "
            f"{i + 1}/{len(methods)}")
        results[method] = score_sessions(method_rule(method, config)(feats), sessions, feats.gestures)
    return {
        "mode": "cross_session",
        "methods": results,
        "gestures": list(feats.gestures),
        "frames": int(len(feats.labels)),
        "test_sources": [name for name, _ in tests],
        "parameters": config.to_dict(),
    }
