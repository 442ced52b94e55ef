"""Bad-input catalogue, usage: what click itself refuses (a value of the wrong type, an
unknown option or command, a missing argument, a choice that does not exist).

These are the first mistakes a user makes; they get the same one line as
every other user error (``myogen: error: ...`` naming the option, and the
command whose ``--help`` explains it), exit 2, and nothing written.
"""

from __future__ import annotations

import dataclasses

import pytest

from badinput import assert_refused, assert_warned, run_cli, snapshot
from myogen.firmware import BUILD_TOOLS, missing_tools
from myogen.importers import demo_path, load, save_npz

CASES = [
    ("iterations-not-an-integer", ["train", "--iterations", "1e12", "--out", "{t}/m"],
     ["--iterations", "1e12", "not a valid integer", "myogen train --help"]),
    ("gain-not-a-number", ["train", "--gain", "high", "--out", "{t}/m"], ["--gain", "high", "not a valid float"]),
    ("unknown-option", ["train", "--iterashuns", "4", "--out", "{t}/m"], ["no such option", "--iterashuns"]),
    ("unknown-command", ["trian", "--out", "{t}/m"], ["no such command", "trian", "myogen --help"]),
    ("missing-argument", ["predict", "{t}/m"], ["missing argument", "source", "myogen predict --help"]),
    ("missing-required-option", ["train"], ["missing option", "--out"]),
    ("metric-not-a-choice", ["train", "--metric", "cosine", "--out", "{t}/m"], ["--metric", "cosine", "euclidean"]),
    ("board-not-a-choice", ["build", "{t}", "--board", "stm32"], ["--board", "stm32", "mk22"]),
]


@pytest.mark.parametrize("args,words", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_usage_errors_are_one_line(tmp_path, args, words):
    before = snapshot(tmp_path)
    result = run_cli(*[a.format(t=tmp_path) for a in args])
    assert "Usage:" not in result.output
    assert_refused(result, *words, before=before, after=snapshot(tmp_path))


def test_help_and_version_still_exit_0():
    for args in (["--help"], ["train", "--help"], ["--version"]):
        result = run_cli(*args)
        assert result.exit_code == 0, result.output
        assert "myogen" in result.output


@pytest.mark.skipif(bool(missing_tools(BUILD_TOOLS)), reason="missing on PATH: " + ", ".join(missing_tools(BUILD_TOOLS)))
def test_train_at_another_rate_skips_the_mk22_image_and_says_so(tmp_path):
    """A 100 Hz recording cannot drive the 200 Hz MK22 loop: train warns, builds the QEMU image only."""
    rec = load(demo_path())
    slow = dataclasses.replace(rec, sample_rate=100.0)
    source = save_npz(slow, tmp_path / "slow.npz")
    result = run_cli("train", source, "--out", tmp_path / "model", "--no-cv", "--quiet")
    line = assert_warned(result, "mk22", "100 Hz", "200 Hz")
    assert "not built" in line
    firmware = tmp_path / "model" / "firmware"
    assert (firmware / "myogen-qemu.elf").is_file()
    assert not (firmware / "myogen-mk22.elf").exists()


def test_predict_on_data_of_another_channel_count_names_the_file(tmp_path):
    """predict/verify read the stream with the model's channel count: a 7-channel file is refused by name."""
    trained = run_cli("train", "--out", tmp_path / "model", "--no-cv", "--no-firmware", "--quiet")
    assert trained.exit_code == 0, trained.output
    rows = ["c0,c1,c2,c3,c4,c5,c6,label,repetition"] + ["1,2,3,4,5,6,7,rest,0"] * 20
    (tmp_path / "seven.csv").write_text("\n".join(rows) + "\n")
    for command, extra in (("predict", ["--csv", tmp_path / "p.csv"]), ("verify", ["--no-qemu"])):
        before = snapshot(tmp_path)
        result = run_cli(command, tmp_path / "model", tmp_path / "seven.csv", *extra)
        assert_refused(result, "seven.csv", "7", "8", before=before, after=snapshot(tmp_path))
