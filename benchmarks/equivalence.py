"""Bit-exactness, counted: reference vs native C vs QEMU over a million frames and more.

For every variant of the generated predictor (metric x normalisation, plus
the 64-bit accumulator) a model is trained on the bundled demo recording;
the demo stream and random streams (noise, silence, runs of -128 and 127)
then go through the Python reference, the native cffi build (portable C
path) and the QEMU mps2-an386 image (Cortex-M4 DSP path). Every field of
every frame must agree.

    python benchmarks/equivalence.py [--random-frames 100000] [--no-qemu] [--json]

Exit status 1 if any frame differs.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from myogen.codegen import write_generated
from myogen.firmware import arm_toolchain_available, build_firmware, qemu_available
from myogen.importers import demo_path, load
from myogen.native import load_native
from myogen.pipeline import TrainingConfig, extract_features, fit_model
from myogen.qemu import run_qemu
from myogen.quantize import quantize
from myogen.reference import predict_stream


def random_stream(seed: int, n: int) -> np.ndarray:
    """Noise of random strength, silence and full-scale runs, in blocks."""
    rng = np.random.default_rng(seed)
    out = np.empty((n, 8), dtype=np.int8)
    i = 0
    while i < n:
        length = int(rng.integers(20, 800))
        kind = rng.integers(0, 5)
        if kind == 0:
            block = rng.integers(-128, 128, (length, 8))
        elif kind == 1:
            block = np.zeros((length, 8))
        elif kind == 2:
            block = np.full((length, 8), -128)
        elif kind == 3:
            block = np.full((length, 8), 127)
        else:
            block = np.clip(np.rint(rng.normal(0, 1, (length, 8)) * rng.uniform(0, 100, 8)), -128, 127)
        out[i : i + length] = block[: n - i]
        i += length
    return out


VARIANTS = [
    (metric, norm, None)
    for norm in ("none", "l1", "l2", "max")
    for metric in ("euclidean", "manhattan", "chebyshev")
] + [("euclidean", "none", 64), ("euclidean", "l1", 64)]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--random-frames", type=int, default=100_000, help="random frames per variant")
    ap.add_argument("--no-qemu", action="store_true")
    ap.add_argument("--json", action="store_true", help="print the report as JSON")
    args = ap.parse_args()

    use_qemu = not args.no_qemu and qemu_available() and arm_toolchain_available()
    if not args.no_qemu and not use_qemu:
        print("QEMU or arm-none-eabi-gcc missing: comparing reference and native only", file=sys.stderr)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rec = load(demo_path())
    real = rec.emg.astype(np.int8)
    feats = extract_features(rec, TrainingConfig())
    report = {"variants": [], "frames": 0, "mismatches": {"native": 0, "qemu": 0}}
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="myogen-equivalence-") as tmp:
        for k, (metric, norm, bits) in enumerate(VARIANTS):
            model = fit_model(feats, TrainingConfig(metric=metric, normalize=norm, prototypes=12))
            fixed = quantize(model, accumulator_bits=bits)
            gen = write_generated(fixed, Path(tmp) / f"gen{k}")
            frames = np.concatenate([real, random_stream(k, args.random_frames)])
            reference = predict_stream(fixed, frames)
            row = {"metric": metric, "normalization": norm, "accumulator_bits": fixed.accumulator_bits,
                   "frames": int(len(frames))}
            native = load_native(gen).run(frames)
            row["native_mismatches"] = int(np.count_nonzero(native != reference))
            if use_qemu:
                elf = build_firmware(gen, Path(tmp) / f"fw{k}", "qemu")["elf"]
                got = run_qemu(elf, frames)
                row["qemu_mismatches"] = int(np.count_nonzero(got != reference)) + abs(len(got) - len(frames))
            report["variants"].append(row)
            report["frames"] += row["frames"]
            report["mismatches"]["native"] += row["native_mismatches"]
            report["mismatches"]["qemu"] += row.get("qemu_mismatches", 0)
            print(f"[{time.monotonic() - t0:6.1f}s] {metric:9} {norm:4} acc{fixed.accumulator_bits}: "
                  f"{row['frames']} frames, native {row['native_mismatches']} mismatches"
                  + (f", qemu {row['qemu_mismatches']} mismatches" if use_qemu else ""), file=sys.stderr)
    report["seconds"] = round(time.monotonic() - t0, 1)
    report["qemu"] = use_qemu
    total = report["mismatches"]["native"] + report["mismatches"]["qemu"]
    if args.json:
        print(json.dumps(report, indent=1))
    else:
        print(f"{report['frames']} frames over {len(VARIANTS)} variants "
              f"(demo recording + {args.random_frames} random frames each), {report['seconds']} s")
        print(f"reference vs native: {report['mismatches']['native']} mismatches")
        print("reference vs QEMU:   " + (f"{report['mismatches']['qemu']} mismatches" if use_qemu else "not run"))
    return 1 if total else 0


if __name__ == "__main__":
    sys.exit(main())
