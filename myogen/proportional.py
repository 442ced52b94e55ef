"""Rest gate and proportional scale (DESIGN.md section 1, steps 3, 4 and 7).

* magnitude ``m`` = mean of the channel envelopes;
* ``t0`` = mean training magnitude of the rest class, threshold ``t = g * t0``:
  below it the output is rest with scale 0;
* ``m0 = t / v``; for the winning gesture c,
  ``s = clip((m - m0) / (m_max[c] - m0), 0, 1)`` with ``m_max[c]`` the mean
  training magnitude of gesture c.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import DataError, ParameterError
from .fields import Fields


#: Bounds on a stored gate (raw envelope units; an int8 envelope is at most ~150).
MAGNITUDE_LIMIT = 1e4


def magnitude(envelope: np.ndarray) -> np.ndarray:
    """Mean over channels of the envelope (raw units)."""
    return np.asarray(envelope, dtype=np.float64).mean(axis=1)


@dataclass(frozen=True)
class RestGate:
    """Fitted rest threshold and per-gesture magnitudes."""

    gain: float
    offset_divisor: float
    rest_index: int | None  # index of the rest gesture, None if the model has none
    rest_magnitude: float  # t0
    gesture_magnitude: tuple[float, ...]  # m_max per gesture (rest included, unused)
    rule: str = "gain"  # how the thresholds were fitted (informational; see myogen.decision)
    thresholds: tuple[float, ...] | None = None  # per gesture (rest's unused); None: gain * t0 for all

    @property
    def enabled(self) -> bool:
        return self.rest_index is not None and self.gain > 0

    @property
    def threshold(self) -> float:
        """t = g * t0 (0 when the gate is off)."""
        return self.gain * self.rest_magnitude if self.enabled else 0.0

    @property
    def offset(self) -> float:
        """m0 = t / v: the magnitude at which the proportional scale starts."""
        return self.threshold / self.offset_divisor

    @classmethod
    def fit(
        cls,
        mag: np.ndarray,
        labels: np.ndarray,
        n_gestures: int,
        rest_index: int | None,
        gain: float = 2.5,
        offset_divisor: float = 5.0,
    ) -> "RestGate":
        check_gate_parameters(gain, offset_divisor)
        means = []
        for c in range(n_gestures):
            sel = mag[labels == c]
            if sel.size == 0:
                raise DataError(f"gesture index {c} has no training samples")
            means.append(float(sel.mean()))
        t0 = means[rest_index] if rest_index is not None else 0.0
        return cls(
            gain=float(gain),
            offset_divisor=float(offset_divisor),
            rest_index=rest_index,
            rest_magnitude=t0,
            gesture_magnitude=tuple(means),
        )

    def is_rest(self, mag: np.ndarray) -> np.ndarray:
        """Frames the gate sends to rest (``m < t``)."""
        if not self.enabled:
            return np.zeros(np.shape(mag), dtype=bool)
        return np.asarray(mag) < self.threshold

    def scale(self, mag: np.ndarray, gesture: np.ndarray) -> np.ndarray:
        """Proportional scale 0..1 for each frame's winning gesture (rest → 0)."""
        mag = np.asarray(mag, dtype=np.float64)
        gesture = np.asarray(gesture)
        top = np.asarray(self.gesture_magnitude)[gesture]
        span = top - self.offset
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(span > 0, (mag - self.offset) / span, np.where(mag > self.offset, 1.0, 0.0))
        s = np.clip(s, 0.0, 1.0)
        if self.rest_index is not None:
            s = np.where(gesture == self.rest_index, 0.0, s)
        return s

    def to_dict(self) -> dict:
        return {
            "gain": self.gain,
            "offset_divisor": self.offset_divisor,
            "rest_index": self.rest_index,
            "rest_magnitude": self.rest_magnitude,
            "threshold": self.threshold,
            "offset": self.offset,
            "gesture_magnitude": list(self.gesture_magnitude),
            "rule": self.rule,
            "thresholds": None if self.thresholds is None else [float(t) for t in self.thresholds],
        }

    @classmethod
    def from_dict(cls, d: dict, where: str = "model", n_gestures: int | None = None,
                  prefix: str = "gate") -> "RestGate":
        """Read the gate written by :meth:`to_dict`, checking every field (DataError naming it)."""
        f = Fields(d, where, prefix)
        magnitudes = f.array("gesture_magnitude", min_len=1, length=n_gestures)
        rest_index = f.get("rest_index")
        gate = cls(
            gain=f.number("gain", lo=GAIN_RANGE[0], hi=GAIN_RANGE[1]),
            offset_divisor=f.number("offset_divisor", lo=OFFSET_DIVISOR_RANGE[0], hi=OFFSET_DIVISOR_RANGE[1]),
            rest_index=None if rest_index is None else f.integer("rest_index", 0, len(magnitudes) - 1),
            rest_magnitude=f.number("rest_magnitude", lo=0.0, hi=MAGNITUDE_LIMIT),
            gesture_magnitude=tuple(
                f.number("gesture_magnitude", lo=-MAGNITUDE_LIMIT, hi=MAGNITUDE_LIMIT, value=v, what=f"[{i}]")
                for i, v in enumerate(magnitudes)),
            # older model.json files have neither key: the paper's gate
            rule=f.string("rule", ("gain", "per_gesture", "rest_prototypes")) if f.has("rule") else "gain",
            thresholds=None if f.data.get("thresholds") is None else tuple(
                f.number("thresholds", lo=0.0, hi=MAGNITUDE_LIMIT, value=v, what=f"[{i}]")
                for i, v in enumerate(f.array("thresholds", length=len(magnitudes)))),
        )
        if not math.isfinite(gate.offset):
            raise f.error("offset_divisor", f"{gate.offset_divisor:g} makes the scale offset "
                                            "(threshold / offset_divisor) infinite")
        # threshold and offset are derived: an edited copy would be silently ignored, so refuse it
        for key, value in (("threshold", gate.threshold), ("offset", gate.offset)):
            if f.has(key):
                stored = f.number(key)
                if not math.isclose(stored, value, rel_tol=1e-9, abs_tol=1e-12):
                    raise f.error(key, f"is {stored:g}, but gain, rest_magnitude and offset_divisor give "
                                       f"{value:g} (edited by hand?)")
        return gate

#: Sane ranges of the gate's options (the quantiser proves the constants fit
#: for any value in them). A threshold of 1000 x the rest magnitude is already
#: beyond any contraction; an offset divisor below 0.01 puts the start of the
#: scale a hundred thresholds up, above 1e6 it is 0 to a millionth.
GAIN_RANGE = (0.0, 1000.0)
OFFSET_DIVISOR_RANGE = (0.01, 1e6)


def check_gate_parameters(gain: float, offset_divisor: float) -> None:
    lo, hi = GAIN_RANGE
    if not (np.isfinite(gain) and lo <= gain <= hi):
        raise ParameterError(f"--gain must be a number from {lo:g} to {hi:g} (0 disables the rest gate), got {gain!r}")
    lo, hi = OFFSET_DIVISOR_RANGE
    if not (np.isfinite(offset_divisor) and lo <= offset_divisor <= hi):
        raise ParameterError(f"--offset-divisor must be a number from {lo:g} to {hi:g}, got {offset_divisor!r}")
