"""Recording → features → fitted model, and the cross-validated evaluation.

The signal chain runs on every frame at the recording's rate (the filter
state must see all of them); training and evaluation then use the frames
that survive the settle trim, thinned to ``feature_rate`` (the 1 Hz envelope
carries nothing new between 50 Hz samples, and fewer samples keep kNN fast).
"""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass, field
from typing import Callable

import numpy as np

from .baselines import RFFRidgeClassifier, RidgeClassifier
from .crossval import leave_one_repetition_out
from .envelope import RAW_PER_Q31, LowpassDesign, envelope_fixed, envelope_float
from .errors import ParameterError
from .knn import KNNClassifier, knn_sweep_accuracy, mahalanobis_map
from .metrics import active_error, balanced_accuracy, confusion_matrix, instability
from .model import METRICS, Model
from .normalization import check_normalization, normalize
from .proportional import RestGate, check_gate_parameters, magnitude
from .recording import Recording, check_repetitions, settle_mask
from .reduction import DSM, LVQ3

METHODS = ("knn", "dsm-knn", "lvq3-knn", "rr", "rr-rff")
#: Metrics for offline evaluation only; the firmware implements METRICS.
OFFLINE_METRICS = ("mahalanobis",)
WEIGHTINGS = ("uniform", "inv_sqrt", "inverse", "inv_square", "inv_cube")
REDUCTIONS = ("dsm", "lvq3", "none")
REDUCTION_OF_METHOD = {"knn": "none", "dsm-knn": "dsm", "lvq3-knn": "lvq3"}


@dataclass
class TrainingConfig:
    """Every choice that shapes a model; recorded in ``model.json``."""

    settle: float = 0.5
    feature_rate: float = 50.0
    envelope: str = "fixed"
    cutoff_hz: float = 1.0
    normalize: str = "none"
    metric: str = "euclidean"
    reduction: str = "dsm"
    prototypes: int | None = None
    iterations: int = 40
    iteration_unit: str = "pass"
    learning_rate: float = 0.01
    init: str = "mean"
    window: float = 0.2
    epsilon: float = 0.1
    k: int = 1
    weighting: str = "uniform"
    gain: float = 2.5
    offset_divisor: float = 5.0
    seed: int = 0
    rr_alpha: float = 1.0
    rff_components: int = 300
    rff_alpha: float = 1.0

    def check(self) -> None:
        check_normalization(self.normalize)
        check_gate_parameters(self.gain, self.offset_divisor)
        if self.metric not in METRICS + OFFLINE_METRICS:
            raise ParameterError(
                f"--metric must be one of {', '.join(METRICS + OFFLINE_METRICS)}, got {self.metric!r}"
            )
        if self.reduction not in REDUCTIONS:
            raise ParameterError(f"--reduction must be one of {', '.join(REDUCTIONS)}, got {self.reduction!r}")
        if self.envelope not in ("fixed", "float"):
            raise ParameterError(f"--envelope must be fixed or float, got {self.envelope!r}")
        if not (self.feature_rate > 0 and np.isfinite(self.feature_rate)):
            raise ParameterError(f"--feature-rate must be positive, got {self.feature_rate}")
        if self.iterations < 1:
            raise ParameterError(f"--iterations must be at least 1, got {self.iterations}")
        if self.prototypes is not None and self.prototypes < 1:
            raise ParameterError(f"--prototypes must be at least 1, got {self.prototypes}")
        if not (0 < self.learning_rate < 1):
            raise ParameterError(f"--learning-rate must lie in (0, 1), got {self.learning_rate}")
        if self.k < 1:
            raise ParameterError(f"--k must be at least 1, got {self.k}")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class Features:
    """Training frames: envelope (raw units), labels, repetitions."""

    envelope: np.ndarray
    labels: np.ndarray
    repetitions: np.ndarray
    gestures: tuple[str, ...]
    design: LowpassDesign
    frames_total: int = 0
    extra: dict = field(default_factory=dict)

    @property
    def rest_index(self) -> int | None:
        return self.gestures.index("rest") if "rest" in self.gestures else None


def compute_envelope(rec: Recording, design: LowpassDesign, kind: str = "fixed") -> np.ndarray:
    fn = envelope_fixed if kind == "fixed" else envelope_float
    return fn(rec.emg, design, rec.segments)


def extract_features(rec: Recording, config: TrainingConfig) -> Features:
    """Envelope every frame, then keep settled frames at ``feature_rate``."""
    config.check()
    check_repetitions(rec)
    design = LowpassDesign(sample_rate=rec.sample_rate, cutoff_hz=config.cutoff_hz)
    env = compute_envelope(rec, design, config.envelope)
    keep = settle_mask(rec, config.settle)
    step = max(1, int(round(rec.sample_rate / config.feature_rate)))
    keep &= (np.arange(rec.n_frames) % step) == 0
    feats = Features(
        envelope=env[keep],
        labels=rec.labels[keep],
        repetitions=rec.repetitions[keep],
        gestures=rec.gestures,
        design=design,
        frames_total=rec.n_frames,
    )
    missing = [g for i, g in enumerate(rec.gestures) if not np.any(feats.labels == i)]
    if missing:
        raise ParameterError(
            f"--settle {config.settle}: no frames of {', '.join(missing)} are left after trimming"
        )
    return feats


