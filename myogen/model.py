"""The trained (float) model and its ``model.json`` form.

A :class:`Model` holds everything needed to predict and to generate code:
gestures, prototypes, the rest gate and per-gesture magnitudes, the
normalisation, the filter design, every training parameter and where the
data came from. ``model.json`` is written with sorted keys and no time
stamps, so the same data and seed give a byte-identical file.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import __version__
from .envelope import LowpassDesign
from .errors import DataError
from .gestures import check_names
from .normalization import CLAMP_RANGE, normalize
from .proportional import RestGate, magnitude

FORMAT_VERSION = 1
METRICS = ("euclidean", "manhattan", "chebyshev")


@dataclass(frozen=True)
class Model:
    gestures: tuple[str, ...]
    channels: int
    design: LowpassDesign
    normalization: str
    metric: str
    prototypes: np.ndarray  # (M, channels) float64, in normalised feature units
    prototype_labels: np.ndarray  # (M,) gesture indices
    gate: RestGate
    parameters: dict = field(default_factory=dict)
    provenance: dict = field(default_factory=dict)
    evaluation: dict = field(default_factory=dict)
    version: str = __version__

    # -- prediction (float) ----------------------------------------------
    @property
    def clamp(self) -> tuple[float, float] | None:
        return CLAMP_RANGE.get(self.normalization)

    def features(self, envelope: np.ndarray) -> np.ndarray:
        return normalize(envelope, self.normalization)

    def predict_envelope(self, envelope: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Gesture index and scale (0..1) per frame of an envelope (raw units)."""
        envelope = np.asarray(envelope, dtype=np.float64)
        mag = magnitude(envelope)
        x = self.features(envelope)
        nearest = nearest_prototype(x, self.prototypes, self.metric)
        gesture = self.prototype_labels[nearest]
        rest = self.gate.is_rest(mag)
        if self.gate.rest_index is not None:
            gesture = np.where(rest, self.gate.rest_index, gesture)
        scale = self.gate.scale(mag, gesture)
        return gesture.astype(np.int64), scale

    # -- serialisation ---------------------------------------------------
    def to_dict(self) -> dict:
        return {
            "format": "myogen-model",
            "format_version": FORMAT_VERSION,
            "myogen_version": self.version,
            "gestures": list(self.gestures),
            "channels": self.channels,
            "filter": self.design.to_dict(),
            "normalization": self.normalization,
            "clamp": list(self.clamp) if self.clamp else None,
            "metric": self.metric,
            "prototypes": [[float(v) for v in row] for row in self.prototypes],
            "prototype_labels": [int(v) for v in self.prototype_labels],
            "gate": self.gate.to_dict(),
            "parameters": self.parameters,
            "provenance": self.provenance,
            "evaluation": self.evaluation,
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1, sort_keys=True) + "\n"

    def content_hash(self) -> str:
        """sha256 of what determines the firmware (not the evaluation notes)."""
        d = self.to_dict()
        d.pop("evaluation", None)
        blob = json.dumps(d, sort_keys=True, separators=(",", ":")).encode()
        return hashlib.sha256(blob).hexdigest()

    @classmethod
    def from_dict(cls, d: dict, where: str = "model") -> "Model":
        try:
            if d.get("format") != "myogen-model":
                raise DataError(f"{where}: not a myogen model file")
            if int(d["format_version"]) > FORMAT_VERSION:
                raise DataError(f"{where}: model format {d['format_version']} is newer than this myogen understands")
            filt = d["filter"]
            design = LowpassDesign(
                sample_rate=float(filt["sample_rate"]),
                cutoff_hz=float(filt["cutoff_hz"]),
                order=int(filt["order"]),
            )
            prototypes = np.asarray(d["prototypes"], dtype=np.float64)
            labels = np.asarray(d["prototype_labels"], dtype=np.int64)
            gestures = check_names(d["gestures"], where)
            channels = int(d["channels"])
            if prototypes.ndim != 2 or prototypes.shape[1] != channels or len(labels) != len(prototypes):
                raise DataError(f"{where}: prototype table does not match {channels} channels")
            if len(prototypes) == 0 or labels.min() < 0 or labels.max() >= len(gestures):
                raise DataError(f"{where}: prototype labels do not index the gesture list")
            if not np.all(np.isfinite(prototypes)):
                raise DataError(f"{where}: prototypes contain NaN or infinite values")
            if d["metric"] not in METRICS:
                raise DataError(f"{where}: unknown metric {d['metric']!r}")
            return cls(
                gestures=gestures,
                channels=channels,
                design=design,
                normalization=str(d["normalization"]),
                metric=str(d["metric"]),
                prototypes=prototypes,
                prototype_labels=labels,
                gate=RestGate.from_dict(d["gate"]),
                parameters=dict(d.get("parameters", {})),
                provenance=dict(d.get("provenance", {})),
                evaluation=dict(d.get("evaluation", {})),
                version=str(d.get("myogen_version", "")),
            )
        except DataError:
            raise
        except (KeyError, TypeError, ValueError) as exc:
            raise DataError(f"{where}: malformed model file ({type(exc).__name__}: {exc})") from None


def load_model(path: str | Path) -> Model:
    """Read ``model.json`` (or a directory holding one)."""
    path = Path(path)
    if path.is_dir():
        path = path / "model.json"
    if not path.is_file():
        raise DataError(f"{path}: no model file (run `myogen train` first)")
    try:
        d = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"{path}: cannot read model ({exc})") from None
    return Model.from_dict(d, where=str(path))


def nearest_prototype(x: np.ndarray, prototypes: np.ndarray, metric: str) -> np.ndarray:
    """Index of the nearest prototype per row (lowest index wins ties)."""
    out = np.empty(len(x), dtype=np.int64)
    chunk = max(1, (1 << 23) // max(1, prototypes.size))
    for start in range(0, len(x), chunk):
        diff = x[start : start + chunk, None, :] - prototypes[None, :, :]
        if metric == "euclidean":
            d = (diff * diff).sum(axis=2)
        elif metric == "manhattan":
            d = np.abs(diff).sum(axis=2)
        elif metric == "chebyshev":
            d = np.abs(diff).max(axis=2)
        else:
            raise DataError(f"unknown metric {metric!r}")
        out[start : start + chunk] = d.argmin(axis=1)
    return out
