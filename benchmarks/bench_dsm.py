"""DSM training time: the C kernel against the Python reference loop.

N = 6000 samples, D = 8 features, M = 7 prototypes (one per class), 40 passes,
learning rate 0.01, the same seeded presentation order for both. The C time
is the best and the median of several runs; the Python loop runs once (or
``--python-repeats`` times). Both produce bit-identical prototypes, which is
checked and printed. Timings are printed, never asserted.

    python benchmarks/bench_dsm.py [--repeats 7] [--python-repeats 1]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from myogen import kernels
from myogen.reduction import DSM, dsm_python, initial_prototypes, presentation_order


def emg_like(n: int = 6000, d: int = 8, n_classes: int = 7, seed: int = 0):
    """Envelope-like features: a positive pattern per class, scaled by effort, plus noise."""
    rng = np.random.default_rng(seed)
    patterns = rng.uniform(5, 60, size=(n_classes, d))
    y = rng.integers(0, n_classes, size=n)
    effort = rng.uniform(0.4, 1.0, size=(n, 1))
    X = np.abs(patterns[y] * effort + rng.normal(scale=6.0, size=(n, d)))
    return X, y


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7, help="C runs (best and median reported)")
    ap.add_argument("--python-repeats", type=int, default=1)
    args = ap.parse_args()

    X, y = emg_like()
    params = dict(n_prototypes=7, iterations=40, iteration_unit="pass", learning_rate=0.01,
                  init="mean", seed=0)
    t_build, _ = timed(kernels.load)  # first use compiles (or loads from the cache)
    print(f"DSM training, N={X.shape[0]}, D={X.shape[1]}, M=7, 40 passes "
          f"({40 * X.shape[0]} presentations)")
    print(f"  C kernel load/build (not in the timings): {t_build * 1e3:.1f} ms")

    c_times, c_model = [], None
    for _ in range(args.repeats):
        t, c_model = timed(lambda: DSM(backend="c", **params).fit(X, y))
        c_times.append(t)
    py_times, py_model = [], None
    for _ in range(args.python_repeats):
        t, py_model = timed(lambda: DSM(backend="python", **params).fit(X, y))
        py_times.append(t)

    # the training loops alone (no initialisation, no shuffle generation, no copies)
    y32 = np.unique(y, return_inverse=True)[1].astype(np.int32)
    W0, wlab = initial_prototypes(X, y32, 7, 7, "mean", 0)
    order = presentation_order(X.shape[0], 40, "pass", 0)
    loop_c = []
    for _ in range(args.repeats):
        W = W0.copy()
        t, _ = timed(lambda: kernels.dsm(W, wlab, X, y32, order, 0.01))
        loop_c.append(t)
    W = W0.copy()
    loop_py, _ = timed(lambda: dsm_python(W, wlab, X, y32, order, 0.01))

    c_best, c_med = min(c_times), statistics.median(c_times)
    py_best = min(py_times)
    same = np.array_equal(c_model.prototypes_, py_model.prototypes_)
    print(f"  C kernel   : best {c_best * 1e3:8.1f} ms   median {c_med * 1e3:8.1f} ms "
          f"({args.repeats} runs, fit() end to end)")
    print(f"  Python loop: best {py_best * 1e3:8.1f} ms   ({args.python_repeats} run(s))")
    print(f"  ratio Python / C: {py_best / c_best:.0f}x (best) {py_best / c_med:.0f}x (median C)")
    print(f"  loops only : C best {min(loop_c) * 1e3:.1f} ms / median "
          f"{statistics.median(loop_c) * 1e3:.1f} ms, Python {loop_py * 1e3:.0f} ms, "
          f"ratio {loop_py / min(loop_c):.0f}x")
    print(f"  corrections: {c_model.n_corrections_}; training accuracy "
          f"{c_model.score(X, y):.3f}; prototypes bit-identical: {same}")


if __name__ == "__main__":
    main()
