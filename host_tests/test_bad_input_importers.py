"""Bad-input catalogue, area ``importers``: recordings a careless or hostile user could pass.

Each case writes one bad source into a fresh folder, runs ``train`` on it and
checks the clean refusal (exit 2, one ``myogen: error:`` line naming the file
and the problem, no traceback, nothing on disk changed; see ``badinput.py``).
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from pathlib import Path

import numpy as np
import pytest

from badinput import assert_refused, assert_warned, run_cli, snapshot

HEADER = "c0,c1,c2,c3,c4,c5,c6,c7,label,repetition"


def _csv_rows(n_reps: int = 3, per_run: int = 300, channels: int = 8) -> list[str]:
    """A trainable table: rest and fist alternate, ``n_reps`` repetitions."""
    rng = np.random.default_rng(1)
    rows = []
    for rep in range(n_reps):
        for gesture, scale in (("rest", 3), ("fist", 60)):
            for v in rng.integers(-scale, scale + 1, (per_run, channels)).tolist():
                rows.append(",".join(map(str, v)) + f",{gesture},{rep}")
    return rows


def _write(path: Path, lines: list[str], comment: str | None = None, header: str = HEADER) -> Path:
    path.write_text("\n".join(([comment] if comment else []) + [header] + lines) + "\n")
    return path


def _replace(lines: list[str], index: int, text: str) -> list[str]:
    out = list(lines)
    out[index] = text
    return out


def _myo_file(path: Path, label: int, n: int = 1200, run: int = 200, channels: int = 8) -> None:
    rng = np.random.default_rng(label)
    lines = []
    for i in range(n):
        active = label and (i // run) % 2 == 1
        vals = rng.integers(-60, 61, channels) if active else rng.integers(-3, 4, channels)
        lines.append(",".join(map(str, vals.tolist())) + f",{label if active else 0}")
    path.write_text("\n".join(lines) + "\n")


def _npz(path: Path, **override) -> Path:
    n = 8
    arrays = dict(
        emg=np.zeros((n, 8), np.int8), labels=np.zeros(n, np.int8), repetitions=np.arange(n, dtype=np.int8) % 2,
        segments=np.zeros(n, np.int8), sample_rate=np.array(200.0), gestures=np.array(["rest"]),
        format_version=np.array(1, np.int32),
    )
    arrays.update(override)
    np.savez(path, **arrays)
    return path


def _npz_claiming(path: Path, shape: tuple[int, ...]) -> Path:
    """An .npz whose emg header claims ``shape`` but that holds almost nothing (a decompression bomb)."""
    _npz(path)
    with zipfile.ZipFile(path) as zf:
        members = {name: zf.read(name) for name in zf.namelist()}
    header = path.with_suffix(".hdr")
    with header.open("wb") as fh:
        np.lib.format.write_array_header_1_0(fh, {"descr": "|i1", "fortran_order": False, "shape": shape})
    members["emg.npy"] = b"\x93NUMPY\x01\x00" + header.read_bytes()[8:]
    header.unlink()
    with zipfile.ZipFile(path, "w") as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return path


def _sparse(path: Path, size: int) -> Path:
    with path.open("wb") as fh:
        fh.truncate(size)
    return path


def _state(root: Path) -> dict:
    """What :func:`snapshot` records, except that files over 16 MiB (the sparse giants) are
    compared by size, mode and mtime instead of being read in full."""
    giants = {p for p in root.rglob("*") if p.is_file() and p.stat().st_size > (16 << 20)}
    if not giants:
        return snapshot(root)
    out = {}
    for p in sorted(root.rglob("*")) + [root]:
        st = os.lstat(p)
        if p.is_dir():
            out[str(p)] = ("dir", st.st_mode)
        elif p in giants:
            out[str(p)] = ("giant", st.st_mode, st.st_size, st.st_mtime_ns)
        else:
            out[str(p)] = ("file", st.st_mode, hashlib.sha256(p.read_bytes()).hexdigest())
    return out


# Each maker gets an empty folder, creates the bad source in it and returns
# (the sources to pass, extra options, words the error must contain).
def csv_value_300(d):
    return [_write(d / "r.csv", _replace(_csv_rows(), 4, "1,2,300,4,5,6,7,8,rest,0"))], [], ["r.csv", "line 6", "value 300", "int8"]


def csv_value_beyond_int64(d):
    big = "99999999999999999999"
    return [_write(d / "r.csv", _replace(_csv_rows(), 4, f"1,2,{big},4,5,6,7,8,rest,0"))], [], ["r.csv", "line 6", f"value {big}"]


def csv_seven_channels(d):
    header = "c0,c1,c2,c3,c4,c5,c6,label,repetition"
    return [_write(d / "seven.csv", _csv_rows(channels=7), header=header)], [], ["seven.csv", "line 1", "7 EMG channel", "expected 8"]


def csv_repetition_huge(d):
    rows = _replace(_csv_rows(), 7, "1,2,3,4,5,6,7,8,rest,-99999999999999999999")
    return [_write(d / "r.csv", rows)], [], ["r.csv", "line 9", "repetition", "-99999999999999999999"]


def csv_rate_zero(d):
    return [_write(d / "r.csv", _csv_rows(), comment="# sample_rate: 0")], [], ["r.csv", "line 1", "sample rate 0"]


def csv_rate_absurd(d):
    return [_write(d / "r.csv", _csv_rows(), comment="# sample_rate: 1e300")], [], ["r.csv", "line 1", "sample rate 1e300", "plausible"]


def csv_rates_differ(d):
    a = _write(d / "a.csv", _csv_rows())
    b = _write(d / "b.csv", _csv_rows(), comment="# sample_rate: 1000")
    return [a, b], [], ["a.csv at 200 hz", "b.csv at 1000 hz", "different sample rates"]


def csv_too_many_bad_lines(d):
    rows = _csv_rows(per_run=20)
    for i in range(3, 60, 6):
        rows[i] = "1,2,3,4,5,6,7,8,rest"  # a lost field, ten times in 120 lines
    return [_write(d / "r.csv", rows)], [], ["r.csv", "line 5", "malformed", "10 of 120"]


def csv_line_without_end(d):
    path = d / "r.csv"
    path.write_bytes((HEADER + "\n").encode() + b"7" * (100 << 10))
    return [path], [], ["r.csv", "line 2", "longer than 64 kib"]


def csv_beyond_size_limit(d):
    return [_sparse(d / "huge.csv", (2 << 30) + 1)], [], ["huge.csv", "2147483649 bytes", "2 gib"]


def myo_sparse_2gib_text(d):
    folder = d / "session"
    folder.mkdir()
    _sparse(folder / "1.txt", 2 << 30)  # 2 GiB of NULs without a newline: read before as one 2 GiB line
    return [folder], [], ["1.txt", "line 1", "longer than 64 kib"]


def libemg_seven_channels(d):
    folder = d / "trial"
    folder.mkdir()
    for cls in range(2):
        for rep in range(2):
            (folder / f"R_{rep}_C_{cls}.csv").write_text("1,2,3,4,5,6,7\n" * 50)
    return [folder], ["--gestures", "rest,fist"], ["r_0_c_0.csv", "line 1", "7 comma-separated fields", "expected 8"]


def libemg_value_300(d):
    folder = d / "trial"
    folder.mkdir()
    for cls in range(2):
        for rep in range(2):
            (folder / f"R_{rep}_C_{cls}.csv").write_text("1,2,3,4,5,6,7,8\n" * 50)
    (folder / "R_1_C_1.csv").write_text("1,2,3,4,5,6,7,8\n" * 9 + "1,2,3,4,5,6,7,300\n")
    return [folder], ["--gestures", "rest,fist"], ["r_1_c_1.csv", "line 10", "value 300", "channel 7"]


def _libemg_trial(d: Path) -> Path:
    folder = d / "trial"
    folder.mkdir()
    for cls in range(2):
        for rep in range(2):
            (folder / f"R_{rep}_C_{cls}.csv").write_text("1,2,3,4,5,6,7,8\n" * 50)
    return folder


def libemg_metadata_nested_deeply(d):
    folder = _libemg_trial(d)
    (folder / "metadata.json").write_text("[" * 100_000)  # a RecursionError in json before
    return [folder], [], ["metadata.json", "nested too deeply"]


def libemg_metadata_huge(d):
    folder = _libemg_trial(d)
    _sparse(folder / "metadata.json", 1 << 30)
    return [folder], [], ["metadata.json", "1073741824 bytes", "16 mib"]


def myo_seven_channels(d):
    folder = d / "session"
    folder.mkdir()
    for label in (0, 1):
        _myo_file(folder / f"{label}.txt", label, channels=7)
    return [folder], [], ["0.txt", "line 1", "8 comma-separated fields", "expected 9"]


def myo_selected_file_mislabelled(d):
    folder = d / "session"
    folder.mkdir()
    for label in (0, 1, 7):
        _myo_file(folder / f"{label}.txt", label)
    _myo_file(folder / "6.txt", 3)  # supination's file holds radial deviation's label
    return [folder], ["--gestures", "rest,flexion,supination"], ["6.txt", "line 201", "label 3 does not belong"]


def dat_truncated(d):
    folder = d / "training0"
    folder.mkdir()
    (folder / "classe_0.dat").write_bytes(b"\x00" * 17)
    return [folder], [], ["classe_0.dat", "17 bytes", "whole number of frames"]


def dat_sparse_2gib(d):
    folder = d / "training0"
    folder.mkdir()
    _sparse(folder / "classe_0.dat", 2 << 30)
    return [folder], [], ["training0", "134217728 frames", "more than the 20000000"]


def dat_value_300(d):
    folder = d / "training0"
    folder.mkdir()
    emg = np.zeros((20, 8), "<i2")
    emg[3, 5] = 300
    emg.tofile(folder / "classe_0.dat")
    return [folder], [], ["classe_0.dat", "frame 3", "value 300", "channel 5"]


def npz_seven_channels(d):
    return [_npz(d / "r.npz", emg=np.zeros((8, 7), np.int8))], [], ["r.npz", "7 emg channel", "expected 8"]


def npz_rate_nan(d):
    return [_npz(d / "r.npz", sample_rate=np.array(np.nan))], [], ["r.npz", "sample rate nan"]


def npz_rate_text(d):
    return [_npz(d / "r.npz", sample_rate=np.array("fast"))], [], ["r.npz", "sample_rate must be a number"]


def npz_header_claims_a_billion_frames(d):
    return [_npz_claiming(d / "bomb.npz", (10**9, 8))], [], ["bomb.npz", "1000000000 frames", "more than"]


def npz_labels_wrong_length(d):
    return [_npz(d / "r.npz", labels=np.zeros(5, np.int8))], [], ["r.npz", "labels", "one entry per frame"]


def npz_emg_beyond_int16(d):
    return [_npz(d / "r.npz", emg=np.full((8, 8), 10**9, np.int64))], [], ["r.npz", "value 1000000000", "int16"]


def npz_random_bytes(d):
    path = d / "junk.npz"
    path.write_bytes(np.random.default_rng(0).bytes(500))
    return [path], [], ["junk.npz", "cannot read as a myogen .npz"]


def source_name_too_long(d):
    return [d / ("a" * 300 + ".csv")], [], ["aaaa", "cannot read", "file name too long"]


# Each of these was mishandled before issue 6: a traceback, a saturated or clipped value,
# an error without the file, or a read that needs memory far beyond the file's content.
CASES = [
    csv_value_beyond_int64, csv_seven_channels, csv_repetition_huge, csv_rate_zero, csv_rate_absurd,
    csv_rates_differ, csv_line_without_end, csv_beyond_size_limit, myo_sparse_2gib_text, dat_sparse_2gib,
    npz_seven_channels, npz_rate_nan, npz_header_claims_a_billion_frames, npz_labels_wrong_length,
    npz_emg_beyond_int16, source_name_too_long, libemg_metadata_nested_deeply, libemg_metadata_huge,
]
# Refused before issue 6 as well; kept (outside the catalogue) because the reader that refuses them is new.
STILL_REFUSED = [
    csv_value_300, csv_too_many_bad_lines, libemg_seven_channels, libemg_value_300, myo_seven_channels,
    myo_selected_file_mislabelled, dat_truncated, dat_value_300, npz_rate_text, npz_random_bytes,
]


def _id(make) -> str:
    return make.__name__.replace("_", "-")


@pytest.mark.parametrize("make", CASES + STILL_REFUSED, ids=[_id(c) for c in CASES + STILL_REFUSED])
def test_importer_refuses(tmp_path: Path, make) -> None:
    data = tmp_path / "data"
    data.mkdir()
    sources, options, words = make(data)
    out = tmp_path / "model"
    before = _state(tmp_path)
    result = run_cli("train", *sources, "--out", out, "--no-cv", "--no-firmware", "--quiet", *options)
    assert_refused(result, *words, before=before, after=_state(tmp_path))


def test_importer_warns_about_a_few_bad_lines(tmp_path: Path) -> None:
    """The documented warning (as before issue 6, through the new reader): two malformed lines are skipped."""
    rows = _csv_rows()
    rows[10] = "1,2,3,4,5,6,7,8,rest"
    rows[500] = "1,2,3,x,5,6,7,8,fist,0"
    path = _write(tmp_path / "r.csv", rows)
    result = run_cli("train", path, "--out", tmp_path / "model", "--no-cv", "--no-firmware", "--quiet")
    assert_warned(result, "r.csv", "skipped 2 malformed line(s) of 1800", "line 12")
    assert (tmp_path / "model" / "model.json").is_file()


def test_unselected_broken_file_does_not_stop_training(tmp_path: Path) -> None:
    """Issue 6 item 14 (id myo-unselected-file-broken): only what --gestures asks for can fail."""
    folder = tmp_path / "session"
    folder.mkdir()
    for label in (0, 1, 7):
        _myo_file(folder / f"{label}.txt", label)
    _myo_file(folder / "6.txt", 3)  # mislabelled, as in a real held-out session
    (folder / "5.txt").write_text("1,2,3\nnot a sample\n")  # broken outright
    out = tmp_path / "model"
    refused = run_cli("train", folder, "--out", out, "--no-cv", "--no-firmware", "--quiet")
    assert_refused(refused, "5.txt", "comma-separated fields per line")
    result = run_cli("train", folder, "--out", out, "--no-cv", "--no-firmware", "--quiet",
                     "--gestures", "rest,flexion,fist")
    assert result.exit_code == 0, result.output
    assert "myogen: warning" not in result.output
    assert (out / "model.json").is_file()


def test_real_session_with_a_mislabelled_unselected_file(tmp_path: Path, shared_datasets: Path) -> None:
    """A real myo-readings session whose supination file carries radial deviation's label:
    refused as a whole (naming the file and line), trained when --gestures leaves supination out."""
    import shutil

    real = shared_datasets / "myo-readings-subset" / "_readings_right_hand" / "12345-1"
    if not real.is_dir():
        pytest.skip(f"{real} not present in the shared datasets")
    session = tmp_path / "12345-1"
    shutil.copytree(real, session)
    text = (session / "6.txt").read_text()
    (session / "6.txt").write_text("\n".join(line[: line.rfind(",")] + ",3" if line.endswith(",6") else line
                                             for line in text.splitlines()) + "\n")
    out = tmp_path / "model"
    before = _state(tmp_path)
    refused = run_cli("train", session, "--out", out, "--no-cv", "--no-firmware", "--quiet")
    assert_refused(refused, "6.txt", "label 3 does not belong", before=before, after=_state(tmp_path))
    result = run_cli("train", session, "--out", out, "--no-cv", "--no-firmware", "--quiet",
                     "--gestures", "rest,flexion,extension,fist")
    assert result.exit_code == 0, result.output
    assert json.loads((out / "model.json").read_text())["gestures"] == ["rest", "flexion", "extension", "fist"]
