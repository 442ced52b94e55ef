"""Quantisation changes a decision on at most 1 % of any fold's frames.

On real sessions (myo-readings and Côté-Allard, default training) the
cross-validation reports, per fold, the share of test frames where the
fixed-point model (the bit-exact reference) decides differently from the
float model. DSM can push a prototype beyond the features; the quantiser
used to clip it, which on myo-readings 21547-2 made a fold disagree on
8.9 % of its frames (and 48 % on a held-out session). The sessions here
include those where the default model has a prototype beyond the features.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from myogen.importers import load
from myogen.pipeline import TrainingConfig, evaluate, extract_features, fit_model
from myogen.quantize import quantize

#: The stated bound: at most this share of a fold's test frames may change decision. Measured with the
#: default (learned) rest decision: at most 0.46 % on myo-readings, 0.70 % on Male11 (an escaped prototype
#: widens the feature range, so the scale is coarser); 0.45 % everywhere with the paper's gate.
MAX_DISAGREEMENT = 0.01

MYO = [f"myo-readings-subset/_readings_right_hand/{s}-{i}"
       for s in ("12345", "19999", "21547", "45612") for i in (1, 2, 3)]
#: Côté-Allard sessions whose folds disagreed most before (clipped prototypes), and the closest to the bound.
COTE = [
    "cote-allard-myoarmband/EvaluationDataset/Male10/training0",
    "cote-allard-myoarmband/EvaluationDataset/Male11/training0",
    "cote-allard-myoarmband/PreTrainingDataset/Male6/training0",
    "cote-allard-myoarmband/EvaluationDataset/Female1/Test0",
]
#: Sessions whose default model has a prototype coordinate beyond every feature.
ESCAPED = ["myo-readings-subset/_readings_right_hand/21547-2",
           "cote-allard-myoarmband/EvaluationDataset/Male11/training0"]


def _features(shared_datasets, session: str):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # 19999-2 has a malformed line, reported elsewhere
        rec = load(shared_datasets / session)
    return extract_features(rec, TrainingConfig())


@pytest.mark.parametrize("session", MYO + COTE, ids=lambda s: s.split("/", 1)[1])
def test_fixed_point_decides_like_the_float_model(shared_datasets, session):
    result = evaluate(_features(shared_datasets, session), TrainingConfig(), ("dsm-knn",))["methods"]["dsm-knn"]
    per_fold = [f["fixed_disagreement"] for f in result["folds"]]
    assert result["max_fixed_disagreement"] == max(per_fold)
    assert result["max_fixed_disagreement"] <= MAX_DISAGREEMENT, per_fold


@pytest.mark.parametrize("session", ESCAPED, ids=lambda s: s.split("/", 1)[1])
def test_prototypes_beyond_the_features_are_represented(shared_datasets, session):
    """The sessions above do exercise the case: a prototype outside the feature range, kept exactly."""
    model = fit_model(_features(shared_datasets, session), TrainingConfig())
    fixed = quantize(model)
    p = fixed.prototype_array()
    assert p.min() < fixed.feature_min or p.max() > fixed.feature_max
    assert np.array_equal(p, np.rint(model.prototypes * fixed.value_scale))
