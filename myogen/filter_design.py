"""The envelope filter's float design and impulse response, without importing scipy.

Importing ``scipy.signal`` takes longer than a one-session ``train`` spends on
everything else, yet all ``train``, ``predict`` and ``verify`` need from it are
a 2nd-order Butterworth low-pass and its impulse response (for the envelope
bounds). Both are written out here with the same floating-point operations,
in the same order, as scipy's ``signal.butter(2, fc, fs=fs)`` (buttap →
lp2lp_zpk → bilinear_zpk → zpk2tf) and ``signal.lfilter`` (transposed
direct form II), so they give the same float64 values bit for bit;
host_tests/test_filter_design.py holds them to scipy over many designs. scipy
stays for the float envelope (:func:`myogen.envelope.envelope_float`) and the
ridge-regression baselines.
"""

from __future__ import annotations

import numpy as np

ORDER = 2


def butter_lowpass(cutoff_hz: float, sample_rate: float) -> tuple[np.ndarray, np.ndarray]:
    """``scipy.signal.butter(2, cutoff_hz, btype="low", fs=sample_rate)``: ``(b, a)``, float64.

    The caller validates ``0 < cutoff_hz < sample_rate / 2``.
    """
    n = ORDER
    wn = np.asarray(cutoff_hz, dtype=np.float64) / (float(sample_rate) / 2)
    # buttap: analogue prototype poles on the unit circle, no zeros, gain 1
    m = np.arange(-n + 1, n, 2, dtype=np.float64)
    p = -np.exp(1j * np.pi * m / (2 * n))
    z = np.asarray([], dtype=np.float64)
    k = 1.0
    # pre-warp for the bilinear transform at fs = 2 (normalised frequency)
    fs = 2.0
    warped = 2 * fs * np.tan(np.pi * wn / fs)
    # lp2lp_zpk
    wo = float(warped)
    degree = p.shape[0] - z.shape[0]
    z, p, k = wo * z, wo * p, k * wo**degree
    # bilinear_zpk
    fs2 = 2.0 * fs
    z_z = np.concatenate(((fs2 + z) / (fs2 - z), -np.ones(degree)))
    p_z = (fs2 + p) / (fs2 - p)
    k_z = k * np.real(np.prod(fs2 - z) / np.prod(fs2 - p))
    # zpk2tf
    b = np.multiply(np.atleast_1d(np.asarray(k_z, dtype=np.float64)), _poly(z_z))
    a = _poly(p_z)
    return b, a


def _poly(roots: np.ndarray) -> np.ndarray:
    """``numpy.poly`` for a 1-D sequence of roots (real result for conjugate pairs)."""
    a = np.ones((1,), dtype=roots.dtype)
    one = np.ones_like(roots[0])
    for root in roots:
        a = np.convolve(a, np.stack((one, -root)), mode="full")
    if np.iscomplexobj(a):
        r = np.asarray(roots, dtype=np.complex128)
        if np.all(np.sort(np.imag(r)) == np.sort(np.imag(np.conj(r)))):
            a = np.real(a).copy()
    return a


def impulse_response(b, a, length: int) -> np.ndarray:
    """``scipy.signal.lfilter(b, a, unit impulse of length)`` for one biquad section.

    scipy's loop (transposed direct form II, coefficients divided by a[0]
    first), one float64 operation at a time: y = z0 + b0 x;
    z0 = z1 + x b1 - y a1; z1 = x b2 - y a2.
    """
    a0 = float(a[0])
    b0, b1, b2 = (float(v) / a0 for v in b)
    _, a1, a2 = (float(v) / a0 for v in a)
    h = [0.0] * length
    z0 = z1 = 0.0
    x = 1.0
    for i in range(length):
        y = z0 + b0 * x
        z0 = z1 + x * b1 - y * a1
        z1 = x * b2 - y * a2
        h[i] = y
        x = 0.0
    return np.asarray(h, dtype=np.float64)
