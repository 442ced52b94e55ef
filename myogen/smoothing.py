"""Short-window decision smoothing: majority vote over the last N decisions.

Prostheses commonly smooth the classifier's output so that a single odd
frame does not move the hand. Here the vote runs on the decisions at the
feature rate (50 Hz by default, so N = 5 is 100 ms of history):

* the output at frame t is the gesture with the most votes among the
  decisions t-N+1 .. t of the same segment (a segment is one continuous
  recording; the window starts empty at its first frame, as the device does
  after power-up, so early frames vote over fewer decisions);
* ties go to rest when rest is among the tied gestures (a tie never
  activates the hand), otherwise to the lowest gesture index.

Integer-friendly on purpose: the firmware keeps a ring buffer of N labels
and one small counter per gesture (increment the new label, decrement the
one leaving the window) and takes an argmax with a fixed tie order.
"""

from __future__ import annotations

import numpy as np

from .errors import ParameterError


def check_window(n: int) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ParameterError(f"--smooth must be a whole number of decisions >= 1, got {n!r}")
    return int(n)


def majority_vote(decisions: np.ndarray, segments: np.ndarray, n: int, n_classes: int,
                  rest_index: int | None) -> np.ndarray:
    """Smoothed decisions (same shape); ``n = 1`` returns a copy."""
    n = check_window(n)
    d = np.asarray(decisions, dtype=np.int64)
    seg = np.asarray(segments)
    if n == 1 or d.size == 0:
        return d.copy()
    # position of each frame within its segment: the window never reaches back past the segment start
    start = np.r_[True, seg[1:] != seg[:-1]]
    first = np.maximum.accumulate(np.where(start, np.arange(d.size), 0))
    lo = np.maximum(np.arange(d.size) - n + 1, first)
    counts = np.empty((d.size, n_classes), dtype=np.int64)
    for c in range(n_classes):
        run = np.r_[0, np.cumsum(d == c)]
        counts[:, c] = run[np.arange(d.size) + 1] - run[lo]
    # ties: rest first, then the lowest index -> order the columns so argmax's first-wins does it
    order = list(range(n_classes))
    if rest_index is not None:
        order.remove(rest_index)
        order.insert(0, rest_index)
    order = np.asarray(order)
    return order[np.argmax(counts[:, order], axis=1)]
