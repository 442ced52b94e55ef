"""A firmware project of one's own links the generated predictor through CMake.

``examples/cmake-user-project`` (its own ``main.c``, outside myogen's CMake
tree) gets ``myogen::predictor`` by ``find_package(myogen)`` with
``-Dmyogen_DIR=$(myogen cmake-dir)`` and by ``add_subdirectory``; it is built
natively with the host gcc (no toolchain file) and run on recorded frames,
which must give what :func:`myogen.reference.predict_stream` gives, bit for
bit; and cross-compiled for the Cortex-M4 with the shipped toolchain file.
``myogen::app`` runs, bit-exact too, in a project that brings only its
board; CMake refuses a missing or foreign MYOGEN_GENERATED_DIR; the by-hand
image build of firmware/README.md is run as written.

Skips only when cmake, gcc or the arm toolchain is absent.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from myogen.artefacts import check_image, checked_fixed_model
from myogen.firmware import BUILD_TOOLS, check_fcf, missing_tools
from myogen.importers import demo_path, load_sources
from myogen.reference import predict_stream

from badinput import run_cli

REPO = Path(__file__).resolve().parent.parent
EXAMPLE = REPO / "examples" / "cmake-user-project"
MODES = ("find_package", "add_subdirectory")
FIELDS = ("gesture", "scale_q15", "prototype", "magnitude")  # the order main.c prints them in

_missing_native = [t for t in ("cmake", "gcc") if shutil.which(t) is None]
needs_native = pytest.mark.skipif(bool(_missing_native), reason="missing on PATH: " + ", ".join(_missing_native))
_missing_build = missing_tools(BUILD_TOOLS)
needs_build = pytest.mark.skipif(bool(_missing_build), reason="missing on PATH: " + ", ".join(_missing_build))


@pytest.fixture(scope="module")
def cmake_dir() -> Path:
    result = run_cli("cmake-dir")
    assert result.exit_code == 0, result.output
    path = Path(result.output.strip())
    assert (path / "myogenConfig.cmake").is_file() and (path / "arm-none-eabi.cmake").is_file()
    return path


@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    """A model trained on the bundled demo recording (no firmware, no cross-validation)."""
    out = tmp_path_factory.mktemp("trained") / "model"
    result = run_cli("train", "--out", out, "--no-firmware", "--no-cv", "-q")
    assert result.exit_code == 0, result.output
    return out


@pytest.fixture(scope="module")
def frames(model) -> np.ndarray:
    """The whole demo recording as one stream from power-up: rest and every gesture."""
    rec = load_sources([demo_path()], None, channels=checked_fixed_model(model).channels)
    return np.ascontiguousarray(rec.emg.astype(np.int8))


def _run(cmd, cwd=None, env=None) -> subprocess.CompletedProcess:
    return subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def configure(build: Path, *options: str) -> subprocess.CompletedProcess:
    generator = ["-G", "Ninja"] if shutil.which("ninja") else []
    return _run(["cmake", "-S", EXAMPLE, "-B", build, *generator, "-DCMAKE_BUILD_TYPE=Release",
                 "-DCMAKE_EXPORT_COMPILE_COMMANDS=ON", *options])


def build_example(build: Path, model: Path, cmake_dir: Path, mode: str, *options: str) -> Path:
    """Configure and build the example; its executable."""
    how = f"-Dmyogen_DIR={cmake_dir}" if mode == "find_package" else f"-DMYOGEN_CMAKE_DIR={cmake_dir}"
    done = configure(build, how, f"-DMYOGEN_GENERATED_DIR={model / 'generated'}", *options)
    assert done.returncode == 0, done.stdout + done.stderr
    made = _run(["cmake", "--build", build])
    assert made.returncode == 0, made.stdout + made.stderr
    return build / "example"


def compile_flags(build: Path) -> dict[str, list[str]]:
    entries = json.loads((build / "compile_commands.json").read_text())
    return {Path(e["file"]).name: e["command"].split() for e in entries}


def check_flags(build: Path) -> None:
    """The generated code is held to myogen's warnings; the project's own main.c is not."""
    flags = compile_flags(build)
    for flag in ("-Wall", "-Wextra", "-Wconversion", "-Werror", "-std=c99"):
        assert flag in flags["myogen.c"], flag
    assert not {"-Werror", "-Wconversion", "-Wextra"} & set(flags["main.c"]), flags["main.c"]


@needs_native
@pytest.mark.parametrize("mode", MODES)
def test_native_user_project_is_bit_exact(mode, model, frames, cmake_dir, tmp_path):
    build = tmp_path / "build"
    exe = build_example(build, model, cmake_dir, mode, "-DCMAKE_C_COMPILER=gcc")
    check_flags(build)
    assert not list(build.rglob("app.c.o")), "myogen::app was built though the project does not link it"
    (tmp_path / "frames.bin").write_bytes(frames.tobytes())
    ran = _run([exe, tmp_path / "frames.bin"])
    assert ran.returncode == 0, ran.stderr
    got = np.array([[int(v) for v in line.split()] for line in ran.stdout.splitlines()], dtype=np.int64)
    fixed = checked_fixed_model(model)
    expected = predict_stream(fixed, frames)
    assert got.shape == (len(frames), len(FIELDS))
    for i, field in enumerate(FIELDS):
        mismatch = np.flatnonzero(got[:, i] != expected[field].astype(np.int64))
        assert not len(mismatch), f"{field} differs from the reference first at frame {mismatch[0]}"
    assert set(np.unique(expected["gesture"])) == set(range(len(fixed.gestures)))  # every gesture decided


@needs_build
@pytest.mark.parametrize("mode", MODES)
def test_cross_user_project_carries_the_model(mode, model, cmake_dir, tmp_path):
    build = tmp_path / "build"
    elf = build_example(build, model, cmake_dir, mode, f"-DCMAKE_TOOLCHAIN_FILE={cmake_dir / 'arm-none-eabi.cmake'}")
    check_flags(build)
    assert "-mcpu=cortex-m4" in compile_flags(build)["myogen.c"]
    header = elf.read_bytes()[:20]
    assert header[:4] == b"\x7fELF" and int.from_bytes(header[18:20], "little") == 40  # EM_ARM
    # linked with --gc-sections: the model ids survive only through myogen::predictor's link option
    fixed = checked_fixed_model(model)
    check_image(elf, fixed.model_hash, fixed.fingerprint())
    symbols = _run(["arm-none-eabi-nm", elf]).stdout
    assert re.search(r" T myogen_step$", symbols, re.M) and re.search(r" T main$", symbols, re.M)


@needs_native
@pytest.mark.parametrize("mode", MODES)
def test_configure_refuses_a_missing_or_foreign_generated_dir(mode, cmake_dir, model, tmp_path):
    how = f"-Dmyogen_DIR={cmake_dir}" if mode == "find_package" else f"-DMYOGEN_CMAKE_DIR={cmake_dir}"
    foreign = tmp_path / "not-generated"
    foreign.mkdir()
    shutil.copy(model / "generated" / "myogen.h", foreign)
    cases = [
        ((), "set MYOGEN_GENERATED_DIR to the directory made by `myogen train`"),
        ((f"-DMYOGEN_GENERATED_DIR={tmp_path / 'nowhere'}",), f"{tmp_path / 'nowhere'} is not a directory"),
        ((f"-DMYOGEN_GENERATED_DIR={foreign}",), f"{foreign} has no myogen_model.h: not a myogen generated"),
    ]
    for i, (options, message) in enumerate(cases):
        done = configure(tmp_path / f"build{i}", how, "-DCMAKE_C_COMPILER=gcc", *options)
        assert done.returncode != 0
        text = " ".join(done.stderr.split())  # CMake wraps long messages
        assert "CMake Error" in text and message in text, done.stderr


@needs_native
@pytest.mark.parametrize("mode", MODES)
def test_settings_given_as_normal_variables(mode, model, cmake_dir, tmp_path):
    """set() before find_package/add_subdirectory works: a relative MYOGEN_GENERATED_DIR is taken from
    the project's top-level directory, and MYOGEN_EXTRA_DEFINES reaches the generated code only."""
    project = tmp_path / "project"
    shutil.copytree(model / "generated", project / "model" / "generated")
    shutil.copy(EXAMPLE / "main.c", project)
    get = "find_package(myogen REQUIRED)" if mode == "find_package" else f'add_subdirectory("{cmake_dir}" myogen)'
    (project / "CMakeLists.txt").write_text(
        "cmake_minimum_required(VERSION 3.20)\nproject(mine LANGUAGES C)\n"
        "set(MYOGEN_GENERATED_DIR model/generated)\nset(MYOGEN_EXTRA_DEFINES MYOGEN_PORTABLE)\n"
        f"{get}\nadd_executable(example main.c)\ntarget_link_libraries(example PRIVATE myogen::predictor)\n")
    build = tmp_path / "build"
    done = _run(["cmake", "-S", project, "-B", build, f"-Dmyogen_DIR={cmake_dir}", "-DCMAKE_C_COMPILER=gcc",
                 "-DCMAKE_EXPORT_COMPILE_COMMANDS=ON"], cwd=tmp_path)
    assert done.returncode == 0, done.stdout + done.stderr
    made = _run(["cmake", "--build", build])
    assert made.returncode == 0, made.stdout + made.stderr
    flags = compile_flags(build)
    assert f"-I{project / 'model' / 'generated'}" in flags["main.c"]
    assert "-DMYOGEN_PORTABLE" in flags["myogen.c"] and "-DMYOGEN_PORTABLE" not in flags["main.c"]


