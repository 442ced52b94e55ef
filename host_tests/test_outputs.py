"""myogen.outputs: inputs never overwritten, --force only over myogen's outputs, atomic and exclusive
writes, permissions by umask, clean-up after failures, SIGTERM and killed runs."""

from __future__ import annotations

import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from myogen import outputs
from myogen.firmware import BUILD_TOOLS, missing_tools
from myogen.outputs import MARKER, OutputError, StagedDir, StagedFile, place_files, refuse_inputs, sweep_stale

REPO = Path(__file__).resolve().parent.parent


def listing(folder: Path) -> list[str]:
    return sorted(os.listdir(folder))


def dead_pid() -> int:
    """The pid of a process that has exited (and been reaped)."""
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


# -- inputs are never outputs -------------------------------------------------------------------


def test_an_output_that_is_contains_or_lies_inside_an_input_is_refused(tmp_path):
    src = tmp_path / "data" / "session"
    src.mkdir(parents=True)
    (src / "0.txt").write_text("1")
    inputs = [("the source", src)]
    for dest, relation in ((src, "is"), (tmp_path / "data", "contains"), (src / "out", "lies inside")):
        with pytest.raises(OutputError, match=f"{relation} the source"):
            refuse_inputs(dest, inputs, "--out")
    refuse_inputs(tmp_path / "data" / "other", inputs, "--out")  # a sibling is fine
    (tmp_path / "alias").symlink_to(src)
    with pytest.raises(OutputError, match="is the source"):
        refuse_inputs(tmp_path / "alias", inputs, "--out")
    os.link(src / "0.txt", tmp_path / "hard.txt")  # the same file under another name
    with pytest.raises(OutputError, match="is the source"):
        refuse_inputs(tmp_path / "hard.txt", [("the source", src / "0.txt")], "--csv")


# -- folders --------------------------------------------------------------------------------------


def test_staged_dir_appears_whole_with_marker_and_umask_permissions(tmp_path):
    old = os.umask(0o027)
    try:
        with StagedDir(tmp_path / "out") as staging:
            staging.write_text("model.json", "{}")
            (staging.path / "sub").mkdir()
            assert not (tmp_path / "out").exists()
        out = tmp_path / "out"
        assert listing(out) == [MARKER, "model.json", "sub"]
        assert stat.S_IMODE(out.stat().st_mode) == 0o750
        assert stat.S_IMODE((out / "model.json").stat().st_mode) == 0o640
        assert stat.S_IMODE((out / MARKER).stat().st_mode) == 0o640
    finally:
        os.umask(old)
    assert listing(tmp_path) == ["out"]  # no staging folder, no lock


def test_a_failure_leaves_the_parent_as_it_was_including_created_parents(tmp_path):
    with pytest.raises(RuntimeError):
        with StagedDir(tmp_path / "a" / "b" / "out") as staging:
            assert (tmp_path / "a" / "b").is_dir() and staging.path.parent == tmp_path / "a" / "b"
            raise RuntimeError("training failed")
    assert listing(tmp_path) == []


def test_force_replaces_marked_empty_and_older_outputs_only(tmp_path):
    dest = tmp_path / "out"
    with StagedDir(dest) as s:
        s.write_text("model.json", "1")
    (dest / "extra.txt").write_text("added later")  # inside a marked folder: replaced with it
    with pytest.raises(OutputError, match="already exists"):
        StagedDir(dest)
    assert listing(tmp_path) == ["out"]
    with StagedDir(dest, force=True) as s:
        s.write_text("model.json", "2")
    assert listing(dest) == [MARKER, "model.json"] and (dest / "model.json").read_text() == "2"

    empty = tmp_path / "empty"
    empty.mkdir()
    with StagedDir(empty, force=True) as s:
        s.write_text("x", "1")
    assert listing(empty) == [MARKER, "x"]

    older = tmp_path / "older"  # an output of a version before the marker: only names myogen writes
    (older / "generated").mkdir(parents=True)
    (older / "model.json").write_text("{}")
    with StagedDir(older, force=True) as s:
        s.write_text("model.json", "new")
    assert (older / "model.json").read_text() == "new"

    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "model.json").write_text("{}")
    (foreign / "thesis.tex").write_text("years of work")
    with pytest.raises(OutputError, match="not written by myogen"):
        StagedDir(foreign, force=True)
    assert listing(foreign) == ["model.json", "thesis.tex"]


def test_a_second_writer_of_the_same_folder_fails_at_once(tmp_path):
    dest = tmp_path / "out"
    first = StagedDir(dest, force=True)
    with pytest.raises(OutputError, match=f"being written by another myogen run \\(pid {os.getpid()}"):
        StagedDir(dest, force=True)
    first.commit()
    assert listing(tmp_path) == ["out"]
    StagedDir(dest, force=True).commit()  # once the first is done, the next one may


