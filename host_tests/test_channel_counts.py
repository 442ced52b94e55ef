"""The fixed-point model for 1 to 16 channels: no hidden "divide by 8".

For every channel count the quantiser derives the magnitude (``S >> log2 D``
or C's ``S / D``) and the gate threshold on the envelope sum S; here the
fixed-point rest decision is compared with the float pipeline's (on float
envelopes that are exactly the Q31 ones) and the generated C with the
reference on the host and, for a few counts, on QEMU.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from myogen.codegen import render, write_generated
from myogen.envelope import INPUT_SHIFT
from myogen.firmware import BUILD_TOOLS, QEMU_TOOLS, build_firmware, missing_tools
from myogen.native import load_native
from myogen.proportional import RestGate, magnitude
from myogen.qemu import run_qemu
from myogen.quantize import quantize
from myogen.reference import NO_PROTOTYPE, ReferencePredictor, predict_stream

from synthetic import make_model, make_stream

CHANNELS = (1, 2, 3, 4, 5, 8, 16)
RAW = float(1 << INPUT_SHIFT)


def _model(channels: int, rest_magnitude: float = 3.0, normalization: str = "none", **kw):
    return make_model(seed=channels, channels=channels, rest_magnitude=rest_magnitude,
                      normalization=normalization, **kw)


@pytest.mark.parametrize("channels", CHANNELS)
def test_fixed_rest_decision_equals_the_float_gate(channels):
    env = ReferencePredictor(quantize(_model(channels))).envelope(make_stream(seed=channels, n=6000,
                                                                              channels=channels))
    # a threshold (gain x rest magnitude 3) that splits this stream's frames
    model = _model(channels, gain=float(np.median(magnitude(env / RAW))) / 3.0)
    ref = ReferencePredictor(quantize(model))
    fixed_rest = ref.decide(env)["prototype"] == NO_PROTOTYPE
    float_rest = model.gate.is_rest(magnitude(env / RAW))
    assert np.array_equal(fixed_rest, float_rest)
    assert 0.05 < fixed_rest.mean() < 0.95  # both decisions occur


@pytest.mark.parametrize("channels", CHANNELS)
def test_magnitude_is_the_mean_envelope(channels):
    fixed = quantize(_model(channels))
    ref = ReferencePredictor(fixed)
    env = ref.envelope(make_stream(seed=3, n=3000, channels=channels))
    mag = ref.decide(env)["magnitude"].astype(np.int64)
    total = env.sum(axis=1)
    assert np.array_equal(mag, np.trunc(total / channels).astype(np.int64) if fixed.magnitude_shift is None
                          else total // channels)
    assert np.all(np.abs(mag - total / channels) < 1)
    assert (fixed.magnitude_shift is None) == (channels & (channels - 1) != 0)


@pytest.mark.parametrize("channels", (3, 5, 7))
def test_gate_edge_follows_the_float_mean_where_it_rounds(channels):
    """Thresholds that are float means of sums near the edge: S < GATE_SUM is exactly fl(S/D) < t."""
    rng = np.random.default_rng(channels)
    for total in rng.integers(1, 300 * 2**INPUT_SHIFT, 200).tolist():
        for t in (total / RAW / channels, math.nextafter(total / RAW / channels, math.inf)):
            gate = RestGate(gain=1.0, offset_divisor=5.0, rest_index=0, rest_magnitude=t,
                            gesture_magnitude=(1.0,) * 6)
            base = _model(channels)
            model = type(base)(**{**base.__dict__, "gate": gate})
            fixed = quantize(model)
            for s in range(fixed.gate_sum - 2, fixed.gate_sum + 2):
                assert (s < fixed.gate_sum) == bool(gate.is_rest(np.array([(s / RAW) / channels]))[0]), (s, t)


@pytest.mark.parametrize("normalization", ("none", "l1", "l2", "max"))
@pytest.mark.parametrize("channels", CHANNELS)
def test_generated_c_is_bit_exact_for_every_channel_count(tmp_path, channels, normalization):
    fixed = quantize(_model(channels, normalization=normalization, n_prototypes=9))
    frames = make_stream(seed=channels + 40, n=8000, channels=channels)
    ref = predict_stream(fixed, frames)
    nat = load_native(write_generated(fixed, tmp_path / "gen")).run(frames)
    bad = np.flatnonzero(ref != nat)
    assert bad.size == 0, f"first mismatch at frame {bad[0]}: reference {ref[bad[0]]} native {nat[bad[0]]}"
    assert (ref["prototype"] == NO_PROTOTYPE).any() and len(np.unique(ref["gesture"])) >= 2


def test_header_states_how_the_magnitude_is_formed():
    assert "S >> 2" in render(quantize(_model(4)))["myogen_model.h"]
    assert "S / 3 (C division)" in render(quantize(_model(3)))["myogen_model.h"]
    c = render(quantize(_model(3)))["myogen.c"]
    assert "(int32_t)(sum / 3)" in c and "sum >> 3" not in c
    # the scaled-sum DSP path exists only where 2^(32-k) is an int32 multiplier
    assert [quantize(_model(d)).scaled_sum_gate for d in CHANNELS] == [False, False, False, True, False, True, True]


_missing = missing_tools(BUILD_TOOLS + QEMU_TOOLS)


@pytest.mark.skipif(bool(_missing), reason="missing on PATH: " + ", ".join(_missing))
@pytest.mark.parametrize("channels", (1, 2, 3))
def test_qemu_image_is_bit_exact_for_other_channel_counts(tmp_path, channels):
    """The Cortex-M4 paths for the counts test_qemu_variants.py leaves out (it runs 4, 5, 8, 12, 16):
    the plain sum (1, 2: no int32 multiplier 2^(32 - k)), C division (3), the asm filter."""
    fixed = quantize(_model(channels, n_prototypes=9))
    gen = write_generated(fixed, tmp_path / "gen")
    elf = build_firmware(gen, tmp_path / "fw", "qemu", build_dir=tmp_path / "build")["elf"]
    frames = make_stream(seed=channels, n=20000, channels=channels)
    assert run_qemu(elf, frames).tobytes() == predict_stream(fixed, frames).tobytes()


@pytest.mark.parametrize("channels", (3, 16))
def test_fixed_model_json_round_trips_the_channel_decisions(channels):
    import json

    from myogen.quantize import FixedModel

    fixed = quantize(_model(channels))
    again = FixedModel.from_dict(json.loads(fixed.to_json()))
    assert again == fixed and again.magnitude_shift == (None if channels == 3 else 4)
