"""The training pipeline: settle trim, float vs fixed point, sweeps, CV hygiene."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from myogen.errors import ParameterError
from myogen.importers import demo_path, load
from myogen.pipeline import TrainingConfig, evaluate, extract_features, fit_model, k_sweep
from myogen.recording import settle_mask


@pytest.fixture(scope="module")
def demo():
    return load(demo_path())


@pytest.fixture(scope="module")
def demo_features(demo):
    return extract_features(demo, TrainingConfig())


def test_fixed_point_inference_agrees_with_float_training(demo_features):
    """Training sees the device's envelope; quantising the model costs under half a point."""
    r = evaluate(demo_features, TrainingConfig(), ("dsm-knn", "knn"))["methods"]
    for method in ("dsm-knn", "knn"):
        assert abs(r[method]["accuracy_fixed"] - r[method]["accuracy"]) < 0.005, method
        assert r[method]["accuracy_no_gate"] > 0.9


def test_float_envelope_training_is_close_to_fixed(demo):
    fixed = evaluate(extract_features(demo, TrainingConfig()), TrainingConfig(), ("dsm-knn",))
    floating = evaluate(extract_features(demo, TrainingConfig(envelope="float")), TrainingConfig(envelope="float"),
                        ("dsm-knn",), with_fixed=False)
    a = fixed["methods"]["dsm-knn"]["accuracy_no_gate"]
    b = floating["methods"]["dsm-knn"]["accuracy_no_gate"]
    assert abs(a - b) < 0.01


def test_settle_trim_removes_the_frames_after_each_label_change(demo):
    keep = settle_mask(demo, 0.5)  # 100 frames at 200 Hz
    change = np.flatnonzero(np.diff(demo.labels) != 0) + 1
    assert len(change) > 20
    for c in change:
        assert not keep[c : c + 100].any()
        run_continues = np.all(demo.labels[c : c + 150] == demo.labels[c])
        same_segment = np.all(demo.segments[c : c + 150] == demo.segments[c])
        if run_continues and same_segment:
            assert keep[c + 100 : c + 150].all()
    assert not keep[:100].any()  # the start of the recording: the filter is still charging


def test_settle_trim_matters_on_the_envelope(demo):
    """The 1 Hz envelope lags: scoring the frames right after a change costs accuracy."""
    cfg0, cfg5 = TrainingConfig(settle=0.0), TrainingConfig(settle=0.5)
    a0 = evaluate(extract_features(demo, cfg0), cfg0, ("dsm-knn",), with_fixed=False)["methods"]["dsm-knn"]
    a5 = evaluate(extract_features(demo, cfg5), cfg5, ("dsm-knn",), with_fixed=False)["methods"]["dsm-knn"]
    assert a5["accuracy_no_gate"] - a0["accuracy_no_gate"] > 0.03


def test_k_sweep_at_k1_is_the_1nn_accuracy(demo):
    cfg = TrainingConfig(feature_rate=10.0)
    feats = extract_features(demo, cfg)
    sweep = k_sweep(feats, cfg, weightings=("uniform", "inverse"))
    knn = evaluate(feats, cfg, ("knn",), with_fixed=False)["methods"]["knn"]["accuracy_no_gate"]
    for curve in sweep["curves"].values():
        assert curve["accuracy_k1"] == pytest.approx(knn, abs=1e-12)
        assert len(curve["accuracy"]) == len(sweep["k"]) == sweep["k"][-1]
        assert curve["best_accuracy"] >= curve["accuracy_k1"]
    assert sweep["relative_k"][0] < 0.01 < sweep["relative_k"][-1] <= 1.0
    # with every sample voting, uniform kNN predicts the majority class (rest)
    rest_share = np.mean(feats.labels == feats.gestures.index("rest"))
    assert sweep["curves"]["euclidean/uniform"]["accuracy"][-1] == pytest.approx(rest_share, abs=0.05)


def test_reduction_is_fitted_on_training_folds_only(demo_features, monkeypatch):
    import myogen.pipeline as pipeline

    seen = []
    real = pipeline.fit_prototypes

    def spy(x, y, kind, config):
        seen.append(len(x))
        return real(x, y, kind, config)

    monkeypatch.setattr(pipeline, "fit_prototypes", spy)
    evaluate(demo_features, TrainingConfig(), ("dsm-knn",), with_fixed=False)
    n = len(demo_features.labels)
    reps = demo_features.repetitions
    expected = sorted(int(np.sum(reps != r)) for r in np.unique(reps))
    assert sorted(seen) == expected and all(s < n for s in seen)


def test_mahalanobis_is_offline_only(demo_features):
    with pytest.raises(ParameterError, match="offline"):
        fit_model(demo_features, TrainingConfig(metric="mahalanobis"))
    r = evaluate(demo_features, TrainingConfig(metric="mahalanobis"), ("knn",))["methods"]["knn"]
    assert "accuracy_fixed" not in r and r["accuracy_no_gate"] > 0.8


@pytest.mark.parametrize("session", ["12345-1", "21547-3"])
def test_settle_costs_points_on_myo_readings(shared_datasets, session):
    """The issue's measurement: no 0.5 s trim costs about 10-14 points on myo-readings."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rec = load(shared_datasets / "myo-readings-subset" / "_readings_right_hand" / session)
    acc = {}
    for settle in (0.0, 0.5):
        cfg = TrainingConfig(settle=settle)
        acc[settle] = evaluate(extract_features(rec, cfg), cfg, ("dsm-knn",), with_fixed=False)["methods"][
            "dsm-knn"]["accuracy_no_gate"]
    assert acc[0.5] - acc[0.0] > 0.05, acc
