"""A non-editable install finds its templates, firmware, CMake files, kernels and demo."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

pytest.importorskip("hatchling", reason="the test extra hatchling (wheel builder) is not installed")


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-w", str(out), str(REPO)],
        capture_output=True, text=True,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    (found,) = out.glob("myogen-*.whl")
    return found


def test_wheel_ships_the_data(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for required in (
        "myogen/_data/templates/myogen.c.j2",
        "myogen/_data/templates/myogen_model.h.j2",
        "myogen/_data/firmware/boards/mk22/mk22.ld",
        "myogen/_data/firmware/core/record.h",
        "myogen/_data/cmake/CMakeLists.txt",
        "myogen/_kernels/dsm.c",
        "myogen/data/demo.npz",
        "myogen/data/LICENSE-demo.txt",
    ):
        assert required in names, required


def test_installed_wheel_generates_and_runs(wheel, tmp_path):
    target = tmp_path / "site"
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "--target", str(target), str(wheel)],
        capture_output=True, text=True,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    env = dict(os.environ, PYTHONPATH=str(target), MYOGEN_CACHE_DIR=str(tmp_path / "cache"))
    script = (
        "import myogen, myogen.resources as r, sys;"
        "print(myogen.__file__); print(r.data_dir('templates')); print(r.data_dir('firmware'))"
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert all(line.startswith(str(target)) for line in lines), lines
    model = tmp_path / "model"
    run = subprocess.run(
        [sys.executable, "-m", "myogen.cli", "train", "--out", str(model), "--no-firmware", "--no-cv", "-q"],
        capture_output=True, text=True, env=env, cwd=tmp_path,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    assert (model / "generated" / "myogen.c").is_file()
    verify = subprocess.run(
        [sys.executable, "-m", "myogen.cli", "verify", str(model), str(target / "myogen" / "data" / "demo.npz"),
         "--no-qemu"],
        capture_output=True, text=True, env=env, cwd=tmp_path,
    )
    assert verify.returncode == 0, verify.stdout + verify.stderr
    assert "0 mismatches" in verify.stdout
