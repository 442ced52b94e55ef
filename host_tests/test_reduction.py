"""DSM and LVQ3: hand-computed updates, determinism, C == Python bit for bit."""

import os
import subprocess
import sys
import textwrap
import warnings

import numpy as np
import pytest

import myogen.reduction as red
from myogen import kernels
from myogen.errors import DataError, ParameterError
from myogen.estimator import clone
from myogen.reduction import DSM, LVQ3, presentation_order

HAVE_C = kernels.available()
needs_c = pytest.mark.skipif(not HAVE_C, reason="no working C compiler for the kernels")
BACKENDS = ["python", pytest.param("c", marks=needs_c)]


def _blobs(seed, n=300, d=4, n_classes=4, spread=1.0):
    """Overlapping Gaussian classes: DSM keeps making corrections on them."""
    rng = np.random.default_rng(seed)
    centres = rng.normal(size=(n_classes, d)) * 1.5
    y = rng.integers(0, n_classes, size=n)
    return centres[y] + spread * rng.normal(size=(n, d)), y


def _run(kind, backend, W, wlab, X, y, order, rate=0.5, window=0.2, epsilon=0.1):
    W = np.array(W, dtype=np.float64)
    args = (W, np.asarray(wlab, dtype=np.int32), np.ascontiguousarray(X, dtype=np.float64),
            np.asarray(y, dtype=np.int32), np.asarray(order, dtype=np.int64))
    s = (1 - window) / (1 + window)
    if kind == "dsm":
        n = (kernels.dsm if backend == "c" else red.dsm_python)(*args, rate)
    else:
        n = (kernels.lvq3 if backend == "c" else red.lvq3_python)(*args, rate, s, epsilon * rate)
    return W, n


# --- DSM by hand ---------------------------------------------------------------------------


def test_dsm_estimator_one_pass_by_hand():
    # class 0: (0,0), (2,2) -> mean (1,1); class 1: (10,10), (1.6,1.8) -> mean (5.8,5.9).
    # (1.6,1.8) is nearer (1,1) (d^2 = 1) than (5.8,5.9) (d^2 = 34.45): wrong, so
    #   w = (1,1)     - 0.5 * ((1.6,1.8) - (1,1))     = (0.7, 0.6)
    #   r = (5.8,5.9) + 0.5 * ((1.6,1.8) - (5.8,5.9)) = (3.7, 3.85)
    # and every other sample is right before and after that update, whatever the order.
    X = np.array([[0.0, 0.0], [2.0, 2.0], [10.0, 10.0], [1.6, 1.8]])
    y = np.array([0, 0, 1, 1])
    for backend in ["python"] + (["c"] if HAVE_C else []):
        m = DSM(iterations=1, learning_rate=0.5, backend=backend).fit(X, y)
        np.testing.assert_allclose(m.prototypes_, [[0.7, 0.6], [3.7, 3.85]], rtol=1e-14)
        mean1 = np.array([5.8, 5.9])
        x = X[3]
        expected = np.array([np.array([1.0, 1.0]) - 0.5 * (x - 1.0), mean1 + 0.5 * (x - mean1)])
        assert np.array_equal(m.prototypes_, expected)
        assert m.prototype_labels_.tolist() == [0, 1]
        assert m.n_corrections_ == 1 and m.n_presentations_ == 4 and m.backend_ == backend


def test_dsm_correct_samples_change_nothing():
    X = np.array([[0.0, 0.0], [1.0, 0.0], [4.0, 0.0], [5.0, 0.0]])
    y = np.array([0, 0, 1, 1])
    m = DSM(iterations=10, learning_rate=0.3).fit(X, y)
    assert np.array_equal(m.prototypes_, [[0.5, 0.0], [4.5, 0.0]])
    assert m.n_corrections_ == 0


@pytest.mark.parametrize("backend", BACKENDS)
def test_dsm_tie_nearest_goes_to_lowest_index(backend):
    # x = (1,0), class 1, equidistant from p0 (class 0) and p1 (class 1): p0 is "nearest",
    # so x counts as wrong: p0 -= 0.5 (x - p0) = (-0.5, 0), p1 += 0.5 (x - p1) = (1.5, 0).
    W, n = _run("dsm", backend, [[0.0, 0.0], [2.0, 0.0]], [0, 1], [[1.0, 0.0]], [1], [0])
    assert W.tolist() == [[-0.5, 0.0], [1.5, 0.0]] and n == 1
    # the same tie with the prototypes swapped: the class-1 one is nearest, nothing moves
    W, n = _run("dsm", backend, [[2.0, 0.0], [0.0, 0.0]], [1, 0], [[1.0, 0.0]], [1], [0])
    assert W.tolist() == [[2.0, 0.0], [0.0, 0.0]] and n == 0