# A host "board" of one's own for myogen::app: frames from stdin, results on stdout.
HOST_BOARD = r"""
#include <stdio.h>
#include <stdlib.h>
#include "board.h"
int board_init(void) { return 0; }
void board_wait_frame_tick(void) {}
int board_read_frame(int8_t emg[MYOGEN_CHANNELS])
{
    size_t got = fread(emg, 1, MYOGEN_CHANNELS, stdin);
    return got == MYOGEN_CHANNELS ? 1 : (got == 0 && feof(stdin)) ? 0 : -1;
}
int board_write_result(const myogen_result_t *r)
{
    return printf("%u %u %u %ld\n", (unsigned)r->gesture, (unsigned)r->scale_q15, (unsigned)r->prototype,
                  (long)r->magnitude) < 0 ? -1 : 0;
}
void board_exit(int code) { fflush(stdout); exit(code); }
"""


@needs_native
def test_app_target_runs_with_a_board_of_ones_own(model, frames, cmake_dir, tmp_path):
    """myogen::app brings main and the loop; the project brings only its board."""
    project = tmp_path / "project"
    project.mkdir()
    (project / "my_board.c").write_text(HOST_BOARD)
    (project / "CMakeLists.txt").write_text(
        "cmake_minimum_required(VERSION 3.20)\nproject(mine LANGUAGES C)\nfind_package(myogen REQUIRED)\n"
        "add_executable(fw my_board.c)\ntarget_link_libraries(fw PRIVATE myogen::app)\n")
    build = tmp_path / "build"
    done = _run(["cmake", "-S", project, "-B", build, f"-Dmyogen_DIR={cmake_dir}", "-DCMAKE_C_COMPILER=gcc",
                 f"-DMYOGEN_GENERATED_DIR={model / 'generated'}", "-DCMAKE_BUILD_TYPE=Release"])
    assert done.returncode == 0, done.stdout + done.stderr
    made = _run(["cmake", "--build", build])
    assert made.returncode == 0, made.stdout + made.stderr
    part = frames[:5000]
    ran = subprocess.run([str(build / "fw")], input=part.tobytes(), capture_output=True, timeout=300)
    assert ran.returncode == 0, ran.stderr  # BOARD_EXIT_OK at the end of the stream
    got = np.array([[int(v) for v in line.split()] for line in ran.stdout.decode().splitlines()], dtype=np.int64)
    expected = predict_stream(checked_fixed_model(model), part)
    assert got.shape == (len(part), len(FIELDS))
    assert all((got[:, i] == expected[f].astype(np.int64)).all() for i, f in enumerate(FIELDS))


