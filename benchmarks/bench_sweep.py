"""The all-k kNN sweep against a per-k loop of classifier fits.

Setting (the issue's): N = 8400 samples, 8 features, 7 classes, 3 repetitions
-> 3 leave-one-repetition-out folds (5600 training / 2800 test samples each),
every k from 1 to 4200, Euclidean distance, 1/d weighting.

* ``knn_sweep``: one distance pass and one sort per query, all 4200 k read
  off running vote sums - measured in full.
* scikit-learn ``KNeighborsClassifier(n_neighbors=k, weights="distance")``
  fitted and run once per k (benchmark-only dependency): timed on a subset
  of k per fold and **extrapolated** to all 4200 k by linear interpolation of
  the time over k - an estimate, as the output says.
* our own ``KNNClassifier`` in a per-k loop, timed and extrapolated the same
  way (what the sweep saves within this package).

Timings are printed, never asserted. Agreement with scikit-learn on the
timed k is printed for information (neighbour ties may be ordered
differently there).

    python benchmarks/bench_sweep.py [--ks 1,10,100,500,1000,2000,3000,4200] [--algorithm auto]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from myogen.crossval import leave_one_repetition_out
from myogen.knn import KNNClassifier, knn_sweep

N, D, C, REPS, KMAX = 8400, 8, 7, 3, 4200


def recording(seed: int = 0):
    """Envelope-like features, 7 classes x 3 repetitions, each repetition a little shifted."""
    rng = np.random.default_rng(seed)
    patterns = rng.uniform(5, 60, size=(C, D))
    per = N // (C * REPS)
    y = np.tile(np.repeat(np.arange(C), per), REPS)
    reps = np.repeat(np.arange(REPS), C * per)
    shift = rng.normal(scale=3.0, size=(REPS, C, D))[reps, y]
    effort = rng.uniform(0.4, 1.0, size=(N, 1))
    X = np.abs(patterns[y] * effort + shift + rng.normal(scale=6.0, size=(N, D)))
    return X, y, reps


def extrapolate(ks: list[int], seconds: list[float], kmax: int) -> float:
    """Total time for k = 1..kmax from times measured at ``ks`` (linear in between)."""
    return float(np.interp(np.arange(1, kmax + 1), ks, seconds).sum())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ks", default="1,10,100,500,1000,2000,3000,4200",
                    help="the k timed per fold for the per-k loops")
    ap.add_argument("--algorithm", default="auto", help="KNeighborsClassifier algorithm")
    ap.add_argument("--own-ks", default="1,100,1000,4200", help="k timed for our per-k loop")
    args = ap.parse_args()
    timed_ks = sorted({int(k) for k in args.ks.split(",")} | {1, KMAX})
    own_ks = sorted({int(k) for k in args.own_ks.split(",")} | {1, KMAX})

    X, y, reps = recording()
    folds = leave_one_repetition_out(reps)
    all_ks = np.arange(1, KMAX + 1)
    print(f"kNN sweep: N={N}, D={D}, {C} classes, {len(folds)} folds "
          f"({len(folds[0][0])} train / {len(folds[0][1])} test), k = 1..{KMAX}, "
          "euclidean, 1/d weighting")

    # --- the sweep, measured in full
    t0 = time.perf_counter()
    sweeps = [knn_sweep(X[tr], y[tr], X[te], all_ks, "euclidean", "inverse", n_classes=C)
              for tr, te in folds]
    t_sweep = time.perf_counter() - t0
    acc = np.mean([(s == y[te]).mean(axis=1) for s, (_, te) in zip(sweeps, folds)], axis=0)
    print(f"  knn_sweep (all {KMAX} k, 3 folds, measured): {t_sweep:8.2f} s")
    print(f"    mean CV accuracy: k=1 {acc[0]:.3f}, k=100 {acc[99]:.3f}, "
          f"k=1000 {acc[999]:.3f}, k={KMAX} {acc[-1]:.3f}")

    # --- our own classifier, one fit per k (subset, extrapolated)
    own_total = 0.0
    for tr, te in folds:
        secs = []
        for k in own_ks:
            t0 = time.perf_counter()
            KNNClassifier(k=k, weighting="inverse").fit(X[tr], y[tr]).predict(X[te])
            secs.append(time.perf_counter() - t0)
        own_total += extrapolate(own_ks, secs, KMAX)
    print(f"  KNNClassifier per-k loop (timed k={own_ks}, EXTRAPOLATED to all k): "
          f"{own_total:8.0f} s  = {own_total / 3600:.2f} h")

    # --- scikit-learn, one fit per k (subset, extrapolated)
    try:
        from sklearn.neighbors import KNeighborsClassifier
    except ImportError:
        print("  scikit-learn not installed (pip install myogen[bench]): skipping its loop")
        return
    sk_total, agree = 0.0, []
    measured = 0.0
    for f, (tr, te) in enumerate(folds):
        secs = []
        for k in timed_ks:
            t0 = time.perf_counter()
            pred = KNeighborsClassifier(n_neighbors=k, weights="distance",
                                        algorithm=args.algorithm).fit(X[tr], y[tr]).predict(X[te])
            secs.append(time.perf_counter() - t0)
            agree.append(float(np.mean(pred == sweeps[f][k - 1])))
        measured += sum(secs)
        sk_total += extrapolate(timed_ks, secs, KMAX)
        print(f"    fold {f}: sklearn s per fit at k={timed_ks}: "
              + ", ".join(f"{s:.2f}" for s in secs))
    print(f"  sklearn KNeighborsClassifier per-k loop (algorithm={args.algorithm!r}; "
          f"timed {len(timed_ks)} k per fold = {measured:.1f} s, EXTRAPOLATED to all k): "
          f"{sk_total:8.0f} s  = {sk_total / 3600:.2f} h")
    print(f"    agreement with the sweep on the timed k: mean {np.mean(agree):.4f}, "
          f"min {np.min(agree):.4f}")
    print(f"  ratio per-k sklearn (estimated) / sweep (measured): {sk_total / t_sweep:.0f}x")
    print(f"  ratio per-k KNNClassifier (estimated) / sweep (measured): {own_total / t_sweep:.0f}x")


if __name__ == "__main__":
    main()