@pytest.mark.parametrize("backend", BACKENDS)
def test_dsm_reward_tie_goes_to_lowest_index_of_the_class(backend):
    # x = (0,0) class 1 sits on p0 (class 0): wrong; p0 -= 0.5 * 0 stays, and of the two
    # class-1 prototypes at distance 3 the lower index (p1) is rewarded: 3 -> 1.5.
    W, n = _run("dsm", backend, [[0.0, 0.0], [3.0, 0.0], [-3.0, 0.0]], [0, 1, 1],
                [[0.0, 0.0]], [1], [0])
    assert W.tolist() == [[0.0, 0.0], [1.5, 0.0], [-3.0, 0.0]] and n == 1


@pytest.mark.parametrize("backend", BACKENDS)
def test_dsm_sequence_by_hand(backend):
    # two presentations of the same wrong sample: the second uses the moved prototypes.
    # p0 = 0, p1 = 4 (1-D), x = 1.5 of class 1, a = 0.5
    # 1st: p0 = 0 - .5 (1.5 - 0) = -0.75, p1 = 4 + .5 (1.5 - 4) = 2.75  (x now 2.25 vs 1.25)
    # 2nd: p1 nearest and right: nothing.
    W, n = _run("dsm", backend, [[0.0], [4.0]], [0, 1], [[1.5]], [1], [0, 0])
    assert W.tolist() == [[-0.75], [2.75]] and n == 1


# --- LVQ3 by hand --------------------------------------------------------------------------

P2 = [[0.0, 0.0], [2.0, 0.0]]


@pytest.mark.parametrize("backend", BACKENDS)
def test_lvq3_window_one_right_one_wrong(backend):
    # x = (0.9, 0): d0 = 0.9, d1 = 1.1, 0.9/1.1 = 0.82 > s = 0.8/1.2 = 0.67: in the window.
    W, n = _run("lvq3", backend, P2, [0, 1], [[0.9, 0.0]], [0], [0])
    assert W.tolist() == [[0.45, 0.0], [2.0 - 0.5 * (0.9 - 2.0), 0.0]] and n == 1  # p1 -> 2.55
    W, n = _run("lvq3", backend, P2, [0, 1], [[0.9, 0.0]], [1], [0])
    assert W.tolist() == [[-0.45, 0.0], [2.0 + 0.5 * (0.9 - 2.0), 0.0]] and n == 1  # p1 -> 1.45


@pytest.mark.parametrize("backend", BACKENDS)
def test_lvq3_outside_window_nothing(backend):
    # x = (0.2, 0): 0.2/1.8 = 0.11 < 0.67
    W, n = _run("lvq3", backend, P2, [0, 1], [[0.2, 0.0]], [1], [0])
    assert W.tolist() == P2 and n == 0
    # the window uses distances, not squared ones: d0 = 0.8, d1 = 1.2, 0.8/1.2 = 0.667 is on the
    # edge; x = 0.81: 0.81/1.19 = 0.681 > s (in), but squared 0.463 < s would be out.
    W, n = _run("lvq3", backend, P2, [0, 1], [[0.81, 0.0]], [1], [0])
    assert n == 1 and W.tolist() == [[-0.5 * 0.81, 0.0], [2.0 + 0.5 * (0.81 - 2.0), 0.0]]


@pytest.mark.parametrize("backend", BACKENDS)
def test_lvq3_both_right_epsilon_update(backend):
    # two nearest (p0, p1) both of x's class 0: each += eps * a * (x - w), eps * a = 0.05,
    # inside or outside the window (Kohonen's rule)
    W3 = [[0.0, 0.0], [2.0, 0.0], [10.0, 0.0]]
    W, n = _run("lvq3", backend, W3, [0, 0, 1], [[0.5, 0.0]], [0], [0])
    assert W.tolist() == [[0.05 * 0.5, 0.0], [2.0 + 0.05 * (0.5 - 2.0), 0.0], [10.0, 0.0]]
    W, n = _run("lvq3", backend, W3, [0, 0, 1], [[0.1, 0.0]], [0], [0])  # 0.1/1.9: outside
    assert W.tolist() == [[0.05 * 0.1, 0.0], [2.0 + 0.05 * (0.1 - 2.0), 0.0], [10.0, 0.0]]
    assert n == 1


