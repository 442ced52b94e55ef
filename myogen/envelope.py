"""The linear envelope: rectify, then a causal 2nd-order Butterworth low-pass.

Two implementations of the same signal chain:

* :func:`envelope_float` -- scipy, float64, for analysis and comparison;
* :func:`envelope_fixed` -- the integer reference the firmware runs
  (:mod:`myogen.biquad_q31`); training uses it by default so the model sees
  the features the device computes.

Both return the envelope in *raw units* (the scale of the int8 samples, so a
constant full-scale input of 128 gives 128). The fixed version also exposes
its native Q31 integers through :func:`envelope_q31`.

The filter restarts from zero state at the start of every segment of a
recording (every continuous stretch), as the device does after power-up.

The float design and impulse response come from :mod:`myogen.filter_design`
(scipy's operations, without importing scipy: that import alone is a large
share of a short command); scipy is imported only by :func:`envelope_float`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import biquad_q31
from .biquad_q31 import BiquadQ31, filter_q31
from .errors import ParameterError
from .filter_design import butter_lowpass, impulse_response

#: ``|x| << INPUT_SHIFT`` puts the rectified int8 sample (0..128) into Q31:
#: 128 << 23 = 2**30, leaving one bit of headroom for the filter's overshoot.
INPUT_SHIFT = 23
RAW_PER_Q31 = float(1 << INPUT_SHIFT)
#: Largest sample rate / cut-off ratio accepted (1 Hz at 10 kHz): up to it the Q31
#: coefficients keep the filter stable with b0 well above one LSB, and the quantiser's
#: envelope bound covers the rounded coefficients as well as the float design.
MAX_RATE_PER_CUTOFF = 10000.0


@dataclass(frozen=True)
class LowpassDesign:
    """The envelope filter: order, cut-off and the rate it runs at."""

    sample_rate: float
    cutoff_hz: float = 1.0
    order: int = 2

    def __post_init__(self) -> None:
        if isinstance(self.order, bool) or self.order != 2:
            raise ParameterError(f"the envelope filter is one biquad: order must be 2, got {self.order!r}")
        for name in ("sample_rate", "cutoff_hz"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ParameterError(f"the envelope filter's {name} must be a finite number, got {value!r}")
        if not self.sample_rate > 0:
            raise ParameterError(f"the sample rate must be positive, got {self.sample_rate} Hz")
        if not (0 < self.cutoff_hz < self.sample_rate / 2):
            raise ParameterError(
                f"cut-off {self.cutoff_hz} Hz must lie between 0 and half the sample rate "
                f"({self.sample_rate / 2} Hz)"
            )
        if self.sample_rate / self.cutoff_hz > MAX_RATE_PER_CUTOFF:
            raise ParameterError(
                f"cut-off {self.cutoff_hz:g} Hz is too low for {self.sample_rate:g} Hz: the sample rate may be "
                f"at most {MAX_RATE_PER_CUTOFF:g} times the cut-off"
            )
        try:
            self.q31()
        except ValueError as exc:
            raise ParameterError(f"the envelope filter ({self.cutoff_hz:g} Hz at {self.sample_rate:g} Hz) "
                                 f"cannot be quantised: {exc}") from None

    def ba(self) -> tuple[np.ndarray, np.ndarray]:
        """Float Butterworth coefficients (scipy's design, bit for bit: :mod:`myogen.filter_design`)."""
        return butter_lowpass(self.cutoff_hz, self.sample_rate)

    def q31(self) -> BiquadQ31:
        """The quantised section the firmware uses."""
        b, a = self.ba()
        return BiquadQ31.from_float(b, a)

    def to_dict(self) -> dict:
        b, a = self.ba()
        return {
            "type": "butterworth-lowpass",
            "order": self.order,
            "cutoff_hz": self.cutoff_hz,
            "sample_rate": self.sample_rate,
            "b": [float(v) for v in b],
            "a": [float(v) for v in a],
            "q31_coefficients": list(self.q31().coefficients),
            "post_shift": self.q31().post_shift,
            "input_shift": INPUT_SHIFT,
        }


def _segment_bounds(n: int, segments: np.ndarray | None) -> list[tuple[int, int]]:
    if segments is None or n == 0:
        return [(0, n)] if n else []
    change = np.flatnonzero(np.diff(segments)) + 1
    starts = np.concatenate(([0], change))
    stops = np.concatenate((change, [n]))
    return list(zip(starts.tolist(), stops.tolist()))


def rectify_q31(emg: np.ndarray) -> np.ndarray:
    """``|x| << INPUT_SHIFT`` as int64 (the filter's Q31 input)."""
    return np.abs(np.asarray(emg, dtype=np.int64)) << INPUT_SHIFT


def envelope_q31(emg: np.ndarray, design: LowpassDesign, segments: np.ndarray | None = None,
                 backend: str = "auto") -> np.ndarray:
    """Fixed-point envelope, int32 Q31 (raw units = value / 2**23).

    ``backend`` is :func:`myogen.biquad_q31.filter_q31`'s. The C kernel
    filters each segment in turn; the Python loop filters all segments
    together, padded to the longest, so it runs once per time step, not once
    per segment. Both give the same integers.
    """
    emg = np.asarray(emg)
    n, ch = emg.shape
    out = np.empty((n, ch), dtype=np.int32)
    bounds = _segment_bounds(n, segments)
    if not bounds:
        return out
    section = design.q31()
    rect = rectify_q31(emg)
    if backend == "c" or (backend == "auto" and biquad_q31.c_kernel_available()):
        for start, stop in bounds:
            out[start:stop], _ = filter_q31(rect[start:stop], section, backend="c")
        return out
    longest = max(stop - start for start, stop in bounds)
    batch = np.zeros((longest, len(bounds), ch), dtype=np.int64)
    for i, (start, stop) in enumerate(bounds):
        batch[: stop - start, i] = rect[start:stop]
    y, _ = filter_q31(batch, section, backend="python")
    for i, (start, stop) in enumerate(bounds):
        out[start:stop] = y[: stop - start, i]
    return out


def envelope_fixed(emg: np.ndarray, design: LowpassDesign, segments: np.ndarray | None = None,
                   backend: str = "auto") -> np.ndarray:
    """Fixed-point envelope in raw units (float64, exact: value / 2**23)."""
    return envelope_q31(emg, design, segments, backend).astype(np.float64) / RAW_PER_Q31


def envelope_float(emg: np.ndarray, design: LowpassDesign, segments: np.ndarray | None = None) -> np.ndarray:
    """Float envelope in raw units (scipy ``lfilter``, zero initial state per segment)."""
    from scipy import signal

    emg = np.abs(np.asarray(emg, dtype=np.float64))
    out = np.empty_like(emg)
    b, a = design.ba()
    for start, stop in _segment_bounds(emg.shape[0], segments):
        out[start:stop] = signal.lfilter(b, a, emg[start:stop], axis=0)
    return out


def envelope_bounds(design: LowpassDesign, peak: int = 128) -> tuple[float, float]:
    """Lowest and highest envelope (raw units) any input in [0, peak] can give.

    The output is the input convolved with the impulse response h, so it is
    bounded by ``peak * sum(h[h<0])`` and ``peak * sum(h[h>0])``. The
    impulse response is taken long enough for the tail to be negligible.
    """
    b, a = design.ba()
    h = impulse_response(b, a, int(40 * design.sample_rate / design.cutoff_hz))
    return peak * float(h[h < 0].sum()), peak * float(h[h > 0].sum())
