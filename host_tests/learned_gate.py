"""Models with a learned rest decision (per-gesture thresholds, several rest prototypes), for the tests."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np

from myogen.decision import DecisionConfig, fit_decision
from myogen.importers import demo_path, load
from myogen.model import Model
from myogen.pipeline import TrainingConfig, extract_features
from myogen.proportional import RestGate, magnitude

#: Spread over the synthetic streams' magnitudes (raw units) so that every branch of the decision occurs.
SPREAD = (0.0, 4.0, 9.0, 16.0, 30.0, 60.0)


def with_thresholds(model: Model, thresholds, labels=None, rule: str = "per_gesture") -> Model:
    """``model`` with per-gesture thresholds (and, optionally, new prototype labels)."""
    gate = dataclasses.replace(model.gate, rule=rule, thresholds=tuple(thresholds))
    labels = model.prototype_labels if labels is None else np.asarray(labels, dtype=np.int64)
    return dataclasses.replace(model, gate=gate, prototype_labels=labels)


def rest_heavy_labels(n_prototypes: int, n_gestures: int, n_rest: int = 4, rest: int = 0) -> np.ndarray:
    """``n_rest`` rest prototypes first, then the gestures in turn."""
    others = [c for c in range(n_gestures) if c != rest]
    return np.array([rest] * n_rest + [others[j % len(others)] for j in range(n_prototypes - n_rest)])


def demo_features(config: TrainingConfig | None = None):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rec = load(demo_path())
    return rec, extract_features(rec, config or TrainingConfig())


def fitted_model(feats, config: TrainingConfig | None = None, decision: DecisionConfig | None = None) -> Model:
    """The model `train` would deploy with a fitted rest decision (myogen.decision), built by hand."""
    config = config or TrainingConfig()
    fit = fit_decision(feats, config, decision or DecisionConfig())
    gate = RestGate.fit(magnitude(feats.envelope), feats.labels, len(feats.gestures), feats.rest_index,
                        config.gain, config.offset_divisor)
    gate = dataclasses.replace(gate, rule=fit.rule, thresholds=tuple(fit.thresholds))
    return Model(gestures=feats.gestures, channels=feats.envelope.shape[1], design=feats.design,
                 normalization=config.normalize, metric=config.metric, prototypes=fit.prototypes,
                 prototype_labels=fit.prototype_labels, gate=gate)
