"""The Q31 biquad that the firmware runs, as integer numpy code.

This is CMSIS-DSP's ``arm_biquad_cas_df1_32x64_q31`` structure (one stage):
Direct Form I, Q31 coefficients ``{b0, b1, b2, -a1, -a2}`` scaled by
``2**-POST_SHIFT``, Q31 input history, Q63 output history and a 64-bit
accumulator. A 1 Hz low-pass at 200 Hz has its poles at |z| ~ 0.978, so Q15
coefficients would collapse; the Q63 feedback keeps the DC gain right.

Every operation below is the one the generated C performs, in the same order,
with the same truncations: :func:`filter_q31_python` is the bit-exact reference.
:func:`filter_q31` runs the same integers in C (``myogen/_kernels/biquad.c``,
built by :mod:`myogen.kernels`), about a hundred times faster, and falls back
to the Python loop, with one warning, where no C compiler works.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from . import kernels

POST_SHIFT = 1
Q31_ONE = 1 << 31
_MASK32 = np.int64(0xFFFFFFFF)
BACKENDS = ("auto", "c", "python")

_warned_fallback = False


@dataclass(frozen=True)
class BiquadQ31:
    """Quantised coefficients ``{b0, b1, b2, -a1, -a2} * 2**(31 - POST_SHIFT)``."""

    b0: int
    b1: int
    b2: int
    neg_a1: int
    neg_a2: int
    post_shift: int = POST_SHIFT

    @classmethod
    def from_float(cls, b, a, post_shift: int = POST_SHIFT) -> "BiquadQ31":
        """Quantise a float biquad ``b, a`` (``a[0] == 1``), rounding to nearest."""
        b = [float(v) for v in b]
        a = [float(v) for v in a]
        if len(b) != 3 or len(a) != 3 or a[0] != 1.0:
            raise ValueError("need one normalised biquad section: b[3], a[3] with a[0] == 1")
        scale = float(1 << (31 - post_shift))
        values = [b[0], b[1], b[2], -a[1], -a[2]]
        q = [int(round(v * scale)) for v in values]
        for v, qi in zip(values, q):
            if not -Q31_ONE <= qi < Q31_ONE:
                raise ValueError(f"coefficient {v} does not fit Q31 with postShift {post_shift}")
        return cls(*q, post_shift=post_shift)

    @property
    def coefficients(self) -> tuple[int, int, int, int, int]:
        """In CMSIS order: b0, b1, b2, -a1, -a2."""
        return (self.b0, self.b1, self.b2, self.neg_a1, self.neg_a2)

    def as_float(self) -> tuple[np.ndarray, np.ndarray]:
        """The float ``b, a`` this quantised section really implements."""
        s = float(1 << (31 - self.post_shift))
        b = np.array([self.b0, self.b1, self.b2], dtype=float) / s
        a = np.array([1.0, -self.neg_a1 / s, -self.neg_a2 / s])
        return b, a


def mult32x64(y_q63: np.ndarray, coeff: int) -> np.ndarray:
    """CMSIS ``mult32x64``: (low 32 bits * c) >> 32 plus (high 32 bits * c).

    The low word is taken as unsigned; both shifts are arithmetic. With
    |c| < 2**31 neither product leaves int64.
    """
    c = np.int64(coeff)
    low = ((y_q63 & _MASK32) * c) >> np.int64(32)
    high = (y_q63 >> np.int64(32)) * c
    return low + high


def _start_state(shape: tuple[int, ...], state: tuple[np.ndarray, ...] | None) -> tuple[np.ndarray, ...]:
    if state is None:
        zeros = np.zeros(shape, dtype=np.int64)
        return zeros, zeros.copy(), zeros.copy(), zeros.copy()
    return tuple(np.asarray(s, dtype=np.int64) for s in state)


def filter_q31(
    x: np.ndarray, section: BiquadQ31, state: tuple[np.ndarray, ...] | None = None,
    backend: str = "auto",
) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
    """Run the section over ``x`` (time along axis 0; any trailing shape).

    ``x`` holds Q31 values as integers. Returns the Q31 output (int32) and
    the state ``(x1, x2, y1, y2)`` (x as int64 holding int32 values, y Q63),
    so a stream can be filtered in pieces.

    ``backend``: ``"c"`` (the kernel; :class:`~myogen.kernels.KernelBuildError`
    if it cannot be built), ``"python"`` (:func:`filter_q31_python`) or
    ``"auto"`` (C, else Python with a one-time warning). Both give the same
    integers (tested) wherever the loop returns -- outside the valid domain
    too, where numpy's int64 wraps and so does the kernel -- so the choice
    only changes the speed. A post shift outside 0..30 (no design has one)
    always takes the loop.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if backend == "python" or not 0 <= section.post_shift <= 30:  # the kernel's shift range
        return filter_q31_python(x, section, state)
    if backend == "auto" and not c_kernel_available():
        return filter_q31_python(x, section, state)
    x = np.asarray(x, dtype=np.int64)
    x1, x2, y1, y2 = _start_state(x.shape[1:], state)
    packed = np.ascontiguousarray(np.stack(np.broadcast_arrays(x1, x2, y1, y2)).reshape(4, -1))
    y = kernels.biquad_q31(np.ascontiguousarray(x), section.coefficients, section.post_shift, packed)
    shape = x.shape[1:]
    return y, tuple(packed[i].reshape(shape) for i in range(4))


def c_kernel_available() -> bool:
    """Whether the C kernel builds; warns once (per process) when it does not."""
    global _warned_fallback
    try:
        kernels.load()
    except kernels.KernelBuildError as exc:
        if not _warned_fallback:
            _warned_fallback = True
            warnings.warn(f"{exc}; using the (much slower) Python filter loop", RuntimeWarning, stacklevel=3)
        return False
    return True


def filter_q31_python(
    x: np.ndarray, section: BiquadQ31, state: tuple[np.ndarray, ...] | None = None
) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
    """:func:`filter_q31` as a per-sample loop of numpy int64 operations: the readable reference."""
    x = np.asarray(x, dtype=np.int64)
    x1, x2, y1, y2 = _start_state(x.shape[1:], state)
    b0, b1, b2, na1, na2 = (np.int64(c) for c in section.coefficients)
    shift = np.int64(section.post_shift + 1)
    out_shift = np.int64(32 - (section.post_shift + 1))
    y = np.empty(x.shape, dtype=np.int32)
    with np.errstate(over="raise"):
        for n in range(x.shape[0]):
            xn = x[n]
            acc = xn * b0 + x1 * b1 + x2 * b2
            acc = acc + mult32x64(y1, section.neg_a1) + mult32x64(y2, section.neg_a2)
            x2, x1, y2 = x1, xn, y1
            y1 = acc << shift  # Q63 state; cannot wrap for |output| < 2**31
            y[n] = (acc >> out_shift).astype(np.int32)
    return y, (x1, x2, y1, y2)