@pytest.mark.parametrize("backend", BACKENDS)
def test_lvq3_neither_right_nothing(backend):
    W3 = [[0.0, 0.0], [2.0, 0.0], [10.0, 0.0]]
    W, n = _run("lvq3", backend, W3, [0, 0, 1], [[1.0, 0.0]], [1], [0])
    assert W.tolist() == W3 and n == 0


@pytest.mark.parametrize("backend", BACKENDS)
def test_lvq3_second_nearest_tie_lowest_index(backend):
    # x = 1 (class 2): p0 = 1.25 nearest (class 0, d = 0.25); p1 = 0 (class 2) and p2 = 2
    # (class 1) tie for second at d = 1: p1, the lower index, is second. Window 0.9:
    # s = 0.1/1.9 = 0.053 < 0.25, inside. p1 is right: p1 += 0.5 (1 - 0) = 0.5;
    # p0 -= 0.5 (1 - 1.25) = 1.375. (Had p2 been second, neither would be right: no move.)
    W, n = _run("lvq3", backend, [[1.25], [0.0], [2.0]], [0, 2, 1], [[1.0]], [2], [0],
                window=0.9)
    assert n == 1 and W[:, 0].tolist() == [1.375, 0.5, 2.0]
    W, n = _run("lvq3", backend, [[1.25], [2.0], [0.0]], [0, 1, 2], [[1.0]], [2], [0],
                window=0.9)
    assert n == 0 and W[:, 0].tolist() == [1.25, 2.0, 0.0]


# --- estimator rules ------------------------------------------------------------------------


def test_default_one_prototype_per_class_and_inits():
    X, y = _blobs(0, n=200, n_classes=3)
    y = y + 4  # labels 4, 5, 6
    for init, stat in (("mean", np.mean), ("median", np.median)):
        m = DSM(iterations=0, init=init).fit(X, y)
        assert m.prototype_labels_.tolist() == [4, 5, 6]
        expected = np.array([stat(X[y == c], axis=0) for c in (4, 5, 6)])
        assert np.array_equal(m.prototypes_, expected)
        assert m.prototypes_.dtype == np.float64
    m = DSM(iterations=0, init="random", n_prototypes=7).fit(X, y)
    counts = np.bincount(m.prototype_labels_ - 4)
    assert sorted(counts.tolist()) == [2, 2, 3]
    for p, c in zip(m.prototypes_, m.prototype_labels_):  # stratified: real samples of c
        assert np.any(np.all(X[y == c] == p, axis=1))


def test_mean_init_extras_are_spread_over_classes():
    X, y = _blobs(1, n=300, n_classes=4)
    m = DSM(iterations=0, n_prototypes=4 + 6).fit(X, y)  # 6 extras over 4 classes: 1 or 2 each
    labels = m.prototype_labels_
    assert labels.tolist() == sorted(labels.tolist())  # grouped by class
    counts = np.bincount(labels, minlength=4)
    assert sorted(counts.tolist()) == [2, 2, 3, 3]
    for c in range(4):
        rows = m.prototypes_[labels == c]
        assert np.array_equal(rows[0], X[y == c].mean(axis=0))  # the class mean first
        for extra in rows[1:]:
            assert np.any(np.all(X[y == c] == extra, axis=1))
        assert len({tuple(r) for r in rows[1:]}) == len(rows) - 1  # without replacement


def test_too_few_prototypes_names_the_option():
    X, y = _blobs(2, n_classes=4)
    with pytest.raises(ParameterError, match="n_prototypes"):
        DSM(n_prototypes=3).fit(X, y)
    with pytest.raises(ParameterError, match="n_prototypes"):
        LVQ3(n_prototypes=2).fit(X, y)


def test_more_prototypes_than_a_class_has_samples():
    X = np.array([[0.0], [1.0], [5.0], [6.0], [7.0]])
    y = np.array([0, 0, 1, 1, 1])
    with pytest.raises(ParameterError, match="n_prototypes"):
        DSM(n_prototypes=8, init="random").fit(X, y)


@pytest.mark.parametrize("params", [dict(iterations=-1), dict(iteration_unit="epoch"),
                                    dict(learning_rate=0), dict(init="kmeans"), dict(seed=-3),
                                    dict(backend="gpu"), dict(n_prototypes=0)])
def test_invalid_parameters(params):
    X, y = _blobs(3)
    with pytest.raises(ParameterError):
        DSM(**params).fit(X, y)


