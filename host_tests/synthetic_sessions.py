"""Small synthetic labelled recordings for the rest-decision and cross-session tests.

Each gesture drives its own pair of channels with Gaussian EMG of a fixed
amplitude; rest is low noise on every channel. The timeline alternates rest
and gesture blocks (one block of each gesture per repetition), one segment,
200 Hz: long enough for the 1 Hz envelope to settle inside every block.
"""

from __future__ import annotations

import numpy as np

from myogen.recording import Recording

GESTURES = ("rest", "flexion", "extension", "fist")


def make_recording(seed: int = 0, repetitions: int = 3, seconds: float = 3.0, rest_amp: float = 2.0,
                   gesture_amp: tuple[float, ...] = (30.0, 20.0, 40.0), scale: float = 1.0,
                   gestures: tuple[str, ...] = GESTURES) -> Recording:
    """``scale`` multiplies every amplitude (an armband put on tighter or looser)."""
    rng = np.random.default_rng(seed)
    block = int(seconds * 200)
    emg, labels, reps = [], [], []
    for r in range(repetitions):
        for g in range(1, len(gestures)):
            for label in (0, g):
                amp = np.full(8, rest_amp)
                if label:
                    amp[[2 * (label - 1) % 8, (2 * (label - 1) + 1) % 8]] = gesture_amp[label - 1]
                x = rng.normal(0.0, 1.0, (block, 8)) * amp * scale
                emg.append(np.clip(np.rint(x), -128, 127).astype(np.int16))
                labels.append(np.full(block, label))
                reps.append(np.full(block, r))
    emg = np.concatenate(emg)
    return Recording(emg=emg, labels=np.concatenate(labels), repetitions=np.concatenate(reps),
                     segments=np.zeros(len(emg), dtype=np.int64), sample_rate=200.0, gestures=gestures,
                     sources=(f"synthetic-{seed}",))
