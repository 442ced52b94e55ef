"""The quantiser: float :class:`~myogen.model.Model` → :class:`FixedModel`.

Every Q format, rounding rule and overflow bound of the firmware is decided
here and nowhere else; :mod:`myogen.reference` and the templates only read
the :class:`FixedModel`. The semantics are written out in
``docs/architecture.md`` ("The firmware's semantics").

Bounds are proved, not hoped for:

* the envelope of any int8 input lies in ``[E_MIN, E_MAX]`` (the filter's
  impulse response, positive and negative parts, times 128, plus a margin
  for the fixed-point rounding), well inside int32;
* features are saturated into ``[VMIN, VMAX]`` and prototypes are clipped
  into the same range, so every per-channel difference is at most
  ``VMAX - VMIN`` (at most 32767, so the Cortex-M4's 16-bit SIMD lanes never
  wrap) and the worst-case distance sum is ``D * (VMAX - VMIN)**2``;
* the accumulator is 32-bit when that sum fits int32 (``__smlad``), else
  64-bit (``__smlald``).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass

import numpy as np

from . import __version__
from .biquad_q31 import BiquadQ31
from .envelope import INPUT_SHIFT, envelope_bounds
from .errors import ParameterError
from .model import Model
from .normalization import CLAMP_RANGE

INT16_MIN, INT16_MAX = -32768, 32767
INT32_MAX = (1 << 31) - 1
SCALE_ONE_Q15 = 32767
#: Smallest (m_max - m0) the scale reciprocal can represent: 32767 * 2**32 / span < 2**32.
MIN_SPAN_Q23 = 32768
#: Headroom added to the analytic envelope bound for fixed-point rounding noise.
ENVELOPE_MARGIN_Q31 = 1 << 16
#: Feature shift used before normalisation (features < 2**14, sums of squares fit uint32).
NORMALIZED_FEATURE_SHIFT = 17
GATE_SUM_SHIFT = INPUT_SHIFT + 3  # S = sum of 8 Q23 envelopes = 8 * 2**23 * m


@dataclass(frozen=True)
class FixedModel:
    """Everything the firmware needs, as integers."""

    gestures: tuple[str, ...]
    channels: int
    coefficients: tuple[int, int, int, int, int]  # CMSIS order b0, b1, b2, -a1, -a2 (Q31 / 2)
    post_shift: int
    input_shift: int
    envelope_min: int  # E bounds (Q31)
    envelope_max: int
    gate_enabled: bool
    gate_sum: int  # rest iff sum of envelopes < gate_sum
    rest_index: int  # -1 if no rest gesture
    feature_shift: int
    normalization: str
    norm_bits: int  # NUM = 2**norm_bits (unused for "none")
    value_scale: float  # float feature = integer feature / value_scale
    vmin: int
    vmax: int
    metric: str
    prototypes: tuple[tuple[int, ...], ...]  # (M, D) int16
    prototype_gesture: tuple[int, ...]  # (M,)
    offset_q23: int  # m0
    mmax_q23: tuple[int, ...]  # per gesture
    scale_recip: tuple[int, ...]  # per gesture, uint32 (0 for rest)
    accumulator_bits: int  # 32 or 64
    distance_bound: int  # worst-case distance sum
    model_hash: str
    myogen_version: str = __version__
    notes: tuple[str, ...] = ()

    @property
    def n_prototypes(self) -> int:
        return len(self.prototypes)

    @property
    def n_gestures(self) -> int:
        return len(self.gestures)

    @property
    def max_difference(self) -> int:
        return self.vmax - self.vmin

    @property
    def narrow_feedforward(self) -> bool:
        """Whether b0 r0 + b1 r1 + b2 r2 fits int32 for rectified samples r <= 128."""
        return 128 * sum(abs(c) for c in self.coefficients[:3]) <= INT32_MAX

    @property
    def features_need_saturation(self) -> bool:
        """False when every envelope the filter can produce already maps inside [vmin, vmax]."""
        if self.normalization != "none":
            return True
        return not (self.envelope_min >> self.feature_shift >= self.vmin
                    and self.envelope_max >> self.feature_shift <= self.vmax)

    @property
    def dot_product_search(self) -> bool:
        """Whether the 1-NN may rank prototypes by the score ``2 v.w - |w|^2`` in int32.

        ``|v - w|^2 = |v|^2 - (2 v.w - |w|^2)`` and ``|v|^2`` is the same for
        every prototype, so the largest score is the nearest prototype (the
        Cortex-M4 path then needs one SMLAD per two channels, no SSUB16).
        Needs: euclidean, 32-bit accumulator, an even channel count of at
        most 8 (the query is held in four registers), ``2v`` inside int16
        lanes and ``D * max(|vmin|, |vmax|)**2`` (which bounds ``|v|^2``,
        ``|w|^2`` and so every score) inside int32.
        """
        peak = max(abs(self.vmin), abs(self.vmax))
        return (self.metric == "euclidean" and self.accumulator_bits == 32
                and self.channels % 2 == 0 and self.channels <= 8
                and 2 * self.vmax <= INT16_MAX and 2 * self.vmin >= INT16_MIN
                and self.channels * peak * peak <= INT32_MAX)

    def prototype_array(self) -> np.ndarray:
        return np.asarray(self.prototypes, dtype=np.int64).reshape(self.n_prototypes, self.channels)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["prototypes"] = [list(p) for p in self.prototypes]
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1, sort_keys=True) + "\n"

    @classmethod
    def from_dict(cls, d: dict, where: str = "fixed_model.json") -> "FixedModel":
        """Read :meth:`to_dict`'s output back; DataError (naming ``where`` and the field) unless
        every field has its declared type, fits its C type and the quantiser's invariants hold."""
        from .fixed_validation import fixed_model_from_dict

        return fixed_model_from_dict(cls, d, where)

    def fingerprint(self) -> str:
        """sha256 of the integer model (what the generated C is made from)."""
        blob = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":")).encode()
        return hashlib.sha256(blob).hexdigest()


