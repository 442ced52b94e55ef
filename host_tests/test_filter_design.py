"""myogen.filter_design gives scipy's Butterworth design and impulse response bit for bit,
so ``train``, ``predict`` and ``verify`` run without importing scipy."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from myogen.biquad_q31 import BiquadQ31
from myogen.envelope import MAX_RATE_PER_CUTOFF, LowpassDesign
from myogen.filter_design import butter_lowpass, impulse_response

signal = pytest.importorskip("scipy.signal")

RATES = [50.0, 100.0, 200.0, 250.0, 500.0, 1000.0, 1024.0, 2000.0, 10_000.0]


def _same(x, y):
    return x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y)


@settings(max_examples=300, deadline=None)
@given(rate=st.one_of(st.sampled_from(RATES), st.floats(1.0, 20_000.0)),
       fraction=st.floats(1.0 / MAX_RATE_PER_CUTOFF, 0.4999))
def test_butterworth_design_is_scipys_bit_for_bit(rate, fraction):
    cutoff = rate * fraction
    b, a = butter_lowpass(cutoff, rate)
    sb, sa = signal.butter(2, cutoff, btype="low", fs=rate)
    assert _same(b, sb) and _same(a, sa), (rate, cutoff, b - sb, a - sa)


@pytest.mark.parametrize("rate,cutoff", [(200.0, 1.0), (200.0, 99.9), (10_000.0, 1.0), (1000.0, 5.0), (50.0, 2.0)])
def test_design_edges(rate, cutoff):
    b, a = butter_lowpass(cutoff, rate)
    sb, sa = signal.butter(2, cutoff, btype="low", fs=rate)
    assert _same(b, sb) and _same(a, sa)
    assert LowpassDesign(sample_rate=rate, cutoff_hz=cutoff).q31() == BiquadQ31.from_float(sb, sa)


@settings(max_examples=60, deadline=None)
@given(rate=st.sampled_from(RATES), fraction=st.floats(1.0 / 2000, 0.4999), quantised=st.booleans())
def test_impulse_response_is_lfilters_bit_for_bit(rate, fraction, quantised):
    b, a = signal.butter(2, rate * fraction, btype="low", fs=rate)
    if quantised:  # the quantiser and the model checks bound the Q31 section's float response
        b, a = BiquadQ31.from_float(b, a).as_float()
    length = min(int(40 / fraction), 20_000)
    impulse = np.zeros(length)
    impulse[0] = 1.0
    assert _same(impulse_response(b, a, length), signal.lfilter(b, a, impulse))


def test_non_normalised_denominator_and_zero_length():
    b, a = [0.5, 0.25, 0.125], [2.0, -0.5, 0.25]
    impulse = np.zeros(50)
    impulse[0] = 1.0
    assert _same(impulse_response(b, a, 50), signal.lfilter(b, a, impulse))
    assert impulse_response(b, a, 0).shape == (0,)


def test_train_and_predict_do_not_import_scipy(tmp_path):
    script = textwrap.dedent(f"""
        import sys
        from myogen.cli import main
        from myogen.importers import demo_path
        for args in (["train", "--out", r"{tmp_path / 'm'}", "--no-cv", "--no-firmware", "-q"],
                     ["predict", r"{tmp_path / 'm'}", str(demo_path()), "--csv", r"{tmp_path / 'p.csv'}", "-q"]):
            try:
                main(args, standalone_mode=False)
            except SystemExit as exc:
                assert not exc.code, exc.code
        print(sorted(m for m in sys.modules if m.split(".")[0] == "scipy"))
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    assert (tmp_path / "p.csv").is_file()
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout
