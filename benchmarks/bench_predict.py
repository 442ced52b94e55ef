"""Reference ``predict`` throughput and the envelope of a session: the C filter kernel vs the Python loop.

Both in the same run, on the same frames, with the results compared:

* ``predict``: :func:`myogen.reference.predict_stream` (what ``myogen predict``
  and ``verify`` run) over the demo recording, with the Q31 filter as the C
  kernel (``myogen/_kernels/biquad.c``) and as the Python loop
  (``filter_q31_python``); frames per second and the ratio;
* the fixed-point envelope (:func:`myogen.envelope.envelope_q31`, what
  ``train`` and ``evaluate`` compute) of one myo-readings session, when the
  shared datasets are there (else of the demo).

The C time is the best of ``--repeats`` runs (after a warm-up that builds or
loads the kernel); the Python loop runs once. Timings are printed, never
asserted.

    python benchmarks/bench_predict.py [--repeats 5] [--session PATH]
"""

from __future__ import annotations

import argparse
import functools
import os
import time
import warnings
from pathlib import Path

import numpy as np

from myogen import biquad_q31, kernels, reference
from myogen.envelope import LowpassDesign, envelope_q31
from myogen.importers import demo_path, load
from myogen.pipeline import TrainingConfig, extract_features, fit_model
from myogen.quantize import quantize

SESSION = Path(os.environ.get("MYOGEN_SHARED_DATASETS", Path(__file__).resolve().parents[2] / "shared" / "datasets"))
DEFAULT_SESSION = SESSION / "myo-readings-subset" / "_readings_right_hand" / "12345-1"


def best(fn, repeats: int):
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def predict_with(backend: str, fixed, frames):
    """predict_stream with the reference's filter call forced to one backend."""
    original = reference.filter_q31
    reference.filter_q31 = functools.partial(biquad_q31.filter_q31, backend=backend)
    try:
        return reference.predict_stream(fixed, frames)
    finally:
        reference.filter_q31 = original


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="C runs (the best is reported)")
    ap.add_argument("--session", type=Path, default=DEFAULT_SESSION, help="a myo-readings session folder")
    args = ap.parse_args()

    t0 = time.perf_counter()
    kernels.load()
    print(f"C kernel load/build (not in the timings): {(time.perf_counter() - t0) * 1e3:.1f} ms")

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rec = load(demo_path())
    fixed = quantize(fit_model(extract_features(rec, TrainingConfig()), TrainingConfig()))
    frames = rec.emg.astype(np.int8)
    n = len(frames)
    predict_with("c", fixed, frames[:100])  # warm-up
    t_c, out_c = best(lambda: predict_with("c", fixed, frames), args.repeats)
    t_py, out_py = best(lambda: predict_with("python", fixed, frames), 1)
    same = np.array_equal(out_c, out_py)
    print(f"predict (reference), demo: {n} frames x {frames.shape[1]} channels")
    print(f"  C kernel     {t_c:8.3f} s  {n / t_c:12,.0f} frames/s")
    print(f"  Python loop  {t_py:8.3f} s  {n / t_py:12,.0f} frames/s")
    print(f"  ratio        {t_py / t_c:8.1f}x   results identical: {same}")

    if args.session.is_dir():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            session = load(args.session)
        name = f"myo-readings session {args.session.name}"
    else:
        session, name = rec, "the demo (shared datasets not found)"
    design = LowpassDesign(sample_rate=session.sample_rate)
    m = len(session.emg)
    t_c, env_c = best(lambda: envelope_q31(session.emg, design, session.segments, backend="c"), args.repeats)
    t_py, env_py = best(lambda: envelope_q31(session.emg, design, session.segments, backend="python"), 1)
    print(f"fixed-point envelope, {name}: {m} frames, {len(np.unique(session.segments))} segments")
    print(f"  C kernel     {t_c:8.3f} s  {m / t_c:12,.0f} frames/s")
    print(f"  Python loop  {t_py:8.3f} s  {m / t_py:12,.0f} frames/s")
    print(f"  ratio        {t_py / t_c:8.1f}x   envelopes identical: {np.array_equal(env_c, env_py)}")


if __name__ == "__main__":
    main()
