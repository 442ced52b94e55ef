"""Synthetic float models and streams for the equivalence tests."""

from __future__ import annotations

import numpy as np

from myogen.envelope import LowpassDesign
from myogen.model import Model
from myogen.proportional import RestGate

GESTURES = ("rest", "flexion", "extension", "pronation", "supination", "fist")


def make_model(
    seed: int = 0,
    n_prototypes: int = 7,
    metric: str = "euclidean",
    normalization: str = "none",
    gain: float = 2.5,
    rest_magnitude: float = 3.0,
    extremes: bool = False,
    ties: bool = False,
    gestures: tuple[str, ...] = GESTURES,
    channels: int = 8,
    extreme_value: float | None = None,
) -> Model:
    """A model with random prototypes in the feature range of ``normalization``.

    ``extremes`` puts prototypes far beyond every feature (``extreme_value``,
    default 10x the feature range): the quantiser must widen [VMIN, VMAX] for
    them, never clip.
    """
    rng = np.random.default_rng(seed)
    g = len(gestures)
    hi = {"none": 60.0, "l1": 3.0, "l2": 1.0, "max": 1.0}[normalization]
    protos = rng.uniform(0, hi, (n_prototypes, channels))
    if extremes:
        far = extreme_value if extreme_value is not None else {"none": 1500.0, "l1": 80.0}.get(normalization, 10.0)
        protos[0] = far
        protos[-1] = -far
        protos[n_prototypes // 2, ::2] = -far
    labels = np.arange(n_prototypes) % g
    if ties and n_prototypes >= 2:
        protos[1] = protos[0]  # identical prototypes, different labels: index 0 must win
        labels[1] = (labels[0] + 1) % g
    gate = RestGate(
        gain=gain,
        offset_divisor=5.0,
        rest_index=0 if "rest" in gestures else None,
        rest_magnitude=rest_magnitude,
        gesture_magnitude=tuple(rng.uniform(rest_magnitude * 2, 40, g)),
    )
    return Model(
        gestures=gestures,
        channels=channels,
        design=LowpassDesign(200.0),
        normalization=normalization,
        metric=metric,
        prototypes=protos,
        prototype_labels=labels,
        gate=gate,
    )


def make_stream(seed: int = 0, n: int = 5000, channels: int = 8) -> np.ndarray:
    """int8 frames: random walks, silence, full-scale runs of -128 and 127."""
    rng = np.random.default_rng(seed)
    parts = []
    while sum(len(p) for p in parts) < n:
        kind = rng.integers(0, 5)
        length = int(rng.integers(50, 600))
        if kind == 0:
            parts.append(rng.integers(-128, 128, (length, channels)))
        elif kind == 1:
            parts.append(np.zeros((length, channels), dtype=np.int64))
        elif kind == 2:
            parts.append(np.full((length, channels), -128))
        elif kind == 3:
            parts.append(np.full((length, channels), 127))
        else:
            amp = rng.uniform(0, 128, channels)
            parts.append(np.clip(np.rint(rng.normal(0, 1, (length, channels)) * amp), -128, 127))
    return np.concatenate(parts)[:n].astype(np.int8)


def native_equals_reference(tmp_path, fixed, frames: np.ndarray) -> np.ndarray:
    """Generate ``fixed``'s C, build it natively and assert it equals the reference on ``frames``, bit for bit."""
    from myogen.codegen import write_generated
    from myogen.native import load_native
    from myogen.reference import predict_stream

    gen = write_generated(fixed, tmp_path / f"gen-{fixed.fingerprint()[:12]}")
    ref = predict_stream(fixed, frames)
    nat = load_native(gen).run(frames)
    bad = np.flatnonzero(ref != nat)
    assert bad.size == 0, f"first mismatch at frame {bad[0]}: reference {ref[bad[0]]} native {nat[bad[0]]}"
    return ref