def test_one_class_is_not_enough():
    with pytest.raises(DataError):
        DSM().fit(np.zeros((5, 2)), np.zeros(5, dtype=int))


def test_lvq3_parameter_ranges():
    X, y = _blobs(3)
    for bad in (dict(window=0), dict(window=1.0), dict(epsilon=-0.1)):
        with pytest.raises(ParameterError):
            LVQ3(**bad).fit(X, y)
    assert LVQ3(window=0.2).window_ratio == pytest.approx(0.8 / 1.2)


def test_presentation_order():
    order = presentation_order(50, 3, "pass", seed=5)
    assert order.shape == (150,) and order.dtype == np.int64
    for p in range(3):
        assert sorted(order[50 * p:50 * (p + 1)].tolist()) == list(range(50))
    assert not np.array_equal(order[:50], order[50:100])  # each pass reshuffled
    samples = presentation_order(50, 120, "sample", seed=5)
    assert np.array_equal(samples, order[:120])  # the same stream, cut after 120
    assert not np.array_equal(presentation_order(50, 1, "pass", seed=6), order[:50])


def test_iteration_units_count_presentations():
    X, y = _blobs(4, n=100)
    assert DSM(iterations=3).fit(X, y).n_presentations_ == 300
    assert DSM(iterations=37, iteration_unit="sample").fit(X, y).n_presentations_ == 37
    assert DSM(iterations=0).fit(X, y).n_corrections_ == 0


def test_deterministic_and_seeded():
    X, y = _blobs(5, n=250)
    for cls in (DSM, LVQ3):
        for init in ("random", "mean"):
            a = cls(init=init, n_prototypes=9, iterations=5, seed=1).fit(X, y)
            b = cls(init=init, n_prototypes=9, iterations=5, seed=1).fit(X, y)
            c = cls(init=init, n_prototypes=9, iterations=5, seed=2).fit(X, y)
            assert np.array_equal(a.prototypes_, b.prototypes_)
            assert not np.array_equal(a.prototypes_, c.prototypes_)
        r1 = cls(init="random", iterations=0, seed=1).fit(X, y).prototypes_
        r2 = cls(init="random", iterations=0, seed=2).fit(X, y).prototypes_
        assert not np.array_equal(r1, r2)  # the init itself depends on the seed


def test_training_data_is_not_modified():
    X, y = _blobs(6)
    X0, y0 = X.copy(), y.copy()
    for cls in (DSM, LVQ3):
        for backend in ["python"] + (["c"] if HAVE_C else []):
            m = cls(iterations=3, n_prototypes=8, init="random", backend=backend).fit(X, y)
            assert np.array_equal(X, X0) and np.array_equal(y, y0)
            assert not np.shares_memory(m.prototypes_, X)
            assert m.n_corrections_ > 0


def test_dsm_moves_a_misplaced_boundary():
    # separable at x = 0.45, but the class means (-0.05, 3.25) put the 1-NN boundary at 1.6:
    # DSM corrects only the errors and moves the boundary to the gap
    rng = np.random.default_rng(0)
    X0 = np.column_stack([rng.uniform(-0.5, 0.4, 200), rng.uniform(-1, 1, 200)])
    X1 = np.column_stack([rng.uniform(0.5, 6.0, 400), rng.uniform(-1, 1, 400)])
    X = np.vstack([X0, X1])
    y = np.r_[np.zeros(200, dtype=int), np.ones(400, dtype=int)]
    assert DSM(iterations=0).fit(X, y).score(X, y) < 0.9
    trained = DSM(iterations=40).fit(X, y)
    assert trained.n_corrections_ > 0
    assert trained.score(X, y) == 1.0
    assert 0.4 < trained.prototypes_[:, 0].mean() < 0.6  # the boundary sits in the gap


def test_predict_is_1nn_over_prototypes_ties_lowest_index():
    X = np.array([[0.0], [4.0]])
    m = DSM(iterations=0).fit(X, [0, 1])
    m.prototypes_ = np.array([[0.0], [4.0], [2.0], [-2.0]])
    m.prototype_labels_ = np.array([1, 0, 1, 0])
    # each query is equidistant from two prototypes: 1 -> {0, 2}, 3 -> {1, 2}, -1 -> {0, 3}
    assert m.predict_prototype([[1.0], [3.0], [-1.0], [10.0]]).tolist() == [0, 1, 0, 1]
    assert m.predict([[1.0], [3.0], [-1.0], [10.0]]).tolist() == [1, 0, 1, 0]


