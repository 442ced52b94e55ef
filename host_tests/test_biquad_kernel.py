"""The C filter kernel (myogen/_kernels/biquad.c) gives the Python loop's integers, bit for bit.

The Python loop (``filter_q31_python``) is the readable reference, itself
tested against CMSIS-DSP in test_envelope.py. Here the kernel is held to it on
hypothesis-generated streams (runs of -128 and 127, long streams), with the
state carried across calls, for every sign pattern of the five coefficients,
for the demo's real coefficients and for extreme ones, and outside the valid
domain too, where numpy's int64 wraps and so must the kernel.
"""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
import textwrap
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from myogen import biquad_q31, kernels
from myogen.biquad_q31 import BiquadQ31, filter_q31, filter_q31_python
from myogen.envelope import LowpassDesign, envelope_q31, rectify_q31
from myogen.resources import package_file

pytestmark = pytest.mark.skipif(not kernels.available(), reason="no working C compiler for the kernels")

DEMO = LowpassDesign(sample_rate=200.0).q31()  # the demo recording's filter
Q31_MIN, Q31_MAX = -(1 << 31), (1 << 31) - 1


def _same(x, section, state=None):
    """Run both implementations; assert equal outputs and states; return the output."""
    y_c, s_c = filter_q31(x, section, state, backend="c")
    y_py, s_py = filter_q31_python(x, section, state)
    assert y_c.dtype == y_py.dtype == np.int32
    assert y_c.shape == y_py.shape
    assert np.array_equal(y_c, y_py)
    for a, b in zip(s_c, s_py):
        assert np.array_equal(np.asarray(a), np.asarray(b))
    return y_c


# int8 streams built from runs: the extremes -128 and 127 (and 0) in long runs, random samples between
runs = st.lists(
    st.tuples(st.sampled_from([-128, 127, 0, -127, 1, None]), st.integers(1, 400)), min_size=1, max_size=12
)


def _stream(spec, channels, seed):
    rng = np.random.default_rng(seed)
    parts = [np.full((n, channels), v) if v is not None else rng.integers(-128, 128, (n, channels))
             for v, n in spec]
    return np.concatenate(parts)


@settings(max_examples=40, deadline=None)
@given(spec=runs, channels=st.integers(1, 8), seed=st.integers(0, 2**32 - 1))
def test_runs_of_extremes_match(spec, channels, seed):
    _same(rectify_q31(_stream(spec, channels, seed)), DEMO)


@settings(max_examples=25, deadline=None)
@given(spec=runs, seed=st.integers(0, 2**32 - 1), cuts=st.lists(st.integers(0, 5000), max_size=5))
def test_state_carried_across_calls(spec, seed, cuts):
    x = rectify_q31(_stream(spec, 8, seed))
    whole = _same(x, DEMO)
    bounds = sorted({0, len(x), *(c % (len(x) + 1) for c in cuts)})
    state, pieces = None, []
    for i, (start, stop) in enumerate(zip(bounds, bounds[1:])):
        # alternate the implementations: each continues from the other's state
        if i % 2:
            y, state = filter_q31_python(x[start:stop], DEMO, state)
        else:
            y, state = filter_q31(x[start:stop], DEMO, state, backend="c")
        pieces.append(y)
    assert np.array_equal(np.concatenate(pieces), whole)


def test_long_stream_matches():
    x = rectify_q31(np.random.default_rng(11).integers(-128, 128, (120_000, 8)))
    x[50_000:60_000] = 128 << 23  # a long full-scale run
    _same(x, DEMO)


@pytest.mark.parametrize("signs", list(itertools.product((1, -1), repeat=5)))
def test_every_coefficient_sign_pattern(signs):
    rng = np.random.default_rng(abs(hash(signs)) % 2**32)
    mags = [int(m) for m in rng.integers(1, 1 << 31, 5)]
    section = BiquadQ31(*(s * m for s, m in zip(signs, mags)))
    # most of these sections are unstable: their outputs wrap, and must wrap identically
    x = rng.integers(Q31_MIN, Q31_MAX + 1, (300, 3))
    _same(x, section)
    _same(rectify_q31(rng.integers(-128, 128, (300, 3))), section)