def test_a_folder_created_meanwhile_is_not_replaced_without_force(tmp_path):
    dest = tmp_path / "out"
    staging = StagedDir(dest)
    dest.mkdir()
    (dest / "theirs.txt").write_text("another program's output")
    with pytest.raises(OutputError, match="created by another program"):
        staging.commit()
    staging.discard()
    assert listing(dest) == ["theirs.txt"] and listing(tmp_path) == ["out"]


def test_an_interrupted_swap_is_rolled_back(tmp_path, monkeypatch):
    dest = tmp_path / "out"
    with StagedDir(dest) as s:
        s.write_text("model.json", "previous")
    staging = StagedDir(dest, force=True)
    real_rename = os.rename

    def rename(src, dst):
        if Path(src) == staging.path:
            raise OSError(28, "No space left on device")
        return real_rename(src, dst)

    monkeypatch.setattr(os, "rename", rename)
    with pytest.raises(OutputError, match="No space left"):
        staging.commit()
    monkeypatch.undo()
    staging.discard()
    assert (dest / "model.json").read_text() == "previous" and listing(tmp_path) == ["out"]


def test_a_writer_underneath_failing_in_staging_is_reported_as_the_output(tmp_path):
    staging = StagedDir(tmp_path / "model")
    with pytest.raises(OutputError) as info:
        with staging.writing():
            raise outputs._os_error("generated directory", staging.path / "generated", OSError(28, "No space"))
    staging.discard()
    assert str(info.value) == f"cannot write --out {tmp_path / 'model'}: No space"


# -- files --------------------------------------------------------------------------------------


def test_staged_file_is_claimed_early_and_placed_without_replacing(tmp_path):
    dest = tmp_path / "p.csv"
    old = os.umask(0o002)
    try:
        staged = StagedFile(dest)
        assert len(listing(tmp_path)) == 1 and not dest.exists()  # the staging file proves the folder works
        staged.write("a,b\n")
    finally:
        os.umask(old)
    assert dest.read_text() == "a,b\n" and stat.S_IMODE(dest.stat().st_mode) == 0o664
    assert listing(tmp_path) == ["p.csv"]

    late = StagedFile(tmp_path / "q.csv")
    (tmp_path / "q.csv").write_text("someone else's")
    with pytest.raises(OutputError, match="created by another program"):
        late.write("mine")
    assert (tmp_path / "q.csv").read_text() == "someone else's" and listing(tmp_path) == ["p.csv", "q.csv"]

    StagedFile(dest, force=True).write("new\n")
    assert dest.read_text() == "new\n"


# -- several files into an existing folder -------------------------------------------------------


def test_place_files_replaces_images_only_with_force_and_as_one_unit(tmp_path, monkeypatch):
    built = tmp_path / "build"
    built.mkdir()
    for name in ("a.elf", "a.bin"):
        (built / name).write_text("new " + name)
    out = tmp_path / "fw"
    out.mkdir()
    (out / "b.elf").write_text("other board")
    (out / "a.elf").write_text("old a.elf")
    (out / "a.bin").write_text("old a.bin")
    files = {"a.elf": built / "a.elf", "a.bin": built / "a.bin"}
    with pytest.raises(OutputError, match="a.elf already exists"):
        place_files(out, files, force=False, option="--out")

    real_place = outputs._place_new
    calls = []

    def fail_second(src, dest, option):
        calls.append(dest)
        if len(calls) == 2:
            raise OSError(28, "No space left on device")
        return real_place(src, dest, option)

    monkeypatch.setattr(outputs, "_place_new", fail_second)
    with pytest.raises(OutputError, match="No space left"):
        place_files(out, files, force=True, option="--out")
    monkeypatch.undo()
    assert {p.name: p.read_text() for p in out.iterdir()} == {
        "a.elf": "old a.elf", "a.bin": "old a.bin", "b.elf": "other board"}

    place_files(out, files, force=True, option="--out")
    assert {p.name: p.read_text() for p in out.iterdir()} == {
        "a.elf": "new a.elf", "a.bin": "new a.bin", "b.elf": "other board"}

    fresh = place_files(tmp_path / "new" / "fw", files, force=False, option="--out")
    assert sorted(p.name for p in fresh.values()) == ["a.bin", "a.elf"]
    assert MARKER in listing(tmp_path / "new" / "fw")


# -- leftovers of killed runs -------------------------------------------------------------------