# -- fitting ---------------------------------------------------------------
def _reducer(kind: str, config: TrainingConfig):
    common = dict(
        n_prototypes=config.prototypes,
        iterations=config.iterations,
        iteration_unit=config.iteration_unit,
        learning_rate=config.learning_rate,
        init=config.init,
        seed=config.seed,
    )
    if kind == "dsm":
        return DSM(**common)
    if kind == "lvq3":
        return LVQ3(window=config.window, epsilon=config.epsilon, **common)
    raise ParameterError(f"unknown reduction {kind!r}")


def fit_prototypes(x: np.ndarray, y: np.ndarray, kind: str, config: TrainingConfig) -> tuple[np.ndarray, np.ndarray]:
    """Prototypes and their labels; ``none`` keeps every training sample."""
    if kind == "none":
        return x.copy(), y.copy()
    reducer = _reducer(kind, config).fit(x, y)
    return reducer.prototypes_, reducer.prototype_labels_


def fit_model(feats: Features, config: TrainingConfig, provenance: dict | None = None) -> Model:
    """Fit the deployable model (1-NN over prototypes + rest gate)."""
    config.check()
    if config.metric not in METRICS:
        raise ParameterError(
            f"--metric {config.metric} is for offline evaluation (myogen evaluate) only; "
            f"the firmware implements {', '.join(METRICS)}"
        )
    x = normalize(feats.envelope, config.normalize)
    gate = RestGate.fit(
        magnitude(feats.envelope),
        feats.labels,
        len(feats.gestures),
        feats.rest_index,
        config.gain,
        config.offset_divisor,
    )
    protos, labels = fit_prototypes(x, feats.labels, config.reduction, config)
    return _model(feats, config, protos, labels, gate, parameters=config.to_dict(), provenance=provenance or {})


def _model(feats: Features, config: TrainingConfig, protos, labels, gate: RestGate, **extra) -> Model:
    return Model(
        gestures=feats.gestures,
        channels=feats.envelope.shape[1],
        design=feats.design,
        normalization=config.normalize,
        metric=config.metric,
        prototypes=np.asarray(protos, dtype=np.float64),
        prototype_labels=np.asarray(labels, dtype=np.int64),
        gate=gate,
        **extra,
    )


# -- evaluation ------------------------------------------------------------
def _baseline_predict(method: str, x_tr, y_tr, x_te, config: TrainingConfig, rest_index) -> np.ndarray:
    """The paper's regression baselines (their own rest threshold, then the gate on top)."""
    if method == "rr":
        clf = RidgeClassifier(alpha=config.rr_alpha, rest_class=rest_index)
    else:
        clf = RFFRidgeClassifier(
            n_components=config.rff_components, alpha=config.rff_alpha, rest_class=rest_index, seed=config.seed
        )
    return clf.fit(x_tr, y_tr).predict(x_te)


def _fixed_point_predict(feats: Features, config: TrainingConfig, protos, labels, gate: RestGate, te) -> np.ndarray:
    """Predictions of the quantised fold model, by the bit-exact reference."""
    from .quantize import quantize
    from .reference import ReferencePredictor

    model = _model(feats, config, protos, labels, gate)
    env_q31 = np.rint(feats.envelope[te] * RAW_PER_Q31).astype(np.int64)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a saturated gate is said once, for the final model, not per fold
        fixed = quantize(model)
    return ReferencePredictor(fixed).decide(env_q31)["gesture"].astype(np.int64)


def _scores(y_true, y_pred) -> dict:
    return {
        "accuracy": float(np.mean(y_true == y_pred)),
        "balanced_accuracy": float(balanced_accuracy(y_true, y_pred)),
    }


