"""Ridge regression baselines (RR, RR-RFF): closed form, rest threshold, intensity."""

import numpy as np
import pytest
from scipy.spatial.distance import pdist

from myogen.baselines import RFFRidgeClassifier, RidgeClassifier
from myogen.errors import ParameterError
from myogen.estimator import clone

CENTRES = np.array([[0.0, 0.0, 0.0], [6.0, 0.0, 0.0], [0.0, 6.0, 0.0], [0.0, 0.0, 6.0]])


def _gestures(seed, n=100, noise=0.3):
    """Rest (class 0) at the origin, three gestures along the axes, as envelope features."""
    rng = np.random.default_rng(seed)
    y = np.repeat(np.arange(4), n)
    X = CENTRES[y] + noise * rng.normal(size=(4 * n, 3))
    return X, y


def test_ridge_closed_form_and_targets():
    X, y = _gestures(0)
    clf = RidgeClassifier(alpha=2.5, rest_class=0).fit(X, y)
    A = np.hstack([X, np.ones((X.shape[0], 1))])
    T = np.stack([(y == c).astype(float) for c in (1, 2, 3)], axis=1)  # rest: all zeros
    B = np.linalg.solve(A.T @ A + 2.5 * np.eye(4), A.T @ T)
    np.testing.assert_allclose(clf.coef_, B, rtol=1e-10, atol=1e-12)
    assert clf.output_classes_.tolist() == [1, 2, 3]
    np.testing.assert_allclose(clf.decision_function(X[:5]), A[:5] @ B, rtol=1e-10, atol=1e-12)


def test_ridge_learns_separable_gestures_and_rest():
    X, y = _gestures(1)
    clf = RidgeClassifier(rest_class=0).fit(X, y)
    assert clf.score(X, y) == 1.0
    Xt, yt = _gestures(2)
    np.testing.assert_array_equal(clf.predict(Xt), yt)


def test_rest_threshold():
    X, y = _gestures(3)
    q = np.array([[0.0, 0.0, 0.0], [6.0, 0.0, 0.0], [2.4, 0.0, 0.0], [3.6, 0.0, 0.0]])
    clf = RidgeClassifier(rest_class=0, threshold=0.5).fit(X, y)
    S = clf.decision_function(q)
    assert S[0].max() < 0.5 and S[1].max() > 0.5
    pred = clf.predict(q)
    assert pred[0] == 0 and pred[1] == 1
    # the rule: rest exactly where the largest output is below the threshold
    np.testing.assert_array_equal(pred == 0, S.max(axis=1) < 0.5)
    assert set(pred[2:]) <= {0, 1} and pred[2] == 0 and pred[3] == 1  # about 0.4 and 0.6
    never = RidgeClassifier(rest_class=0, threshold=-np.inf).fit(X, y).predict(q)
    assert 0 not in never.tolist()
    always = RidgeClassifier(rest_class=0, threshold=10.0).fit(X, y).predict(q)
    assert always.tolist() == [0, 0, 0, 0]


def test_no_rest_class_means_one_hot_outputs_and_no_threshold():
    X, y = _gestures(4)
    clf = RidgeClassifier(threshold=10.0).fit(X, y)  # the threshold plays no role
    assert clf.output_classes_.tolist() == [0, 1, 2, 3]
    assert clf.decision_function(X).shape == (X.shape[0], 4)
    assert clf.score(X, y) > 0.95  # rest is an output of its own now


def test_intensity_is_the_clipped_winning_output():
    X, y = _gestures(5)
    clf = RidgeClassifier(rest_class=0).fit(X, y)
    levels = np.array([0.0, 0.6, 0.8, 1.0, 3.0])
    q = levels[:, None] * CENTRES[2]
    inten = clf.predict_intensity(q)
    assert inten[0] == 0.0  # rest
    assert 0.0 < inten[1] < inten[2] < inten[3] <= 1.0  # a linear model: grows with the effort
    assert inten[3] == pytest.approx(1.0, abs=0.05)
    assert inten[4] == 1.0  # clipped
    assert inten[1] == pytest.approx(0.6, abs=0.1)


def test_rff_solves_what_a_linear_ridge_cannot():
    rng = np.random.default_rng(6)
    r = np.r_[rng.uniform(0, 1, 300), rng.uniform(2, 3, 300)]
    phi = rng.uniform(0, 2 * np.pi, 600)
    X = np.column_stack([r * np.cos(phi), r * np.sin(phi)])
    y = np.r_[np.zeros(300, dtype=int), np.ones(300, dtype=int)]  # disc inside a ring
    linear = RidgeClassifier().fit(X, y).score(X, y)
    rff = RFFRidgeClassifier(n_components=300, seed=0).fit(X, y)
    assert linear < 0.8
    assert rff.score(X, y) > 0.97
    assert rff.random_weights_.shape == (2, 300) and rff.random_offset_.shape == (300,)
    assert np.all((rff.random_offset_ >= 0) & (rff.random_offset_ < 2 * np.pi))


def test_rff_median_heuristic_and_seed():
    X, y = _gestures(7, n=50)  # 200 rows: the heuristic uses all of them
    clf = RFFRidgeClassifier(rest_class=0).fit(X, y)
    assert clf.sigma_ == pytest.approx(np.median(pdist(X)), rel=1e-9)
    same = RFFRidgeClassifier(rest_class=0).fit(X, y)
    assert np.array_equal(clf.coef_, same.coef_)
    other = RFFRidgeClassifier(rest_class=0, seed=1).fit(X, y)
    assert not np.array_equal(clf.random_weights_, other.random_weights_)
    fixed = RFFRidgeClassifier(rest_class=0, sigma=2.0).fit(X, y)
    assert fixed.sigma_ == 2.0
    # W ~ N(0, 1/sigma^2): the same standard normal draws, scaled by 1/sigma
    np.testing.assert_allclose(fixed.random_weights_ * 2.0, clf.random_weights_ * clf.sigma_)
    assert clf.score(X, y) == 1.0


def test_rff_feature_map():
    X, y = _gestures(8, n=20)
    clf = RFFRidgeClassifier(n_components=50, sigma=1.5, rest_class=0).fit(X, y)
    Z = clf._features(X[:4])
    expected = np.sqrt(2.0 / 50) * np.cos(X[:4] @ clf.random_weights_ + clf.random_offset_)
    np.testing.assert_allclose(Z, expected, rtol=1e-12)


def test_large_n_is_fine():
    rng = np.random.default_rng(9)
    y = rng.integers(0, 4, size=80000)
    X = CENTRES[y] + 0.5 * rng.normal(size=(80000, 3))
    clf = RFFRidgeClassifier(n_components=300, rest_class=0).fit(X, y)
    assert clf.score(X[:2000], y[:2000]) > 0.99


@pytest.mark.parametrize("cls", [RidgeClassifier, RFFRidgeClassifier])
def test_parameter_checks_and_protocol(cls):
    X, y = _gestures(10, n=20)
    with pytest.raises(ParameterError, match="rest"):
        cls(rest_class=7).fit(X, y)
    with pytest.raises(ParameterError):
        cls(alpha=-1.0).fit(X, y)
    model = cls(alpha=0.5, rest_class=0)
    assert model.get_params()["alpha"] == 0.5
    twin = clone(model).set_params(threshold=0.3)
    assert twin.threshold == 0.3 and model.threshold == 0.5
    assert model.fit(X, y) is model
    X0 = X.copy()
    model.predict(X)
    assert np.array_equal(X, X0)
