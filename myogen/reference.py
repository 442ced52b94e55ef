"""The reference predictor: integer numpy code that does exactly what the C does.

One frame at a time the firmware runs: rectify → Q31 biquad (state kept) →
magnitude → rest gate (the floor) → feature shift → normalisation → saturation →
1-NN over M prototypes (lowest index wins ties) → the winner's own threshold
(a learned rest decision) → proportional scale in Q15.
Here the filter runs step by step (vectorised over channels) and everything
after it, which has no state, is vectorised over frames. Each operation is
the C operation, including C's truncating division and arithmetic shifts.
"""

from __future__ import annotations

import numpy as np

from .biquad_q31 import BiquadQ31, filter_q31
from .errors import DataError
from .quantize import FixedModel

NO_PROTOTYPE = 0xFFFF

#: One result per frame, as the firmware and the QEMU image write it.
RESULT_DTYPE = np.dtype(
    [("gesture", "u1"), ("reserved", "u1"), ("scale_q15", "<u2"), ("prototype", "<u2"), ("magnitude", "<i4")]
)


def c_div(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """C99 integer division (truncates toward zero); ``b`` must be non-zero."""
    q = np.abs(a) // np.abs(b)
    return np.where((a < 0) != (b < 0), -q, q)


def isqrt_u32(x: np.ndarray) -> np.ndarray:
    """floor(sqrt(x)) for 0 <= x < 2**32, exact (the C uses a bitwise loop)."""
    x = np.asarray(x, dtype=np.int64)
    r = np.floor(np.sqrt(x.astype(np.float64))).astype(np.int64)
    r = np.where(r * r > x, r - 1, r)
    r = np.where((r + 1) * (r + 1) <= x, r + 1, r)
    return r


class ReferencePredictor:
    """Stateful: feed frames in pieces and the filter carries over."""

    def __init__(self, model: FixedModel):
        self.model = model
        self.section = BiquadQ31(*model.coefficients, post_shift=model.post_shift)
        self.prototypes = model.prototype_array()
        self.prototype_gesture = np.asarray(model.prototype_gesture, dtype=np.int64)
        self.recip = np.asarray(model.scale_recip, dtype=np.uint64)
        self.state: tuple[np.ndarray, ...] | None = None

    def reset(self) -> None:
        self.state = None

    def envelope(self, frames: np.ndarray) -> np.ndarray:
        """Q31 envelope per frame and channel (advances the filter state)."""
        frames = np.asarray(frames)
        if frames.ndim != 2 or frames.shape[1] != self.model.channels:
            raise DataError(f"expected frames of {self.model.channels} channels, got shape {frames.shape}")
        if frames.size and (frames.min() < -128 or frames.max() > 127):
            raise DataError("frames must hold int8 samples (-128..127)")
        u = np.abs(frames.astype(np.int64)) << self.model.input_shift
        env, self.state = filter_q31(u, self.section, self.state)
        return env.astype(np.int64)

    def features(self, env: np.ndarray) -> np.ndarray:
        """Saturated integer features (int64 holding int16 values)."""
        m = self.model
        f = env >> m.feature_shift
        if m.normalization == "none":
            v = f
        else:
            if m.normalization == "l1":
                den = f.sum(axis=1)
            elif m.normalization == "l2":
                den = isqrt_u32((f * f).sum(axis=1))
            elif m.normalization == "max":
                den = f.max(axis=1)
            else:
                raise DataError(f"unknown normalisation {m.normalization!r}")
            num = f * (1 << m.norm_bits)
            safe = np.where(den > 0, den, 1)
            v = np.where(den[:, None] > 0, c_div(num, safe[:, None]), 0)
        return np.clip(v, m.feature_min, m.feature_max)

    def nearest(self, v: np.ndarray) -> np.ndarray:
        """Index of the nearest prototype (first minimum = lowest index)."""
        out = np.empty(len(v), dtype=np.int64)
        chunk = max(1, (1 << 23) // self.prototypes.size)  # ~64 MB of int64 differences
        for start in range(0, len(v), chunk):
            diff = v[start : start + chunk, None, :] - self.prototypes[None, :, :]
            if self.model.metric == "euclidean":
                d = (diff * diff).sum(axis=2)
            elif self.model.metric == "manhattan":
                d = np.abs(diff).sum(axis=2)
            else:
                d = np.abs(diff).max(axis=2)
            out[start : start + chunk] = d.argmin(axis=1)
        return out

    def magnitude(self, total: np.ndarray) -> np.ndarray:
        """The mean envelope from the sum S: S >> log2(D), or C's S / D."""
        k = self.model.magnitude_shift
        if k is not None:
            return total >> k
        return c_div(total, np.int64(self.model.channels))

    def step_many(self, frames: np.ndarray) -> np.ndarray:
        """Run frames (n, channels) int8 through the predictor; RESULT_DTYPE array."""
        return self.decide(self.envelope(frames))

    def decide(self, env: np.ndarray) -> np.ndarray:
        """Everything after the filter, for Q31 envelopes (n, channels); stateless."""
        m = self.model
        env = np.asarray(env, dtype=np.int64)
        total = env.sum(axis=1)
        mag = self.magnitude(total)
        v = self.features(env)
        best = self.nearest(v)
        gesture = self.prototype_gesture[best]
        prototype = best.copy()
        if m.gate_enabled:
            rest = total < m.gate_sum
            if m.accept_sum is not None:
                # the winner's own threshold (rest's entry is the lowest sum: a rest winner stays)
                rest |= total < np.asarray(m.accept_sum, dtype=np.int64)[gesture]
            gesture = np.where(rest, m.rest_index, gesture)
            prototype = np.where(rest, NO_PROTOTYPE, prototype)
        num = mag - m.offset_q23
        pos = np.maximum(num, 0).astype(np.uint64)
        scaled = (pos * self.recip[gesture]) >> np.uint64(32)
        scale = np.where(num > 0, np.minimum(scaled, np.uint64(32767)).astype(np.int64), 0)
        if m.rest_index >= 0:
            scale = np.where(gesture == m.rest_index, 0, scale)
        out = np.zeros(len(env), dtype=RESULT_DTYPE)
        out["gesture"] = gesture
        out["scale_q15"] = scale
        out["prototype"] = prototype
        out["magnitude"] = mag
        return out


def predict_stream(model: FixedModel, frames: np.ndarray) -> np.ndarray:
    """Results for a whole stream from power-up (zero filter state)."""
    return ReferencePredictor(model).step_many(frames)
