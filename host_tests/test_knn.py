"""kNN classifier and the all-k sweep: hand cases, tie rules, a brute-force reference."""

import numpy as np
import pytest
from scipy.spatial.distance import cdist

import myogen.knn as knn_mod
from myogen.errors import ParameterError
from myogen.estimator import NotFittedError, clone
from myogen.knn import (METRICS, WEIGHTINGS, KNNClassifier, knn_sweep, mahalanobis_map,
                        pairwise_distances)

SCIPY_METRIC = {"euclidean": "euclidean", "manhattan": "cityblock", "chebyshev": "chebyshev"}


def _reference_predict(X_train, y_train, X_test, k, metric, weighting):
    """Slow, obvious kNN: full distances, stable sort, sequential weighted vote."""
    if metric == "euclidean":  # rank by, and weigh from, the exact squared distance
        D = cdist(X_test, X_train, "sqeuclidean")
        weight = {0.5: lambda r: 1 / np.sqrt(np.sqrt(r)), 1.0: lambda r: 1 / np.sqrt(r),
                  2.0: lambda r: 1 / r, 3.0: lambda r: 1 / (r * np.sqrt(r))}
    else:
        D = cdist(X_test, X_train, SCIPY_METRIC[metric])
        weight = {0.5: lambda d: 1 / np.sqrt(d), 1.0: lambda d: 1 / d,
                  2.0: lambda d: 1 / (d * d), 3.0: lambda d: 1 / (d * d * d)}
    p = WEIGHTINGS[weighting]
    classes = np.unique(y_train)
    out = []
    for row in D:
        nn = np.argsort(row, kind="stable")[:k]
        d = row[nn]
        score = {c: 0.0 for c in classes}
        if p == 0.0:
            for i in nn:
                score[y_train[i]] += 1.0
        elif np.any(d == 0):
            for i, di in zip(nn, d):
                if di == 0:
                    score[y_train[i]] += 1.0
        else:
            for i, di in zip(nn, d):
                score[y_train[i]] += weight[p](di)
        best = max(score.values())
        out.append(min(c for c in classes if score[c] == best))
    return np.array(out)


def _integer_data(seed, n_train=40, n_test=25, d=3, n_classes=4):
    """Small-integer features: many equal distances and exact matches (ties everywhere)."""
    rng = np.random.default_rng(seed)
    X_train = rng.integers(0, 4, size=(n_train, d)).astype(float)
    y_train = rng.integers(0, n_classes, size=n_train)
    X_test = np.vstack([rng.integers(0, 4, size=(n_test - 5, d)), X_train[:5]]).astype(float)
    return X_train, y_train, X_test


# --- hand-checkable cases ---------------------------------------------------------------


def test_weightings_by_hand():
    # query at 0; neighbours at distance 1 (class 0), 2 and 3 (class 1); k = 3
    X = np.array([[1.0], [2.0], [3.0]])
    y = np.array([0, 1, 1])
    q = np.array([[0.0]])
    expected = {
        "uniform": 1,      # 1 vs 2 votes
        "inv_sqrt": 1,     # 1 vs 1/sqrt2 + 1/sqrt3 = 1.28
        "inverse": 0,      # 1 vs 1/2 + 1/3 = 0.83
        "inv_square": 0,   # 1 vs 1/4 + 1/9
        "inv_cube": 0,
    }
    for weighting, label in expected.items():
        clf = KNNClassifier(k=3, weighting=weighting).fit(X, y)
        assert clf.predict(q)[0] == label, weighting
        assert knn_sweep(X, y, q, [3], weighting=weighting)[0, 0] == label


def test_metrics_by_hand():
    # (3, 0) vs (2, 2) from the origin: L1 3 < 4, but L2 3 > 2.83 and Linf 3 > 2
    X = np.array([[3.0, 0.0], [2.0, 2.0]])
    y = np.array([0, 1])
    q = np.array([[0.0, 0.0]])
    assert KNNClassifier(metric="manhattan").fit(X, y).predict(q)[0] == 0
    assert KNNClassifier(metric="euclidean").fit(X, y).predict(q)[0] == 1
    assert KNNClassifier(metric="chebyshev").fit(X, y).predict(q)[0] == 1
    D = pairwise_distances(q, X, "euclidean")
    np.testing.assert_allclose(D, [[3.0, np.sqrt(8.0)]])
    assert pairwise_distances(q, X, "manhattan").tolist() == [[3.0, 4.0]]
    assert pairwise_distances(q, X, "chebyshev").tolist() == [[3.0, 2.0]]