def test_sweep_removes_dead_runs_leftovers_restores_a_lost_output_and_keeps_the_rest(tmp_path):
    dead, alive = dead_pid(), os.getppid()
    (tmp_path / f".out.myogen-tmp-{dead}-ab12cd34").mkdir()
    (tmp_path / f".out.myogen-tmp-{alive}-ab12cd34").mkdir()
    (tmp_path / f".p.csv.myogen-tmp-{dead}-deadbeef").write_text("half")
    lost = tmp_path / f".model.myogen-old-{dead}-00ff00ff"  # killed between the two renames
    lost.mkdir()
    (lost / "model.json").write_text("previous")
    (tmp_path / ".out-old").mkdir()  # not ours
    (tmp_path / "out").mkdir()
    sweep_stale(tmp_path)
    assert listing(tmp_path) == sorted([f".out.myogen-tmp-{alive}-ab12cd34", ".out-old", "model", "out"])
    assert (tmp_path / "model" / "model.json").read_text() == "previous"
    old = time.time() - outputs.STALE_AGE - 60  # a live pid but ancient: a reused pid
    os.utime(tmp_path / f".out.myogen-tmp-{alive}-ab12cd34", (old, old))
    sweep_stale(tmp_path, "out")
    assert listing(tmp_path) == [".out-old", "model", "out"]


def test_a_stale_lock_of_a_dead_run_is_taken_over(tmp_path):
    (tmp_path / ".out.myogen-lock").write_text(f"{dead_pid()}\n")
    (tmp_path / f".out.myogen-tmp-{dead_pid()}-0a0b0c0d").mkdir()
    with StagedDir(tmp_path / "out") as s:
        s.write_text("model.json", "{}")
    assert listing(tmp_path) == ["out"]


# -- the CLI as a process: SIGTERM, a concurrent run, SIGKILL ------------------------------------

SLOW_TRAIN = ["train", "--iterations", "2500", "--no-firmware"]  # the demo, seconds per fold (under the presentation limit)


