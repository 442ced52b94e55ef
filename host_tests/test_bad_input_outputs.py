"""Bad-input catalogue: output locations (myogen.outputs).

Every case is an output a user can ask for that must be refused: one that
would overwrite or land inside what the command reads, a folder myogen did
not write, a place that is not a folder or not a regular file, a place that
cannot be written (a parent that is a file, /proc, a full disk, a read-only
file system) and a destination another run is writing. Each asserts exit 2,
one line naming the option, the path and the problem, no traceback, and the
source folders and the output's parent unchanged.
"""

from __future__ import annotations

import errno
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from badinput import assert_refused, assert_warned, run_cli, snapshot
from myogen.outputs import MARKER

FAST = ("--no-cv", "--no-firmware", "--quiet")


def write_session(folder: Path, seed: int = 0) -> Path:
    """A myo-readings session (0.txt rest, 7.txt fist in three repetitions) of random int8 EMG."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True)

    def lines(amp, label, n):
        return [",".join(map(str, rng.integers(-amp, amp + 1, 8))) + f",{label}" for _ in range(n)]

    (folder / "0.txt").write_text("\n".join(lines(3, 0, 1500)) + "\n")
    rows = []
    for _ in range(3):
        rows += lines(3, 0, 500) + lines(60, 7, 500)
    (folder / "7.txt").write_text("\n".join(rows) + "\n")
    return folder


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """(session folder, model folder) trained once for the module."""
    root = tmp_path_factory.mktemp("outputs-catalogue")
    session = write_session(root / "session")
    result = run_cli("train", session, "--out", root / "model", *FAST)
    assert result.exit_code == 0, result.output
    return session, root / "model"


@pytest.fixture
def work(tmp_path, trained):
    """A private copy of the session and the model in tmp_path/work."""
    session, model = trained
    base = tmp_path / "work"
    base.mkdir()
    shutil.copytree(session, base / "session")
    shutil.copytree(model, base / "model")
    return base


def _foreign(base: Path) -> Path:
    folder = base / "notes"
    folder.mkdir()
    (folder / "diary.txt").write_text("my own notes\n")
    return folder


def _file(base: Path) -> Path:
    path = base / "notes.txt"
    path.write_text("my own notes\n")
    return path


def _csv_recording(base: Path) -> Path:
    rng = np.random.default_rng(1)
    rows = ["c0,c1,c2,c3,c4,c5,c6,c7,label,repetition"]
    for rep in range(3):
        for label, amp in (("rest", 3), ("fist", 60)):
            rows += [",".join(map(str, rng.integers(-amp, amp + 1, 8))) + f",{label},{rep}" for _ in range(300)]
    path = base / "rec.csv"
    path.write_text("\n".join(rows) + "\n")
    return path


# Each case: base folder -> (CLI arguments, words the error line must contain).
CASES = {
    "train-out-is-the-source-folder": lambda b: (
        ["train", b / "session", "--out", b / "session", "--force", *FAST], ["--out", "is the source", "session"]),
    "train-out-contains-the-source": lambda b: (
        ["train", b / "session", "--out", b, "--force", *FAST], ["--out", "contains the source", "session"]),
    "train-out-inside-the-source": lambda b: (
        ["train", b / "session", "--out", b / "session" / "model", *FAST],
        ["--out", "session/model", "lies inside the source"]),
    "train-out-is-the-source-file": lambda b: (
        ["train", _csv_recording(b), "--out", b / "rec.csv", "--force", *FAST], ["--out", "is the source", "rec.csv"]),
    "train-out-symlink-to-the-source": lambda b: (
        ["train", b / "session", "--out", _symlink(b / "link", b / "session"), "--force", *FAST],
        ["--out", "link", "is the source"]),
    "generate-out-is-the-model-folder": lambda b: (
        ["generate", b / "model", "--out", b / "model", "--force"], ["--out", "contains the model", "model.json"]),
    "generate-out-is-model-json": lambda b: (
        ["generate", b / "model", "--out", b / "model" / "model.json", "--force"],
        ["--out", "model.json", "is the model"]),
    "predict-csv-is-the-source": lambda b: (
        ["predict", b / "model", _csv_recording(b), "--csv", b / "rec.csv", "--force"],
        ["--csv", "is the source", "rec.csv"]),
    "predict-csv-is-fixed-model-json": lambda b: (
        ["predict", b / "model", _csv_recording(b), "--csv", b / "model" / "generated" / "fixed_model.json",
         "--force"], ["--csv", "is the model", "fixed_model.json"]),
    "evaluate-json-is-the-source": lambda b: (
        ["evaluate", _csv_recording(b), "--methods", "knn", "--json", b / "rec.csv", "--force", "--quiet"],
        ["--json", "is the source", "rec.csv"]),
    "train-force-over-a-foreign-folder": lambda b: (
        ["train", b / "session", "--out", _foreign(b), "--force", *FAST], ["--out", "notes", "not written by myogen"]),
    "generate-force-over-a-foreign-folder": lambda b: (
        ["generate", b / "model", "--out", _foreign(b), "--force"], ["--out", "notes", "not written by myogen"]),
    "train-out-is-a-file": lambda b: (
        ["train", b / "session", "--out", _file(b), "--force", *FAST], ["--out", "notes.txt", "not a directory"]),
    "train-out-parent-is-a-file": lambda b: (
        ["train", b / "session", "--out", _file(b) / "model", *FAST], ["--out", "notes.txt", "is not a directory"]),
    "predict-csv-parent-is-a-file": lambda b: (
        ["predict", b / "model", _csv_recording(b), "--csv", _file(b) / "sub" / "p.csv"],
        ["--csv", "notes.txt", "is not a directory"]),
    "predict-csv-is-a-folder": lambda b: (
        ["predict", b / "model", _csv_recording(b), "--csv", _foreign(b), "--force"],
        ["--csv", "notes", "is a directory"]),
    "predict-csv-is-dev-null": lambda b: (
        ["predict", b / "model", _csv_recording(b), "--csv", "/dev/null", "--force"],
        ["--csv", "/dev/null", "not a regular file"]),
    "predict-csv-in-proc": lambda b: (
        ["predict", b / "model", _csv_recording(b), "--csv", "/proc/myogen-predictions.csv"],
        ["cannot write --csv", "/proc/myogen-predictions.csv", "cannot create a file in /proc"]),
    "train-out-in-proc": lambda b: (
        ["train", b / "session", "--out", "/proc/myogen-model", *FAST],
        ["cannot write --out", "/proc/myogen-model", "cannot create a folder in /proc"]),
    "generate-out-is-dev-null": lambda b: (
        ["generate", b / "model", "--out", "/dev/null", "--force"], ["--out", "/dev/null", "not a directory"]),
    "train-out-broken-symlink": lambda b: (
        ["train", b / "session", "--out", _symlink(b / "dangling", b / "gone"), "--force", *FAST],
        ["--out", "dangling", "broken symbolic link"]),
    "build-images-exist-without-force": lambda b: (
        ["build", b / "model" / "generated", "--board", "qemu", "--out", _images(b / "fw", "qemu")],
        ["--out", "myogen-qemu.elf", "already exists", "--force"]),
    "build-out-inside-generated": lambda b: (
        ["build", b / "model" / "generated", "--out", b / "model" / "generated" / "fw"],
        ["--out", "generated/fw", "lies inside generated_dir"]),
    "train-failure-removes-created-parents": lambda b: (
        ["train", b / "session", "--out", b / "new" / "deeper" / "model", "--gestures", "rest,wave", *FAST],
        ["--gestures", "wave", "not in the data"]),
}


def _symlink(link: Path, target: Path) -> Path:
    link.symlink_to(target)
    return link


def _images(folder: Path, board: str) -> Path:
    """A firmware folder holding a previous build's images (the user's flashed build, say)."""
    from myogen.firmware import image_files

    folder.mkdir()
    for name in image_files(board):
        (folder / name).write_bytes(b"previous build " + name.encode())
    return folder


@pytest.mark.parametrize("case", list(CASES), ids=list(CASES))
def test_output_location_is_refused(work, case):
    args, words = CASES[case](work)
    roots = [work]  # holds the sources, the model and every output's parent
    before = snapshot(*roots)
    result = run_cli(*args)
    assert_refused(result, *words, before=before, after=snapshot(*roots))
    assert os.path.exists("/dev/null") and not os.path.isfile("/dev/null")


def test_replacing_the_current_folder_is_refused(work, monkeypatch):
    monkeypatch.chdir(work / "model")
    before = snapshot(work)
    result = run_cli("train", work / "session", "--out", ".", "--force", *FAST)
    assert_refused(result, "--out", str(work / "model"), "holds the current folder",
                   before=before, after=snapshot(work))


def _fail_writes_under(monkeypatch, root: Path, code: int, spare: tuple[str, ...] = ()) -> None:
    """Make every os.write into a file under ``root`` (but files named in ``spare``) fail with ``code``."""
    real_write = os.write
    root = os.path.realpath(root)

    def write(fd, data):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            target = ""
        if target.startswith(root + os.sep) and os.path.basename(target) not in spare:
            raise OSError(code, os.strerror(code))
        return real_write(fd, data)

    monkeypatch.setattr(os, "write", write)


def _fail_creation_under(monkeypatch, root: Path, code: int) -> None:
    """Make creating any file or folder directly in ``root`` fail with ``code`` (read-only file system)."""
    real_open, real_mkdir = os.open, os.mkdir
    root = os.path.realpath(root)

    def inside(path) -> bool:
        return os.path.dirname(os.path.realpath(path)) == root

    def fake_open(path, flags, mode=0o777, *, dir_fd=None):
        if flags & os.O_CREAT and inside(path):
            raise OSError(code, os.strerror(code), str(path))
        return real_open(path, flags, mode, dir_fd=dir_fd)

    def fake_mkdir(path, mode=0o777, *, dir_fd=None):
        if inside(path):
            raise OSError(code, os.strerror(code), str(path))
        return real_mkdir(path, mode, dir_fd=dir_fd)

    monkeypatch.setattr(os, "open", fake_open)
    monkeypatch.setattr(os, "mkdir", fake_mkdir)


@pytest.mark.parametrize("spare", [(), (MARKER,), (MARKER, "model.json")],
                         ids=["disk-full-at-start", "disk-full-writing-model-json", "disk-full-writing-generated-c"])
def test_full_disk_while_training_is_refused(work, monkeypatch, spare):
    out_parent = work / "out"
    out_parent.mkdir()
    before = snapshot(work)
    _fail_writes_under(monkeypatch, out_parent, errno.ENOSPC, spare)
    result = run_cli("train", work / "session", "--out", out_parent / "model", *FAST)
    monkeypatch.undo()
    assert_refused(result, "cannot write --out", "model", "no space left on device",
                   before=before, after=snapshot(work))


def test_full_disk_while_predicting_is_refused(work, monkeypatch):
    src = _csv_recording(work)
    before = snapshot(work)
    _fail_writes_under(monkeypatch, work, errno.ENOSPC)
    result = run_cli("predict", work / "model", src, "--csv", work / "pred.csv")
    monkeypatch.undo()
    assert_refused(result, "cannot write --csv", "pred.csv", "no space left on device",
                   before=before, after=snapshot(work))


def test_read_only_output_folder_is_refused_before_training(work, monkeypatch):
    out_parent = work / "readonly"
    out_parent.mkdir()
    before = snapshot(work)
    _fail_creation_under(monkeypatch, out_parent, errno.EROFS)
    import myogen.pipeline as pipeline

    def no_training(*a, **k):  # the refusal must come before the long work
        raise AssertionError("features extracted although --out cannot be written")

    monkeypatch.setattr(pipeline, "extract_features", no_training)
    result = run_cli("train", work / "session", "--out", out_parent / "model", *FAST)
    monkeypatch.undo()
    assert_refused(result, "cannot write --out", "readonly", "read-only file system",
                   before=before, after=snapshot(work))


def test_an_output_another_run_is_writing_is_refused(work):
    """A lock held by a live process (here a sleeping child standing in for a running myogen)."""
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (work / ".model2.myogen-lock").write_text(f"{holder.pid}\n")
        before = snapshot(work)
        result = run_cli("train", work / "session", "--out", work / "model2", *FAST)
        assert_refused(result, "--out", "model2", "being written by another myogen run", str(holder.pid),
                       before=before, after=snapshot(work))
    finally:
        holder.kill()
        holder.wait()


def test_an_unwritable_cache_folder_is_a_warning_not_a_traceback(work, monkeypatch):
    """MYOGEN_CACHE_DIR naming a file: verify builds in a temporary folder and says so once."""
    from myogen.firmware import missing_tools

    if missing_tools(["cc"]):
        pytest.skip("no host C compiler (cc)")
    import myogen.native as native

    monkeypatch.setattr(native, "_fallback", None)
    monkeypatch.setattr(native, "_loaded", {})
    cache = _file(work)
    monkeypatch.setenv("MYOGEN_CACHE_DIR", str(cache))
    src = _csv_recording(work)
    before = snapshot(work)
    result = run_cli("verify", work / "model", src, "--no-qemu", "--quiet")
    assert_warned(result, "build cache", "notes.txt", "cannot be written", "temporary")
    assert "0 mismatches" in result.output
    assert snapshot(work) == before