def test_k1_tie_goes_to_lowest_training_index():
    X = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, 5.0]])
    y = np.array([2, 0, 1])
    q = np.array([[0.0, 0.0]])  # equidistant from rows 0 and 1
    for metric in METRICS[:3]:
        assert KNNClassifier(metric=metric).fit(X, y).predict(q)[0] == 2
        assert knn_sweep(X, y, q, [1], metric=metric)[0, 0] == 2
    # reversed row order: the other label wins
    assert KNNClassifier().fit(X[[1, 0, 2]], y[[1, 0, 2]]).predict(q)[0] == 0


def test_duplicate_training_rows_tie_to_lowest_index():
    X = np.array([[0.0], [1.0], [1.0]])
    y = np.array([0, 2, 1])
    assert KNNClassifier().fit(X, y).predict([[1.0]])[0] == 2
    assert KNNClassifier().fit(X[[0, 2, 1]], y[[0, 2, 1]]).predict([[1.0]])[0] == 1


def test_class_tie_goes_to_lowest_class():
    X = np.array([[-1.0], [1.0]])
    y = np.array([3, 1])
    for weighting in WEIGHTINGS:
        clf = KNNClassifier(k=2, weighting=weighting).fit(X, y)
        assert clf.predict([[0.0]])[0] == 1, weighting
        assert knn_sweep(X, y, [[0.0]], [2], weighting=weighting, n_classes=4)[0, 0] == 1


def test_exact_match_takes_all_the_weight():
    X = np.array([[0.0], [0.1], [0.2]])
    y = np.array([0, 1, 1])
    q = np.array([[0.0]])
    for weighting in ("inv_sqrt", "inverse", "inv_square", "inv_cube"):
        assert KNNClassifier(k=3, weighting=weighting).fit(X, y).predict(q)[0] == 0
    assert KNNClassifier(k=3, weighting="uniform").fit(X, y).predict(q)[0] == 1
    # several exact matches: they vote among themselves, one vote each
    X2 = np.array([[0.0], [0.0], [0.0], [0.001]])
    y2 = np.array([2, 1, 1, 2])
    assert KNNClassifier(k=4, weighting="inverse").fit(X2, y2).predict(q)[0] == 1
    assert KNNClassifier(k=2, weighting="inverse").fit(X2, y2).predict(q)[0] == 1  # 2 vs 1 tie
    assert knn_sweep(X2, y2, q, [1, 2, 3, 4], weighting="inv_cube").ravel().tolist() == [2, 1, 1, 1]


# --- against a brute-force reference ----------------------------------------------------


@pytest.mark.parametrize("metric", ["euclidean", "manhattan", "chebyshev"])
@pytest.mark.parametrize("weighting", list(WEIGHTINGS))
def test_matches_bruteforce_reference_with_ties(metric, weighting):
    X_train, y_train, X_test = _integer_data(7)
    for k in (1, 2, 3, 5, 8, 17, 40):
        got = KNNClassifier(k=k, metric=metric, weighting=weighting).fit(X_train, y_train)
        ref = _reference_predict(X_train, y_train, X_test, k, metric, weighting)
        np.testing.assert_array_equal(got.predict(X_test), ref, err_msg=f"k={k}")


# --- the sweep ---------------------------------------------------------------------------


