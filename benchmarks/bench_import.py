"""Peak memory and time of reading a large CSV, and of ``train`` on it: this tree against another git ref.

A 2-million-row plain CSV (8 channels, 4 gestures, 5 repetitions; ~70 MB)
is generated in a temporary folder. Each measurement runs in its own
subprocess, whose peak resident memory (``ru_maxrss`` from ``wait4``) and
wall time are printed; "load" only reads the file (``load_sources``),
"train" runs ``myogen train --no-cv --no-firmware``. The "before" code is
``git archive REF`` of this repository (myogen/ and its shipped folders)
unpacked into a temporary folder and put first on PYTHONPATH, so both run in the same script run on
the same file. Figures are printed, never asserted.

    python benchmarks/bench_import.py [--rows 2000000] [--before-ref main] [--skip-before]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
GESTURES = ("rest", "flexion", "extension", "fist")
REPS = 5
SHIPPED = ("myogen", "templates", "firmware", "cmake")  # what `train` needs from a checkout


def write_csv(path: Path, rows: int, seed: int = 0) -> None:
    """``rows`` lines: runs of one gesture and repetition, EMG whose amplitude depends on the gesture."""
    rng = np.random.default_rng(seed)
    run = -(-rows // (len(GESTURES) * REPS))
    with path.open("w") as fh:
        fh.write("c0,c1,c2,c3,c4,c5,c6,c7,label,repetition\n")
        done = 0
        for rep in range(REPS):
            for g, gesture in enumerate(GESTURES):
                n = min(run, rows - done)
                if n <= 0:
                    return
                scale = np.array([3 + 20 * g * ((c + g) % 3) for c in range(8)])
                emg = np.clip(rng.normal(size=(n, 8)) * scale, -128, 127).astype(np.int64)
                for k in range(0, n, 50_000):
                    part = emg[k : k + 50_000]
                    lines = [",".join(map(str, r)) for r in part.tolist()]
                    fh.write("".join(f"{line},{gesture},{rep}\n" for line in lines))
                done += n


def unpack(ref: str, into: Path) -> Path:
    """The package and its shipped folders at git ``ref``, unpacked under ``into`` (returned: the PYTHONPATH entry)."""
    archive = into / "src.tar"
    with archive.open("wb") as fh:
        subprocess.run(["git", "-C", str(REPO), "archive", "--format=tar", ref, *SHIPPED], stdout=fh, check=True)
    with tarfile.open(archive) as tar:
        tar.extractall(into, filter="data")
    archive.unlink()
    return into


LOAD = "import sys; from myogen.importers import load_sources; r = load_sources([sys.argv[1]]); print(r.n_frames)"


def measure(pythonpath: Path, args: list[str], cwd: Path) -> tuple[float, float, int]:
    """(seconds, peak RSS in MiB, exit status) of ``python args`` with ``pythonpath`` first."""
    env = dict(os.environ, PYTHONPATH=str(pythonpath))
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, *args], env=env, cwd=cwd, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    seconds = time.perf_counter() - t0
    err = proc.stderr.read().decode(errors="replace").strip()
    proc.stderr.close()
    code = os.waitstatus_to_exitcode(status)
    if code:
        print(f"  (exit {code}: {err.splitlines()[-1] if err else ''})")
    return seconds, usage.ru_maxrss / 1024, code


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=2_000_000)
    ap.add_argument("--before-ref", default="main", help="git ref of the 'before' code (default: main)")
    ap.add_argument("--skip-before", action="store_true", help="measure only this tree")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory(prefix="myogen-bench-import-") as tmp:
        tmp = Path(tmp)
        csv = tmp / "big.csv"
        t0 = time.perf_counter()
        write_csv(csv, args.rows)
        size = csv.stat().st_size
        print(f"{args.rows} rows, {size / 2**20:.1f} MiB CSV (written in {time.perf_counter() - t0:.1f} s)")

        trees = {"after (this tree)": REPO}
        if not args.skip_before:
            old = tmp / "before"
            old.mkdir()
            trees[f"before ({args.before_ref})"] = unpack(args.before_ref, old)
        results = {}
        for name, tree in trees.items():
            for what, cmd in (
                ("load", ["-c", LOAD, str(csv)]),
                ("train", ["-m", "myogen.cli", "train", str(csv), "--out", str(tmp / f"out-{len(results)}"),
                           "--no-cv", "--no-firmware", "--quiet"]),
            ):
                seconds, peak, code = measure(tree, cmd, tmp)
                results[name, what] = (seconds, peak)
                flag = "" if code == 0 else f"  [failed, exit {code}]"
                print(f"{name:22s} {what:5s}  {seconds:7.1f} s  peak RSS {peak:8.0f} MiB "
                      f"({peak * 2**20 / size:5.1f} x the file){flag}")
        if not args.skip_before:
            before = f"before ({args.before_ref})"
            for what in ("load", "train"):
                (t_new, m_new), (t_old, m_old) = results["after (this tree)", what], results[before, what]
                print(f"{what}: peak memory {m_old / m_new:.1f}x lower, time {t_old / t_new:.1f}x faster than before")


if __name__ == "__main__":
    main()