@pytest.mark.parametrize("coeffs", [
    (Q31_MAX,) * 5,
    (Q31_MIN,) * 5,
    (Q31_MAX, Q31_MIN, Q31_MAX, Q31_MIN, Q31_MAX),
    (1, 0, 0, 0, 0),
    (0, 0, 0, 0, 0),
    (1, 2, 1, Q31_MAX, -(1 << 30)),  # poles on and near |z| = 1 with postShift 1
])
def test_extreme_coefficients_and_inputs(coeffs):
    section = BiquadQ31(*coeffs)
    rng = np.random.default_rng(5)
    edges = np.array([Q31_MIN, Q31_MAX, 0, -1, 1])
    x = np.concatenate([np.repeat(edges, 40)[:, None].repeat(4, axis=1), rng.integers(Q31_MIN, Q31_MAX + 1, (400, 4))])
    _same(x, section)


@pytest.mark.parametrize("rate,cutoff", [(200.0, 1.0), (200.0, 99.0), (10_000.0, 1.0), (1000.0, 5.0), (50.0, 2.0)])
def test_valid_designs_match(rate, cutoff):
    section = LowpassDesign(sample_rate=rate, cutoff_hz=cutoff).q31()
    raw = np.where(np.random.default_rng(2).random((6000, 8)) < 0.5, -128, 127)
    _same(rectify_q31(raw), section)


@pytest.mark.parametrize("post_shift", [0, 1, 2, 30])
def test_post_shifts_the_kernel_takes(post_shift):
    section = BiquadQ31(*DEMO.coefficients, post_shift=post_shift)
    _same(rectify_q31(np.random.default_rng(post_shift).integers(-128, 128, (500, 2))), section)


@pytest.mark.parametrize("shape", [(0,), (0, 8), (1,), (700,), (700, 1), (300, 2, 8)])
def test_any_trailing_shape(shape):
    x = rectify_q31(np.random.default_rng(1).integers(-128, 128, shape))
    _same(x, DEMO)


def test_state_in_is_not_modified():
    x = rectify_q31(np.random.default_rng(3).integers(-128, 128, (100, 8)))
    _, state = filter_q31(x, DEMO, backend="c")
    kept = [s.copy() for s in state]
    filter_q31(x, DEMO, state, backend="c")
    assert all(np.array_equal(a, b) for a, b in zip(state, kept))


def test_segmented_envelope_same_with_either_backend():
    rng = np.random.default_rng(8)
    raw = rng.integers(-128, 128, (5000, 8))
    segments = np.repeat([0, 1, 2, 3], [100, 3000, 1, 1899])
    design = LowpassDesign(sample_rate=200.0)
    assert np.array_equal(envelope_q31(raw, design, segments, backend="c"),
                          envelope_q31(raw, design, segments, backend="python"))


def test_unknown_backend_is_refused():
    with pytest.raises(ValueError, match="backend"):
        filter_q31(np.zeros(3, dtype=np.int64), DEMO, backend="fortran")