def evaluate(
    feats: Features,
    config: TrainingConfig,
    methods: tuple[str, ...] = METHODS,
    progress: Callable[[str], None] | None = None,
    with_fixed: bool = True,
) -> dict:
    """Leave-one-repetition-out CV of each method, reduction on training folds only.

    For each method: mean accuracy and balanced accuracy over folds of the
    whole configured pipeline (rest gate included when ``gain > 0``), the
    same without the gate, per-fold figures, confusion matrix (summed over
    folds), active error and instability. For the 1-NN methods also the
    accuracy of the quantised model on the same folds (``accuracy_fixed``):
    what the firmware would score, to state what quantisation costs; and
    the share of test frames where it decides differently from the float
    model (``fixed_disagreement`` per fold, ``max_fixed_disagreement``).
    """
    config.check()
    for m in methods:
        if m not in METHODS:
            raise ParameterError(f"--methods: unknown method {m!r} (choose from {', '.join(METHODS)})")
    folds = leave_one_repetition_out(feats.repetitions)
    n_classes = len(feats.gestures)
    rest = feats.rest_index
    x_all = normalize(feats.envelope, config.normalize)
    mag_all = magnitude(feats.envelope)
    results: dict = {}
    for method in methods:
        per_fold = []
        confusion = np.zeros((n_classes, n_classes), dtype=np.int64)
        for fold_no, (tr, te) in enumerate(folds):
            if progress:
                progress(f"{method} fold {fold_no + 1}/{len(folds)}")
            gate = RestGate.fit(mag_all[tr], feats.labels[tr], n_classes, rest, config.gain, config.offset_divisor)
            y = feats.labels[te]
            fixed = None
            if method in REDUCTION_OF_METHOD:
                kind = REDUCTION_OF_METHOD[method]
                protos, labels = fit_prototypes(x_all[tr], feats.labels[tr], kind, config)
                k = config.k if kind == "none" else 1
                if config.metric == "mahalanobis":
                    # the covariance of the training fold, not of the few prototypes
                    _, whiten = mahalanobis_map(x_all[tr])
                    clf = KNNClassifier(k=k, metric="euclidean", weighting=config.weighting)
                    raw = clf.fit(protos @ whiten, labels).predict(x_all[te] @ whiten)
                else:
                    clf = KNNClassifier(k=k, metric=config.metric, weighting=config.weighting)
                    raw = clf.fit(protos, labels).predict(x_all[te])
                if k == 1 and with_fixed and config.metric in METRICS:
                    fixed = _fixed_point_predict(feats, config, protos, labels, gate, te)
            else:
                raw = _baseline_predict(method, x_all[tr], feats.labels[tr], x_all[te], config, rest)
            gated = raw.copy()
            if gate.enabled:
                gated[gate.is_rest(mag_all[te])] = rest
            confusion += confusion_matrix(y, gated, n_classes)
            fold = {"repetition": int(feats.repetitions[te][0]), "test_frames": int(len(te))}
            fold.update(_scores(y, gated))
            ungated = _scores(y, raw)
            fold["accuracy_no_gate"] = ungated["accuracy"]
            fold["balanced_accuracy_no_gate"] = ungated["balanced_accuracy"]
            if fixed is not None:
                fixed_scores = _scores(y, fixed)
                fold["accuracy_fixed"] = fixed_scores["accuracy"]
                fold["balanced_accuracy_fixed"] = fixed_scores["balanced_accuracy"]
                # what quantising changed: test frames where firmware and float model decide differently
                fold["fixed_disagreement"] = float(np.mean(fixed != gated))
            if rest is not None:
                fold["active_error"] = float(active_error(y, gated, rest))
            fold["instability"] = float(instability(y, gated))
            per_fold.append(fold)
        summary = {
            key: float(np.mean([f[key] for f in per_fold]))
            for key in per_fold[0]
            if key not in ("repetition", "test_frames")
        }
        if "fixed_disagreement" in summary:
            summary["max_fixed_disagreement"] = max(f["fixed_disagreement"] for f in per_fold)
        summary["folds"] = per_fold
        summary["confusion"] = confusion.tolist()
        results[method] = summary
    return {
        "methods": results,
        "gestures": list(feats.gestures),
        "folds": len(folds),
        "frames": int(len(feats.labels)),
        "parameters": config.to_dict(),
    }


def k_sweep(
    feats: Features,
    config: TrainingConfig,
    metrics: tuple[str, ...] | None = None,
    weightings: tuple[str, ...] = WEIGHTINGS,
    progress: Callable[[str], None] | None = None,
) -> dict:
    """Accuracy of kNN (no gate) against every k, per metric and weighting.

    The paper's sweep: leave one repetition out; within a fold each query's
    distances are sorted once and every k's vote is read from running class
    weights (:func:`myogen.knn.knn_sweep_accuracy`). k runs from 1 to the
    smallest training fold; ``relative_k`` is k over the mean training-fold size.
    """
    config.check()
    metrics = metrics or (config.metric,)
    folds = leave_one_repetition_out(feats.repetitions)
    x_all = normalize(feats.envelope, config.normalize)
    n_max = min(len(tr) for tr, _ in folds)
    ks = np.arange(1, n_max + 1)
    mean_train = float(np.mean([len(tr) for tr, _ in folds]))
    out = {"k": ks.tolist(), "relative_k": (ks / mean_train).tolist(), "curves": {}}
    for metric in metrics:
        for weighting in weightings:
            acc = np.zeros(len(ks))
            for i, (tr, te) in enumerate(folds):
                if progress:
                    progress(f"k sweep {metric}/{weighting} fold {i + 1}/{len(folds)}")
                acc += knn_sweep_accuracy(x_all[tr], feats.labels[tr], x_all[te], feats.labels[te], ks,
                                          metric=metric, weighting=weighting, n_classes=len(feats.gestures))
            acc /= len(folds)
            best = int(np.argmax(acc))
            out["curves"][f"{metric}/{weighting}"] = {
                "accuracy": [round(float(a), 6) for a in acc],
                "best_k": int(ks[best]),
                "best_accuracy": float(acc[best]),
                "accuracy_k1": float(acc[0]),
            }
    return out
