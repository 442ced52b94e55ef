"""Every shared recording through a model trained on it: generated C == reference.

Each session of ../shared/datasets (or $MYOGEN_SHARED_DATASETS) trains its
own model (myogen's defaults); the session's whole stream, in file order,
then runs through the Python reference and the native build of the
generated C, and for the bundled demo and one real session also through the
QEMU image. Skips only when the shared datasets are absent.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from myogen.codegen import write_generated
from myogen.firmware import BUILD_TOOLS, QEMU_TOOLS, build_firmware, missing_tools
from myogen.importers import demo_path, load
from myogen.native import load_native
from myogen.pipeline import TrainingConfig, extract_features, fit_model
from myogen.qemu import run_qemu
from myogen.quantize import quantize
from myogen.reference import predict_stream

from conftest import shared_datasets_or_none

SHARED = shared_datasets_or_none()


def _sessions() -> list[Path]:
    if SHARED is None:
        return []
    myo = sorted((SHARED / "myo-readings-subset" / "_readings_right_hand").glob("*-*"))
    cote = sorted((SHARED / "cote-allard-myoarmband" / "EvaluationDataset").glob("*/*"))
    cote += sorted((SHARED / "cote-allard-myoarmband" / "PreTrainingDataset").glob("*/training0"))
    libemg = sorted((SHARED / "libemg-one-subject").glob("trial_*"))
    return myo + cote + libemg


def _trained(path: Path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # 19999-2 has a malformed line, reported elsewhere
        rec = load(path)
    model = fit_model(extract_features(rec, TrainingConfig()), TrainingConfig())
    return rec, quantize(model)


needs_shared = pytest.mark.skipif(
    SHARED is None, reason="shared Myo datasets not found (../shared/datasets or $MYOGEN_SHARED_DATASETS)"
)


@needs_shared
def test_all_shared_sessions_are_found():
    """12 myo-readings sessions, 18 x 3 + 22 Côté-Allard sessions, 6 LibEMG trials."""
    assert len(_sessions()) == 12 + 18 * 3 + 22 + 6


@needs_shared
@pytest.mark.parametrize("session", _sessions(), ids=lambda p: f"{p.parent.name}/{p.name}")
def test_session_stream_is_bit_exact(tmp_path, session):
    rec, fixed = _trained(session)
    frames = rec.emg.astype(np.int8)
    reference = predict_stream(fixed, frames)
    native = load_native(write_generated(fixed, tmp_path / "gen")).run(frames)
    bad = np.flatnonzero(native != reference)
    assert bad.size == 0, f"{session}: first mismatch at frame {bad[0]}: {reference[bad[0]]} vs {native[bad[0]]}"
    assert len(np.unique(reference["gesture"])) >= 3  # a real model on real data: not a constant output


_missing = missing_tools(BUILD_TOOLS + QEMU_TOOLS)


def _stream_path(which: str) -> Path:
    """"demo" (bundled) or "myo-readings <session>" (skips when the shared data is absent)."""
    if which == "demo":
        return demo_path()
    if SHARED is None:
        pytest.skip("shared Myo datasets not found (../shared/datasets or $MYOGEN_SHARED_DATASETS)")
    return SHARED / "myo-readings-subset" / "_readings_right_hand" / which.split()[-1]


@pytest.mark.skipif(bool(_missing), reason="missing on PATH: " + ", ".join(_missing))
@pytest.mark.parametrize("which", ["demo", "myo-readings 21547-2"])
def test_qemu_image_on_a_real_stream_is_byte_identical(tmp_path, which):
    rec, fixed = _trained(_stream_path(which))
    frames = rec.emg.astype(np.int8)
    gen = write_generated(fixed, tmp_path / "gen")
    elf = build_firmware(gen, tmp_path / "fw", "qemu")["elf"]
    got = run_qemu(elf, frames)
    assert got.tobytes() == predict_stream(fixed, frames).tobytes()


@pytest.mark.parametrize("which", ["demo", "myo-readings 19999-2"])
def test_sanitized_host_build_on_a_real_stream(tmp_path, which):
    """-fsanitize=address,undefined on a recorded stream: clean, and the same integers."""
    import shutil

    from myogen.native import build_host_runner, run_host_runner

    if shutil.which("cc") is None:
        pytest.skip("no host C compiler (cc) on PATH")
    rec, fixed = _trained(_stream_path(which))
    frames = rec.emg.astype(np.int8)
    runner = build_host_runner(write_generated(fixed, tmp_path / "gen"), tmp_path / "host", sanitize=True)
    assert run_host_runner(runner, frames).tobytes() == predict_stream(fixed, frames).tobytes()