@pytest.mark.parametrize("metric", METRICS)
@pytest.mark.parametrize("weighting", list(WEIGHTINGS))
@pytest.mark.parametrize("kind", ["float", "integer"])
def test_sweep_equals_per_k_classifier_exactly(metric, weighting, kind):
    if kind == "float":
        rng = np.random.default_rng(3)
        X_train = rng.normal(size=(45, 4))
        y_train = rng.integers(0, 5, size=45)
        X_test = np.vstack([rng.normal(size=(25, 4)), X_train[:3]])
    else:
        X_train, y_train, X_test = _integer_data(11, n_train=45, n_test=28, d=4, n_classes=5)
    ks = list(range(1, X_train.shape[0] + 1))
    sweep = knn_sweep(X_train, y_train, X_test, ks, metric, weighting, n_classes=5)
    assert sweep.shape == (len(ks), X_test.shape[0])
    for i, k in enumerate(ks):
        clf = KNNClassifier(k=k, metric=metric, weighting=weighting).fit(X_train, y_train)
        np.testing.assert_array_equal(sweep[i], clf.predict(X_test), err_msg=f"k={k}")
    assert len(np.unique(sweep)) > 1  # the data is not degenerate


def test_sweep_any_k_order_and_absent_classes():
    X_train, y_train, X_test = _integer_data(5, n_classes=3)
    y_train = y_train * 2  # labels 0, 2, 4: classes 1 and 3 never occur
    ks = [7, 1, 30, 2]
    sweep = knn_sweep(X_train, y_train, X_test, ks, "manhattan", "inverse", n_classes=6)
    assert set(np.unique(sweep)) <= {0, 2, 4}
    for row, k in zip(sweep, ks):
        clf = KNNClassifier(k=k, metric="manhattan", weighting="inverse").fit(X_train, y_train)
        np.testing.assert_array_equal(row, clf.predict(X_test))


def test_chunking_does_not_change_results(monkeypatch):
    rng = np.random.default_rng(0)
    X_train = rng.normal(size=(300, 5))
    y_train = rng.integers(0, 4, size=300)
    X_test = rng.normal(size=(120, 5))
    ks = [1, 3, 10, 150]
    base = knn_sweep(X_train, y_train, X_test, ks, "euclidean", "inv_square")
    base1 = KNNClassifier(k=1).fit(X_train, y_train).predict(X_test)
    sizes = []
    real = knn_mod._rank_block

    def spy(Q, TT, metric, out, tmp):
        sizes.append(out.size)
        return real(Q, TT, metric, out, tmp)

    monkeypatch.setattr(knn_mod, "CHUNK_ELEMENTS", 700)
    monkeypatch.setattr(knn_mod, "SWEEP_CHUNK_ELEMENTS", 2000)
    monkeypatch.setattr(knn_mod, "_rank_block", spy)
    np.testing.assert_array_equal(knn_sweep(X_train, y_train, X_test, ks, "euclidean",
                                            "inv_square"), base)
    np.testing.assert_array_equal(KNNClassifier(k=1).fit(X_train, y_train).predict(X_test), base1)
    assert len(sizes) > 20 and max(sizes) <= 2000  # small blocks, many of them


def test_k1_is_a_minimum_search_not_a_sort(monkeypatch):
    rng = np.random.default_rng(1)
    X, y = rng.normal(size=(50, 3)), rng.integers(0, 3, size=50)

    def no_sort(*a, **k):
        raise AssertionError("k = 1 must not sort")

    monkeypatch.setattr(knn_mod, "_vote_block", no_sort)
    pred = KNNClassifier(k=1).fit(X, y).predict(X)
    np.testing.assert_array_equal(pred, y)  # every training point is its own neighbour


# --- Mahalanobis -------------------------------------------------------------------------


def test_mahalanobis_inverse_covariance_and_distances():
    rng = np.random.default_rng(2)
    A = np.array([[3.0, 0.0, 0.0], [1.0, 0.5, 0.0], [0.0, 0.2, 0.1]])
    X = rng.normal(size=(200, 3)) @ A
    VI, L = mahalanobis_map(X)
    np.testing.assert_allclose(VI, np.linalg.pinv(np.cov(X, rowvar=False)), rtol=1e-9)
    np.testing.assert_allclose(L @ L.T, VI, rtol=1e-9, atol=1e-12)
    Q = rng.normal(size=(7, 3))
    ours = pairwise_distances(Q, X[:20], "mahalanobis", VI=VI)
    np.testing.assert_allclose(ours, cdist(Q, X[:20], "mahalanobis", VI=VI), rtol=1e-9)
    clf = KNNClassifier(metric="mahalanobis").fit(X, np.zeros(200, dtype=int))
    np.testing.assert_allclose(clf.VI_, VI)