def test_no_compiler_falls_back_to_the_loop_with_one_warning(monkeypatch):
    def broken():
        raise kernels.KernelBuildError("no compiler (test)")

    monkeypatch.setattr(kernels, "load", broken)
    monkeypatch.setattr(biquad_q31, "_warned_fallback", False)
    x = rectify_q31(np.random.default_rng(4).integers(-128, 128, (200, 8)))
    with pytest.warns(RuntimeWarning, match="Python filter loop"):
        y, _ = filter_q31(x, DEMO)
    assert np.array_equal(y, filter_q31_python(x, DEMO)[0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        filter_q31(x, DEMO)  # no second warning
    with pytest.raises(kernels.KernelBuildError):
        filter_q31(x, DEMO, backend="c")


def test_unwritable_cache_falls_back_to_the_loop(tmp_path):
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("a file where the cache should be")
    script = textwrap.dedent("""
        import warnings
        import numpy as np
        from myogen.biquad_q31 import filter_q31, filter_q31_python
        from myogen.envelope import LowpassDesign, rectify_q31
        x = rectify_q31(np.random.default_rng(0).integers(-128, 128, (300, 8)))
        section = LowpassDesign(sample_rate=200.0).q31()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            y, _ = filter_q31(x, section)
        assert np.array_equal(y, filter_q31_python(x, section)[0])
        print("|".join(str(w.message) for w in caught))
    """)
    env = {**os.environ, "MYOGEN_CACHE_DIR": str(blocker)}
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "kernel cache" in out.stdout and "Python filter loop" in out.stdout
    assert "MYOGEN_CACHE_DIR" in out.stdout


HARNESS = r"""
#include <inttypes.h>
#include <stdint.h>
#include <stdio.h>
void myogen_biquad_q31(const int64_t *x, int32_t *y, int64_t n, int64_t width,
                       const int64_t *coeffs, int64_t post_shift, int64_t *state);
int main(void)
{
    static const int64_t x[12] = {INT64_MIN, INT64_MAX, INT32_MIN, INT32_MAX, -1, 1,
                                  INT64_MIN, 0, INT64_MAX, -5, 7, INT64_MIN};
    static const int64_t cs[3][5] = {{INT64_MIN, INT64_MAX, INT64_MIN, INT64_MAX, INT64_MIN},
                                     {INT32_MIN, INT32_MIN, INT32_MIN, INT32_MIN, INT32_MIN},
                                     {INT32_MAX, -1, INT32_MAX, INT32_MIN, INT32_MAX}};
    for (int c = 0; c < 3; ++c) {
        for (int ps = 0; ps <= 30; ps += 10) {
            int64_t st[8] = {INT64_MIN, INT64_MAX, INT64_MAX, INT64_MIN, INT64_MIN, INT64_MIN, INT64_MAX, -1};
            int32_t y[12];
            myogen_biquad_q31(x, y, 6, 2, cs[c], ps, st);
            for (int i = 0; i < 12; ++i) printf("%" PRId32 " ", y[i]);
            for (int i = 0; i < 8; ++i) printf("%" PRId64 " ", st[i]);
            printf("\n");
        }
    }
    return 0;
}
"""


def test_kernel_has_no_undefined_behaviour_at_the_int64_extremes(tmp_path):
    """Every input, state and coefficient at the int64/int32 extremes: UBSan-clean under -Wconversion
    -Wpedantic -Werror, and the same wrapped integers as numpy's int64 loop."""
    import shutil

    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler (cc) for the sanitizer build")
    (tmp_path / "h.c").write_text(HARNESS)
    exe = tmp_path / "h"
    flags = ["-std=c99", "-O1", "-Wall", "-Wextra", "-Wconversion", "-Wpedantic", "-Werror",
             "-fsanitize=undefined", "-fno-sanitize-recover=all"]
    src = str(package_file("_kernels", "biquad.c"))
    build = subprocess.run([cc, *flags, str(tmp_path / "h.c"), src, "-o", str(exe)], capture_output=True, text=True)
    if build.returncode != 0 and "sanitize" in build.stderr:
        pytest.skip(f"{cc} has no UBSan runtime: {build.stderr.strip()[:200]}")
    assert build.returncode == 0, build.stderr
    run = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0 and run.stderr == "", run.stderr
    got = [list(map(int, line.split())) for line in run.stdout.splitlines()]
    i64min, i64max = -(1 << 63), (1 << 63) - 1
    x = np.array([i64min, i64max, Q31_MIN, Q31_MAX, -1, 1, i64min, 0, i64max, -5, 7, i64min],
                 dtype=np.int64).reshape(6, 2)
    coeff_sets = [(i64min, i64max, i64min, i64max, i64min), (Q31_MIN,) * 5,
                  (Q31_MAX, -1, Q31_MAX, Q31_MIN, Q31_MAX)]
    state = np.array([i64min, i64max, i64max, i64min, i64min, i64min, i64max, -1], dtype=np.int64).reshape(4, 2)
    want = []
    with np.errstate(all="ignore"):
        for coeffs in coeff_sets:
            for ps in (0, 10, 20, 30):
                y, st = filter_q31_python(x, BiquadQ31(*coeffs, post_shift=ps), tuple(state))
                want.append([int(v) for v in y.ravel()] + [int(v) for s in st for v in np.asarray(s).ravel()])
    assert got == want