def start_train(out: Path, *extra: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.Popen([sys.executable, "-m", "myogen.cli", *SLOW_TRAIN, "--out", str(out), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def wait_for_staging(folder: Path, proc: subprocess.Popen, timeout: float = 60) -> list[str]:
    """Wait until ``proc`` has claimed its output (lock and staging folder) and started training."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        names = os.listdir(folder)
        if any(".myogen-tmp-" in n for n in names) and any(n.endswith(".myogen-lock") for n in names):
            time.sleep(1.0)  # into the cross-validation
            return names
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    proc.kill()
    raise AssertionError("the run never staged its output")


def test_sigterm_discards_the_staging_folder_like_ctrl_c(tmp_path):
    proc = start_train(tmp_path / "model")
    wait_for_staging(tmp_path, proc)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert "myogen: error: terminated" in err and "Traceback" not in err
    assert listing(tmp_path) == []


def test_two_runs_writing_the_same_out_cannot_both_succeed(tmp_path):
    first = start_train(tmp_path / "model")
    try:
        wait_for_staging(tmp_path, first)
        second = subprocess.run(
            [sys.executable, "-m", "myogen.cli", "train", "--no-cv", "--no-firmware", "--quiet", "--force",
             "--out", str(tmp_path / "model")],
            capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(REPO)}, timeout=120)
        assert second.returncode == 2, second.stderr
        assert f"being written by another myogen run (pid {first.pid}" in second.stderr
        assert first.poll() is None  # the first run goes on untouched
    finally:
        first.send_signal(signal.SIGTERM)
        first.communicate(timeout=60)
    assert listing(tmp_path) == []


def test_a_killed_runs_leftovers_do_not_block_the_next_run(tmp_path):
    proc = start_train(tmp_path / "model")
    wait_for_staging(tmp_path, proc)
    proc.kill()  # SIGKILL: no clean-up at all
    proc.communicate(timeout=60)
    left = listing(tmp_path)
    assert ".model.myogen-lock" in left and any(".myogen-tmp-" in n for n in left)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    again = subprocess.run([sys.executable, "-m", "myogen.cli", "train", "--no-cv", "--no-firmware", "--quiet",
                            "--out", str(tmp_path / "model")], capture_output=True, text=True, env=env, timeout=120)
    assert again.returncode == 0, again.stderr
    assert listing(tmp_path) == ["model"]


# -- the native build cache ---------------------------------------------------------------------


def test_native_cache_falls_back_when_unwritable_and_sweeps_dead_builds(tmp_path, monkeypatch):
    import myogen.native as native

    monkeypatch.setattr(native, "_fallback", None)
    (tmp_path / "file").write_text("not a folder")
    monkeypatch.setenv("MYOGEN_CACHE_DIR", str(tmp_path / "file"))
    with pytest.warns(RuntimeWarning, match="cannot be written"):
        fallback = native._native_cache()
    assert fallback.is_dir() and tmp_path not in fallback.parents
    assert native._native_cache() == fallback  # warned once, same folder

    monkeypatch.setenv("MYOGEN_CACHE_DIR", str(tmp_path / "cache"))
    good = native._native_cache()
    assert good == tmp_path / "cache" / "native"
    (good / f".0123abcd.myogen-tmp-{dead_pid()}-xyz_1234").mkdir()
    older = good / ".0123456789abcdef0123-ab_cd123"  # a build folder of an older version, killed
    older.mkdir()
    old = time.time() - 2 * outputs.LEGACY_AGE
    os.utime(older, (old, old))
    (good / "0123456789abcdef0123").mkdir()  # a finished build: kept
    native._sweep_builds(good)
    assert listing(good) == ["0123456789abcdef0123"]


def test_write_generated_refuses_to_replace_a_foreign_folder(tmp_path):
    from myogen.codegen import write_generated
    from myogen.quantize import quantize
    from synthetic import make_model

    fixed = quantize(make_model())
    gen = write_generated(fixed, tmp_path / "gen")
    assert MARKER in listing(gen)
    write_generated(fixed, gen)  # its own output: replaced (the library default is force)
    (tmp_path / "src").mkdir()
    (tmp_path / "src" / "main.c").write_text("int main(void) { return 0; }\n")
    with pytest.raises(OutputError, match="not written by myogen"):
        write_generated(fixed, tmp_path / "src")
    assert listing(tmp_path / "src") == ["main.c"]


def test_leftovers_of_older_versions_are_removed_or_put_back(tmp_path):
    def folder(name, *files, age=2 * outputs.LEGACY_AGE):
        path = tmp_path / name
        path.mkdir()
        for f in files:
            (path / f).write_text(f)
        old = time.time() - age
        os.utime(path, (old, old))
        return path

    folder(".model-ab12_x9z", "model.json", "generated")  # the old train staging folder
    folder(".generated-k3j4h5g6", "myogen.c", "myogen.h")  # the old write_generated staging folder
    folder(f".model-old-{dead_pid()}", "model.json")  # the old backup of a killed swap, model missing
    folder(".model-zz99yy88", "model.json", age=60)  # recent: may be a running older version
    folder(".model-qq11ww22", "model.json", "thesis.tex")  # not only myogen's files: never touched
    folder("generated.old", "myogen.c")  # old write_generated backup, "generated" exists
    folder("generated", "myogen.c")
    sweep_stale(tmp_path, "model")
    sweep_stale(tmp_path, "generated")
    assert listing(tmp_path) == [".model-qq11ww22", ".model-zz99yy88", "generated", "model"]
    assert listing(tmp_path / "model") == ["model.json"]


_MISSING_BUILD = missing_tools(BUILD_TOOLS)


@pytest.mark.skipif(bool(_MISSING_BUILD), reason="missing on PATH: " + ", ".join(_MISSING_BUILD))
def test_build_replaces_images_only_with_force_and_keeps_the_other_board(tmp_path):
    from badinput import run_cli

    assert run_cli("train", "--out", tmp_path / "m", "--no-cv", "--no-firmware", "--quiet").exit_code == 0
    fw = tmp_path / "m" / "firmware"
    first = run_cli("build", tmp_path / "m" / "generated", "--board", "qemu")
    assert first.exit_code == 0, first.output
    (fw / "myogen-mk22.elf").write_bytes(b"the mk22 image the user flashed")
    inode = (fw / "myogen-qemu.elf").stat().st_ino
    again = run_cli("build", tmp_path / "m" / "generated", "--board", "qemu")
    assert again.exit_code == 2 and "already exists" in again.output and "--force" in again.output
    forced = run_cli("build", tmp_path / "m" / "generated", "--board", "qemu", "--force")
    assert forced.exit_code == 0, forced.output
    assert (fw / "myogen-qemu.elf").stat().st_ino != inode  # a new image, renamed into place
    assert (fw / "myogen-mk22.elf").read_bytes() == b"the mk22 image the user flashed"
    assert not [n for n in listing(fw) if ".myogen-" in n and n != MARKER]


@pytest.mark.parametrize("command", ["evaluate", "predict"])
def test_a_file_output_staged_before_a_failure_leaves_nothing(tmp_path, command):
    from badinput import run_cli

    if command == "evaluate":  # the output is staged, then the gesture selection fails
        args = ["evaluate", "--gestures", "rest,wave", "--json", tmp_path / "new" / "r.json", "--quiet"]
    else:  # the output is staged, then the source turns out unreadable
        assert run_cli("train", "--out", tmp_path / "m", "--no-cv", "--no-firmware", "--quiet").exit_code == 0
        (tmp_path / "bad.csv").write_text("not,a,recording\n")
        args = ["predict", tmp_path / "m", tmp_path / "bad.csv", "--csv", tmp_path / "new" / "p.csv"]
    before = sorted(os.listdir(tmp_path))
    result = run_cli(*args)
    assert result.exit_code == 2 and "Traceback" not in result.output, result.output
    assert sorted(os.listdir(tmp_path)) == before  # neither the staging file nor the created parent remain