def _distance_bound(metric: str, channels: int, max_diff: int) -> int:
    if metric == "euclidean":
        return channels * max_diff * max_diff
    if metric == "manhattan":
        return channels * max_diff
    if metric == "chebyshev":
        return max_diff
    raise ParameterError(f"unknown metric {metric!r}")


def _fits(metric: str, channels: int, vmin: int, vmax: int, accumulator_bits: int) -> bool:
    if vmin < INT16_MIN or vmax > INT16_MAX or vmax - vmin > INT16_MAX:
        return False
    bound = _distance_bound(metric, channels, vmax - vmin)
    return bound <= (INT32_MAX if accumulator_bits == 32 else (1 << 63) - 1)


def _feature_format(
    model: Model, e_min: int, e_max: int, accumulator_bits: int
) -> tuple[int, int, float, int, int]:
    """(feature_shift, norm_bits, value_scale, vmin, vmax) with the most precision that fits."""
    d = model.channels
    if model.normalization == "none":
        for shift in range(0, 31):
            vmin, vmax = e_min >> shift, e_max >> shift
            if _fits(model.metric, d, vmin, vmax, accumulator_bits):
                return shift, 0, 2.0 ** (INPUT_SHIFT - shift), vmin, vmax
        raise ParameterError("no feature shift keeps the distance within the accumulator")
    lo, hi = CLAMP_RANGE[model.normalization]
    per_unit = 8 if model.normalization == "l1" else 1  # l1: v = f*NUM/sum = (x/mean) * NUM/8
    f_max = max(abs(e_min), abs(e_max)) >> NORMALIZED_FEATURE_SHIFT
    for bits in range(16, 0, -1):
        num = 1 << bits
        if f_max * num > INT32_MAX:
            continue
        scale = num / per_unit
        vmin, vmax = int(math.floor(lo * scale)), int(math.ceil(hi * scale))
        if _fits(model.metric, d, vmin, vmax, accumulator_bits):
            return NORMALIZED_FEATURE_SHIFT, bits, scale, vmin, vmax
    raise ParameterError("no normalisation scale keeps the distance within the accumulator")


def quantize(model: Model, accumulator_bits: int | None = None) -> FixedModel:
    """Quantise ``model``. ``accumulator_bits``: None (32 if possible), 32 or 64."""
    if accumulator_bits not in (None, 32, 64):
        raise ParameterError(f"accumulator must be 32 or 64 bits, got {accumulator_bits}")
    notes: list[str] = []
    section: BiquadQ31 = model.design.q31()
    lo, hi = envelope_bounds(model.design)
    e_min = int(math.floor(lo * (1 << INPUT_SHIFT))) - ENVELOPE_MARGIN_Q31
    e_max = int(math.ceil(hi * (1 << INPUT_SHIFT))) + ENVELOPE_MARGIN_Q31
    if e_max > INT32_MAX or e_min < -(1 << 31):
        raise ParameterError("the envelope filter's gain would overflow Q31")

    bits = accumulator_bits or 32
    try:
        shift, norm_bits, scale, vmin, vmax = _feature_format(model, e_min, e_max, bits)
    except ParameterError:
        if accumulator_bits is not None:
            raise
        bits = 64
        shift, norm_bits, scale, vmin, vmax = _feature_format(model, e_min, e_max, bits)

    protos = np.rint(model.prototypes * scale)
    clipped = int(np.count_nonzero((protos < vmin) | (protos > vmax)))
    if clipped:
        notes.append(f"{clipped} prototype value(s) clipped into the feature range [{vmin}, {vmax}]")
    protos = np.clip(protos, vmin, vmax).astype(np.int64)

    gate = model.gate
    rest_index = gate.rest_index if gate.rest_index is not None else -1
    gate_sum = int(math.ceil(gate.threshold * (1 << GATE_SUM_SHIFT))) if gate.enabled else 0
    offset_q23 = int(round(gate.offset * (1 << INPUT_SHIFT)))
    mmax = [int(round(m * (1 << INPUT_SHIFT))) for m in gate.gesture_magnitude]
    recips = []
    for g, top in enumerate(mmax):
        if g == rest_index:
            recips.append(0)
            continue
        span = top - offset_q23
        if span < MIN_SPAN_Q23:
            notes.append(
                f"gesture {model.gestures[g]!r}: mean magnitude barely above the scale offset; "
                "its scale saturates early"
            )
            span = MIN_SPAN_Q23
        recips.append((SCALE_ONE_Q15 << 32) // span)

    return FixedModel(
        gestures=model.gestures,
        channels=model.channels,
        coefficients=section.coefficients,
        post_shift=section.post_shift,
        input_shift=INPUT_SHIFT,
        envelope_min=e_min,
        envelope_max=e_max,
        gate_enabled=gate.enabled,
        gate_sum=gate_sum,
        rest_index=rest_index,
        feature_shift=shift,
        normalization=model.normalization,
        norm_bits=norm_bits,
        value_scale=float(scale),
        vmin=vmin,
        vmax=vmax,
        metric=model.metric,
        prototypes=tuple(tuple(int(v) for v in row) for row in protos),
        prototype_gesture=tuple(int(v) for v in model.prototype_labels),
        offset_q23=offset_q23,
        mmax_q23=tuple(mmax),
        scale_recip=tuple(recips),
        accumulator_bits=bits,
        distance_bound=_distance_bound(model.metric, model.channels, vmax - vmin),
        model_hash=model.content_hash(),
        notes=tuple(notes),
    )