@needs_build
def test_readme_by_hand_build_runs_as_written(model, tmp_path):
    """firmware/README.md's cmake commands, run from a directory of one's own."""
    readme = (REPO / "firmware" / "README.md").read_text()
    block = re.search(r"or by hand:\n\n```sh\n(.*?)```", readme, re.S)
    assert block, "firmware/README.md has no by-hand build block"
    shutil.copytree(model / "generated", tmp_path / "model" / "generated")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO)] + sys.path))
    script = f'myogen() {{ "{sys.executable}" -m myogen.cli "$@"; }}\n' + block.group(1)
    ran = _run(["bash", "-euc", script], cwd=tmp_path, env=env)
    assert ran.returncode == 0, ran.stdout[-3000:] + ran.stderr[-3000:]
    check_fcf(tmp_path / "build-mk22" / "myogen-mk22.bin")


@pytest.mark.parametrize("command", ["cmake-dir", "include-dir"])
def test_dir_commands_print_the_shipped_paths(command):
    result = run_cli(command)
    assert result.exit_code == 0, result.output
    path = Path(result.output.strip())
    expected = {"cmake-dir": ("CMakeLists.txt", "myogenConfig.cmake", "myogen-targets.cmake"),
                "include-dir": ("board.h", "record.h")}[command]
    assert path.is_absolute() and all((path / name).is_file() for name in expected)
