"""The envelope filter: Q31 reference and its C kernel vs CMSIS-DSP (bit for bit) and vs scipy (bounded)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from myogen import kernels
from myogen.biquad_q31 import BiquadQ31, filter_q31
from myogen.envelope import (
    INPUT_SHIFT,
    LowpassDesign,
    envelope_bounds,
    envelope_fixed,
    envelope_float,
    envelope_q31,
    rectify_q31,
)
from myogen.errors import ParameterError

cmsisdsp = pytest.importorskip("cmsisdsp", reason="the test extra cmsisdsp is not installed")

DESIGN = LowpassDesign(sample_rate=200.0)
#: Both implementations of the filter: the Python loop, and the C kernel where a compiler works.
BACKENDS = ["python", pytest.param("c", marks=pytest.mark.skipif(
    not kernels.available(), reason="no working C compiler for the kernels"))]


def _cmsis(x_q31: np.ndarray, section: BiquadQ31) -> np.ndarray:
    inst = cmsisdsp.arm_biquad_cas_df1_32x64_ins_q31()
    state = np.zeros(4, dtype=np.int64)
    cmsisdsp.arm_biquad_cas_df1_32x64_init_q31(
        inst, 1, np.array(section.coefficients, dtype=np.int32), state, section.post_shift
    )
    return np.asarray(cmsisdsp.arm_biquad_cas_df1_32x64_q31(inst, x_q31.astype(np.int32)))


def _streams():
    rng = np.random.default_rng(7)
    yield "uniform", rng.integers(-128, 128, 6000)
    yield "full-scale", np.full(3000, -128)
    yield "bursts", np.where((np.arange(8000) // 700) % 2 == 0, rng.integers(-128, 128, 8000), 0)
    yield "steps", np.repeat(rng.choice([-128, 127, 0, 40], 40), 150)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("name,raw", list(_streams()))
def test_fixed_filter_matches_cmsis_dsp_bit_for_bit(name, raw, backend):
    section = DESIGN.q31()
    x = rectify_q31(raw)
    ours, _ = filter_q31(x, section, backend=backend)
    assert np.array_equal(ours, _cmsis(x, section)), name


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("rate,cutoff", [(200.0, 1.0), (1000.0, 1.0), (200.0, 5.0)])
def test_other_designs_match_cmsis_dsp(rate, cutoff, backend):
    section = LowpassDesign(sample_rate=rate, cutoff_hz=cutoff).q31()
    x = rectify_q31(np.random.default_rng(3).integers(-128, 128, 5000))
    assert np.array_equal(filter_q31(x, section, backend=backend)[0], _cmsis(x, section))


@pytest.mark.parametrize("backend", BACKENDS)
def test_filter_in_pieces_equals_filter_at_once(backend):
    section = DESIGN.q31()
    x = rectify_q31(np.random.default_rng(1).integers(-128, 128, (3000, 8)))
    whole, _ = filter_q31(x, section, backend=backend)
    first, state = filter_q31(x[:1234], section, backend=backend)
    second, _ = filter_q31(x[1234:], section, state, backend=backend)
    assert np.array_equal(whole, np.concatenate([first, second]))


def test_fixed_envelope_within_stated_bound_of_scipy():
    """Q31 coefficients + Q63 feedback: within 1e-4 raw units of float64 scipy."""
    raw = np.random.default_rng(2).integers(-128, 128, (20000, 8))
    err = np.abs(envelope_fixed(raw, DESIGN) - envelope_float(raw, DESIGN)).max()
    assert err < 1e-4


def test_q15_coefficients_would_not_do():
    """Why Q31: at 1 Hz / 200 Hz, b0 is about 8 in Q15 (1 % off) and the poles move."""
    b, a = DESIGN.ba()
    b0_q15 = np.round(b[0] * 2**15) / 2**15
    assert abs(b0_q15 / b[0] - 1) > 0.01
    poles = np.sort_complex(np.roots(a))
    poles_q15 = np.sort_complex(np.roots(np.round(a * 2**15) / 2**15))
    fb, fa = DESIGN.q31().as_float()
    assert abs(fb[0] / b[0] - 1) < 1e-5
    assert np.abs(np.sort_complex(np.roots(fa)) - poles).max() < 1e-7
    assert np.abs(poles_q15 - poles).max() > 1e-4


def test_dc_gain_and_step_response():
    env = envelope_fixed(np.full((3000, 1), 100), DESIGN)
    assert abs(env[-1, 0] - 100) < 0.01
    assert env[:, 0].max() < 100 * 1.05  # 2nd-order Butterworth overshoot is ~4.3 %
    assert env[0, 0] < 1  # causal: it starts from zero


def test_envelope_respects_segments():
    raw = np.random.default_rng(4).integers(-128, 128, (2000, 8))
    segments = np.repeat([0, 1], 1000)
    joined = envelope_q31(raw, DESIGN, segments)
    assert np.array_equal(joined[:1000], envelope_q31(raw[:1000], DESIGN))
    assert np.array_equal(joined[1000:], envelope_q31(raw[1000:], DESIGN))
    assert not np.array_equal(joined[1000:], envelope_q31(raw, DESIGN)[1000:])


def test_envelope_bounds_hold_for_worst_case_inputs():
    lo, hi = envelope_bounds(DESIGN)
    assert lo < 0 < 128 < hi < 140
    # the worst input for the maximum follows the sign of the impulse response
    b, a = DESIGN.ba()
    h = signal.lfilter(b, a, np.r_[1.0, np.zeros(4000)])
    worst_high = np.where(h[::-1] > 0, 128, 0)
    worst_low = np.where(h[::-1] < 0, 128, 0)
    env_high = envelope_fixed(worst_high[:, None], DESIGN)[-1, 0]
    env_low = envelope_fixed(worst_low[:, None], DESIGN)[-1, 0]
    assert hi - 1e-3 <= env_high + 1e-3 and env_high <= hi + 1e-3
    assert abs(env_low - lo) < 1e-3
    assert hi * 2**INPUT_SHIFT < 2**31


@pytest.mark.parametrize("kwargs", [dict(cutoff_hz=0.0), dict(cutoff_hz=150.0), dict(order=4)])
def test_impossible_designs_are_rejected(kwargs):
    with pytest.raises(ParameterError):
        LowpassDesign(sample_rate=200.0, **kwargs)