def test_estimator_protocol():
    m = LVQ3(n_prototypes=9, window=0.3)
    params = m.get_params()
    assert params["window"] == 0.3 and params["n_prototypes"] == 9 and params["epsilon"] == 0.1
    assert set(DSM().get_params()) == {"n_prototypes", "iterations", "iteration_unit",
                                       "learning_rate", "init", "seed", "backend"}
    assert repr(m) == "LVQ3(n_prototypes=9, window=0.3)"
    twin = clone(m).set_params(seed=4)
    assert twin.seed == 4 and m.seed == 0
    X, y = _blobs(8)
    assert m.fit(X, y) is m and hasattr(m, "prototypes_")


# --- C == Python, bit for bit --------------------------------------------------------------


@needs_c
@pytest.mark.parametrize("cls", [DSM, LVQ3])
@pytest.mark.parametrize("d", [1, 3, 8])
@pytest.mark.parametrize("extra", [0, 3, 8])
@pytest.mark.parametrize("unit", ["pass", "sample"])
def test_c_and_python_prototypes_are_bit_identical(cls, d, extra, unit):
    X, y = _blobs(100 + d + extra, n=240, d=d, n_classes=4, spread=1.3)
    iterations = 4 if unit == "pass" else 700
    init = {0: "mean", 3: "median", 8: "random"}[extra]
    kw = dict(n_prototypes=4 + extra, iterations=iterations, iteration_unit=unit, init=init,
              seed=extra, learning_rate=0.05)
    if cls is LVQ3:
        kw.update(window=0.3, epsilon=0.2)
    c = cls(backend="c", **kw).fit(X, y)
    py = cls(backend="python", **kw).fit(X, y)
    assert c.backend_ == "c" and py.backend_ == "python"
    assert c.n_corrections_ > 0  # the loops did something
    assert c.n_corrections_ == py.n_corrections_
    assert np.array_equal(c.prototypes_, py.prototypes_)
    assert not np.array_equal(c.prototypes_, cls(backend="c", **{**kw, "iterations": 0})
                              .fit(X, y).prototypes_)


def test_auto_backend_falls_back_with_one_warning(monkeypatch):
    def broken():
        raise kernels.KernelBuildError("no compiler (test)")

    monkeypatch.setattr(kernels, "load", broken)
    monkeypatch.setattr(red, "_warned_fallback", False)
    X, y = _blobs(9, n=80)
    with pytest.warns(RuntimeWarning, match="Python reduction loop"):
        m = DSM(iterations=2).fit(X, y)
    assert m.backend_ == "python"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert DSM(iterations=2).fit(X, y).backend_ == "python"  # no second warning
    with pytest.raises(kernels.KernelBuildError):
        DSM(backend="c").fit(X, y)


# --- the kernel cache -------------------------------------------------------------------------


@needs_c
def test_kernel_cache_builds_once_and_in_parallel(tmp_path):
    # two processes build into a fresh cache at the same time; both load, one module remains
    script = textwrap.dedent("""
        import numpy as np
        from myogen import kernels
        path = kernels.build()
        mod = kernels.load()
        W = np.array([[0.0], [4.0]]); lab = np.array([0, 1], dtype=np.int32)
        n = kernels.dsm(W, lab, np.array([[1.5]]), np.array([1], dtype=np.int32),
                        np.array([0], dtype=np.int64), 0.5)
        assert n == 1 and W.tolist() == [[-0.75], [2.75]], W
        print(path)
    """)
    env = {**os.environ, "MYOGEN_CACHE_DIR": str(tmp_path)}
    procs = [subprocess.Popen([sys.executable, "-c", script], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=120) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, err
    paths = {out.strip() for out, _ in outs}
    assert len(paths) == 1
    built = paths.pop()
    assert built.startswith(str(tmp_path / "kernels"))
    modules = list((tmp_path / "kernels").rglob("*.so")) + list((tmp_path / "kernels").rglob("*.pyd"))
    assert len(modules) == 1
    leftovers = [p for p in (tmp_path / "kernels").rglob(".build-*")]
    assert leftovers == []
    mtime = os.stat(built).st_mtime_ns
    again = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                           text=True, timeout=120)
    assert again.returncode == 0, again.stderr
    assert os.stat(built).st_mtime_ns == mtime  # reused, not rebuilt


def test_kernel_source_ships_in_the_package():
    src = kernels.source()
    assert "myogen_dsm" in src and "myogen_lvq3" in src
    assert "-ffp-contract=off" in kernels.COMPILE_ARGS or sys.platform == "win32"
    assert len(kernels.build_hash()) == 16
