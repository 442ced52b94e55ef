"""Rebuild ``myogen/data/demo.npz``, the bundled demo recording.

Usage (from the repository root)::

    python myogen/data/make_demo.py /path/to/myo-readings-dataset [--out myogen/data/demo.npz]

The argument is a checkout of aljazfrancic/myo-readings-dataset (MIT; the
subset under ``../shared/datasets/myo-readings-subset`` will do). The demo is
session ``_readings_right_hand/12345-1``, files 0, 1, 2, 5, 6 and 7 (rest,
flexion, extension, pronation, supination, fist), imported with myogen's
myo-readings importer (6 repetitions; 0.txt cut into 6 equal blocks), every
frame kept, and written with :func:`myogen.importers.save_npz`. The arrays
are the same on every run (the zip container's timestamps are not).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from myogen.importers import myo_readings, save_npz
from myogen.recording import Recording, concatenate, select_gestures

SESSION = Path("_readings_right_hand") / "12345-1"
GESTURES = ("rest", "flexion", "extension", "pronation", "supination", "fist")
SOURCE = (
    "aljazfrancic/myo-readings-dataset@2630b1d _readings_right_hand/12345-1 "
    "files 0,1,2,5,6,7 (MIT, see LICENSE-demo.txt)"
)


def make_demo(dataset: Path) -> Recording:
    session = dataset / SESSION
    if not session.is_dir() and dataset.name == SESSION.name:
        session = dataset  # the session folder itself was given
    rec = select_gestures(myo_readings.load(session), GESTURES)
    rec = concatenate([rec])  # renumber the kept segments 0..5
    return Recording(
        emg=rec.emg,
        labels=rec.labels,
        repetitions=rec.repetitions,
        segments=rec.segments,
        sample_rate=rec.sample_rate,
        gestures=rec.gestures,
        sources=(SOURCE,),
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("dataset", type=Path, help="myo-readings-dataset folder (holds _readings_right_hand/)")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "demo.npz")
    args = parser.parse_args(argv)
    rec = make_demo(args.dataset)
    save_npz(rec, args.out)
    print(f"wrote {args.out}: {rec.n_frames} frames, {len(rec.gestures)} gestures, "
          f"{args.out.stat().st_size} bytes")


if __name__ == "__main__":
    main()
