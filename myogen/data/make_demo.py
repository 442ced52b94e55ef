"""Rebuild ``myogen/data/demo.npz``, the bundled demo recording.

Usage (from the repository root)::

    python myogen/data/make_demo.py /path/to/myo-readings-dataset [--out myogen/data/demo.npz]

The argument is a checkout of aljazfrancic/myo-readings-dataset (MIT; the
subset in ``../shared/datasets/myo-readings-subset`` will do), or the session
folder itself. The demo is session ``_readings_right_hand/12345-1``, files
0, 1, 2, 5, 6 and 7 (rest, flexion, extension, pronation, supination, fist),
imported whole with myogen's myo-readings importer (6 repetitions; 0.txt cut
into 6 equal contiguous blocks; one segment per file) and written with
:func:`myogen.importers.save_npz` (int8, compressed). The arrays are the same
on every run (only the zip container's timestamps differ).
"""

from __future__ import annotations

import dataclasses

import argparse
from pathlib import Path

from myogen.importers import myo_readings, save_npz
from myogen.recording import Recording

SESSION = Path("_readings_right_hand") / "12345-1"
GESTURES = ("rest", "flexion", "extension", "pronation", "supination", "fist")
SOURCE = (
    "aljazfrancic/myo-readings-dataset@2630b1d _readings_right_hand/12345-1 "
    "files 0,1,2,5,6,7 (MIT, see LICENSE-demo.txt)"
)


def make_demo(dataset: Path) -> Recording:
    """The demo recording, from the dataset folder (or the session folder)."""
    dataset = Path(dataset)
    session = dataset / SESSION
    if not session.is_dir() and dataset.name == SESSION.name:
        session = dataset
    only = tuple(myo_readings.LABELS.index(g) for g in GESTURES)
    rec = myo_readings.load(session, only=only)
    if rec.gestures != GESTURES:
        raise SystemExit(f"unexpected gestures {rec.gestures}")
    return dataclasses.replace(rec, sources=(SOURCE,))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Rebuild myogen/data/demo.npz.")
    parser.add_argument("dataset", type=Path, help="myo-readings-dataset folder (holds _readings_right_hand/)")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "demo.npz")
    args = parser.parse_args(argv)
    rec = make_demo(args.dataset)
    save_npz(rec, args.out)
    print(
        f"wrote {args.out}: {rec.n_frames} frames, {len(rec.gestures)} gestures, "
        f"{args.out.stat().st_size} bytes"
    )


if __name__ == "__main__":
    main()