def test_mahalanobis_is_invariant_to_feature_scaling():
    rng = np.random.default_rng(4)
    X = rng.normal(size=(150, 3))
    y = (X[:, 0] + X[:, 1] > 0).astype(int)
    Q = rng.normal(size=(60, 3))
    S = np.diag([1.0, 1000.0, 0.01])
    maha = KNNClassifier(k=3, metric="mahalanobis").fit(X, y).predict(Q)
    maha_scaled = KNNClassifier(k=3, metric="mahalanobis").fit(X @ S, y).predict(Q @ S)
    np.testing.assert_array_equal(maha, maha_scaled)
    eucl = KNNClassifier(k=3).fit(X, y).predict(Q)
    eucl_scaled = KNNClassifier(k=3).fit(X @ S, y).predict(Q @ S)
    assert np.any(eucl != eucl_scaled)  # Euclidean is not: the comparison has teeth


def test_mahalanobis_singular_covariance_uses_pseudo_inverse():
    rng = np.random.default_rng(5)
    a = rng.normal(size=(80, 2))
    X = np.column_stack([a, a[:, 0] + a[:, 1]])  # rank 2
    VI, _ = mahalanobis_map(X)
    np.testing.assert_allclose(VI, np.linalg.pinv(np.cov(X, rowvar=False)), atol=1e-8)
    y = (a[:, 0] > 0).astype(int)
    assert KNNClassifier(metric="mahalanobis").fit(X, y).score(X, y) == 1.0


# --- protocol and validation -------------------------------------------------------------


def test_estimator_protocol():
    clf = KNNClassifier(k=3, metric="chebyshev")
    assert clf.get_params() == {"k": 3, "metric": "chebyshev", "weighting": "uniform"}
    assert clf.set_params(weighting="inverse") is clf and clf.weighting == "inverse"
    assert repr(clf) == "KNNClassifier(k=3, metric='chebyshev', weighting='inverse')"
    assert repr(KNNClassifier()) == "KNNClassifier()"
    with pytest.raises(ValueError):
        clf.set_params(kk=2)
    twin = clone(clf)
    assert twin is not clf and twin.get_params() == clf.get_params()
    with pytest.raises(NotFittedError):
        twin.predict([[0.0]])
    X = np.array([[0.0], [1.0], [5.0]])
    assert clf.fit(X, [5, 9, 9]) is clf
    assert clf.classes_.tolist() == [5, 9] and clf.n_features_in_ == 1


def test_training_data_unmodified_and_labels_kept():
    rng = np.random.default_rng(6)
    X = rng.normal(size=(30, 2))
    y = rng.integers(10, 13, size=30)
    X0, y0 = X.copy(), y.copy()
    clf = KNNClassifier(k=4, metric="mahalanobis", weighting="inv_square").fit(X, y)
    clf.predict(X)
    assert np.array_equal(X, X0) and np.array_equal(y, y0)
    assert set(clf.predict(X)) <= {10, 11, 12}


@pytest.mark.parametrize("params", [dict(k=0), dict(k=11), dict(k=2.0), dict(metric="cosine"),
                                    dict(weighting="gaussian")])
def test_invalid_parameters(params):
    X = np.arange(10.0).reshape(-1, 1)
    with pytest.raises(ParameterError):
        KNNClassifier(**params).fit(X, np.arange(10) % 2)
    with pytest.raises(ParameterError):
        merged = {"k": 1, "metric": "euclidean", "weighting": "uniform", **params}
        knn_sweep(X, np.arange(10) % 2, X, [merged["k"]], merged["metric"], merged["weighting"])


def test_stable_head_equals_a_stable_sort():
    rng = np.random.default_rng(12)
    for values in (rng.integers(0, 5, size=(30, 41)).astype(float), rng.normal(size=(30, 41))):
        full = np.argsort(values, axis=1, kind="stable")
        for kmax in (1, 2, 5, 19, 20, 21, 40, 41):
            np.testing.assert_array_equal(knn_mod._stable_head(values, kmax), full[:, :kmax],
                                          err_msg=f"kmax={kmax}")
