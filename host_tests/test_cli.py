"""The command line: the main job end to end, determinism, and every user-error path."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from click.testing import CliRunner

from myogen.cli import main
from myogen.firmware import BUILD_TOOLS, missing_tools
from myogen.importers import demo_path, load
from myogen.reference import predict_stream
from myogen.quantize import FixedModel

FAST = ["--no-firmware", "--quiet"]


def run(*args):
    result = CliRunner().invoke(main, [str(a) for a in args])
    return result


def stdout_json(result):
    """The JSON object a command printed (older click mixes stderr into the output)."""
    text = result.stdout
    return json.loads(text[text.index("{"): text.rindex("}") + 1])


def assert_user_error(result, *words):
    """Exit 2, one line naming the problem, no traceback."""
    assert result.exit_code == 2, result.output
    lines = [ln for ln in result.output.splitlines() if ln.startswith("myogen: error:")]
    assert len(lines) == 1, result.output
    assert "Traceback" not in result.output
    for w in words:
        assert w in lines[0], lines[0]


@pytest.fixture(scope="module")
def demo_model(tmp_path_factory):
    out = tmp_path_factory.mktemp("train") / "model"
    result = run("train", "--out", out, *FAST)
    assert result.exit_code == 0, result.output
    return out, result.output


def test_train_on_demo_writes_model_and_generated_c(demo_model):
    out, output = demo_model
    model = json.loads((out / "model.json").read_text())
    assert model["gestures"] == ["rest", "flexion", "extension", "pronation", "supination", "fist"]
    # one per gesture, rest as 4 (the default decision, docs/rest-decision.md)
    assert np.bincount(model["prototype_labels"]).tolist() == [4, 1, 1, 1, 1, 1]
    assert model["provenance"]["sources"][0].endswith("demo.npz")
    assert model["filter"]["q31_coefficients"] and model["parameters"]["seed"] == 0
    assert 0.8 < model["evaluation"]["accuracy_no_gate"] <= 1.0
    for name in ("myogen.c", "myogen.h", "myogen_model.h", "fixed_model.json"):
        assert (out / "generated" / name).is_file()
    assert "cross-validated (6 folds" in output and "fixed point" in output


def test_train_is_deterministic(tmp_path, demo_model):
    out, _ = demo_model
    again = tmp_path / "again"
    assert run("train", "--out", again, *FAST).exit_code == 0
    assert (again / "model.json").read_bytes() == (out / "model.json").read_bytes()
    for f in (out / "generated").iterdir():
        assert (again / "generated" / f.name).read_bytes() == f.read_bytes()
    other = tmp_path / "other"
    assert run("train", "--out", other, "--seed", "1", "--prototypes", "12", *FAST).exit_code == 0
    assert (other / "model.json").read_bytes() != (out / "model.json").read_bytes()


def test_existing_output_is_kept_without_force(tmp_path):
    out = tmp_path / "model"
    out.mkdir()
    (out / "precious.txt").write_text("keep me")
    assert_user_error(run("train", "--out", out, *FAST), "already exists", "--force")
    assert (out / "precious.txt").read_text() == "keep me"


def test_failed_run_leaves_nothing_behind(tmp_path):
    out = tmp_path / "model"
    assert_user_error(run("train", "--out", out, "--gestures", "rest,wave", *FAST), "wave")
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_force_replaces_a_previous_model(tmp_path):
    out = tmp_path / "model"
    assert run("train", "--out", out, *FAST, "--no-cv").exit_code == 0
    (out / "stale.txt").write_text("old")
    assert run("train", "--out", out, "--force", *FAST, "--no-cv").exit_code == 0
    assert not (out / "stale.txt").exists() and (out / "model.json").is_file()


@pytest.mark.parametrize(
    "args,words",
    [
        (["--prototypes", "3"], ["--prototypes"]),
        (["--prototypes", "0"], ["--prototypes"]),
        (["--gain", "-1"], ["--gain"]),
        (["--offset-divisor", "0"], ["--offset-divisor"]),
        (["--iterations", "0"], ["--iterations"]),
        (["--learning-rate", "2"], ["--learning-rate"]),
        (["--settle", "-1"], ["--settle"]),
        (["--settle", "30"], ["--settle"]),
        (["--feature-rate", "0"], ["--feature-rate"]),
        (["--gestures", "rest,rest"], ["twice"]),
        (["--gestures", "rest,hand_open"], ["hand_open"]),
    ],
)
def test_impossible_parameters(tmp_path, args, words):
    out = tmp_path / "m"
    assert_user_error(run("train", "--out", out, *args, *FAST), *words)
    assert not out.exists()


def _csv(path, rows, header="c0,c1,c2,c3,c4,c5,c6,c7,label,repetition"):
    path.write_text(header + "\n" + "\n".join(",".join(str(v) for v in r) for r in rows) + "\n")
    return path


def _good_rows(n_reps=3, per=400, seed=0):
    rng = np.random.default_rng(seed)
    rows = []
    for rep in range(n_reps):
        for label, amp in (("rest", 3), ("fist", 60)):
            for _ in range(per):
                rows.append([*rng.integers(-amp, amp + 1, 8), label, rep])
    return rows


def test_csv_source_trains(tmp_path):
    src = _csv(tmp_path / "rec.csv", _good_rows())
    assert run("train", src, "--out", tmp_path / "m", *FAST).exit_code == 0


@pytest.mark.parametrize(
    "mutate,words",
    [
        (lambda rows: [r[:-3] + r[-2:] for r in rows], ["rec.csv"]),  # 7 channels
        (lambda rows: [[*r[:3], "nan", *r[4:]] for r in rows], ["rec.csv"]),  # NaN everywhere
        (lambda rows: [[*r[:8], "rest", 0] for r in rows], ["rec.csv", "one gesture"]),  # one class, one repetition
        (lambda rows: [[300, *r[1:]] for r in rows], ["rec.csv"]),  # out of int8 range
    ],
)
def test_bad_recordings_are_one_clear_error(tmp_path, mutate, words):
    src = _csv(tmp_path / "rec.csv", mutate(_good_rows()))
    out = tmp_path / "m"
    assert_user_error(run("train", src, "--out", out, *FAST), *words)
    assert not out.exists()


def test_missing_class_and_missing_file(tmp_path):
    src = _csv(tmp_path / "rec.csv", _good_rows())
    assert_user_error(run("train", src, "--out", tmp_path / "m", "--gestures", "rest,fist,flexion", *FAST),
                      "flexion")
    assert_user_error(run("train", tmp_path / "nope", "--out", tmp_path / "m", *FAST), "nope")
    (tmp_path / "junk.txt").write_text("hello")
    assert_user_error(run("train", tmp_path / "junk.txt", "--out", tmp_path / "m", *FAST), "junk.txt")


def test_malformed_lines_beyond_tolerance(tmp_path):
    rows = _good_rows()
    for i in range(0, 200, 10):
        rows[i] = ["1", "2", "x"]
    src = _csv(tmp_path / "rec.csv", rows)
    assert_user_error(run("train", src, "--out", tmp_path / "m", *FAST), "rec.csv", "line")


def test_predict_is_the_fixed_point_reference(tmp_path, demo_model):
    out, _ = demo_model
    csv_path = tmp_path / "pred.csv"
    result = run("predict", out, demo_path(), "--csv", csv_path)
    assert result.exit_code == 0, result.output
    lines = csv_path.read_text().splitlines()
    assert lines[0] == "gesture,scale_q15"
    rec = load(demo_path())
    assert len(lines) == rec.n_frames + 1
    fixed = FixedModel.from_dict(json.loads((out / "generated" / "fixed_model.json").read_text()))
    expected = predict_stream(fixed, rec.emg.astype(np.int8))
    got_scale = np.array([int(ln.split(",")[1]) for ln in lines[1:]])
    got_gesture = [ln.split(",")[0] for ln in lines[1:]]
    assert np.array_equal(got_scale, expected["scale_q15"])
    assert got_gesture == [fixed.gestures[g] for g in expected["gesture"]]
    assert_user_error(run("predict", out, demo_path(), "--csv", csv_path), "--force")
    assert_user_error(run("predict", tmp_path / "nomodel", demo_path(), "--csv", tmp_path / "x.csv"), "model")


def test_evaluate_json(tmp_path):
    src = _csv(tmp_path / "rec.csv", _good_rows())
    js = tmp_path / "r.json"
    result = run("evaluate", src, "--methods", "knn,dsm-knn,rr", "--json", js, "--quiet")
    assert result.exit_code == 0, result.output
    data = json.loads(js.read_text())
    assert set(data["methods"]) == {"knn", "dsm-knn", "rr"}
    for r in data["methods"].values():
        assert 0 <= r["accuracy"] <= 1 and 0 <= r["balanced_accuracy"] <= 1
        assert len(r["folds"]) == 3
    assert data["parameters"]["gain"] == 2.5 and data["parameters"]["settle"] == 0.5
    assert data["methods"]["knn"]["accuracy"] > 0.9  # rest vs a strong fist is easy
    assert "knn" in result.output and "acc(no gate)" in result.output
    assert_user_error(run("evaluate", src, "--methods", "svm", "--quiet"), "svm")


def test_generate_and_verify_native(tmp_path, demo_model):
    out, _ = demo_model
    gen = tmp_path / "gen"
    assert run("generate", out, "--out", gen).exit_code == 0
    assert (gen / "myogen.c").read_bytes() == (out / "generated" / "myogen.c").read_bytes()
    assert_user_error(run("generate", out, "--out", gen), "--force")
    result = run("verify", out, demo_path(), "--no-qemu", "--json")
    assert result.exit_code == 0, result.output
    report = stdout_json(result)
    assert report["mismatches"] == 0 and report["targets"]["native"]["compared"] == load(demo_path()).n_frames


def test_verify_reports_a_mismatch(tmp_path, demo_model):
    """A tampered generated table must be caught, with exit status 1."""
    out, _ = demo_model
    bad = tmp_path / "bad"
    shutil.copytree(out, bad)
    tables = bad / "generated" / "myogen.c"  # the prototype table is in the .c file
    text = tables.read_text()
    start = text.index("[0] = { ") + len("[0] = { ")
    end = text.index(",", start)
    tables.write_text(text[:start] + str(int(text[start:end]) + 3000) + text[end:])
    result = run("verify", bad, demo_path(), "--no-qemu")
    assert result.exit_code == 1, result.output
    assert "mismatches" in result.output and " 0 mismatches" not in result.output


def test_help_explains():
    for cmd in ("train", "evaluate", "predict", "generate", "build", "verify"):
        result = run(cmd, "--help")
        assert result.exit_code == 0 and len(result.output) > 200
    assert "--settle" in run("train", "--help").output


def test_train_without_the_arm_toolchain_says_so_and_succeeds(tmp_path, monkeypatch):
    import myogen.firmware as firmware

    monkeypatch.setattr(firmware, "missing_tools", lambda tools: ["arm-none-eabi-gcc"])
    result = run("train", "--out", tmp_path / "m", "--quiet", "--no-cv")
    assert result.exit_code == 0, result.output
    assert result.output.count("arm-none-eabi-gcc not found") == 1
    assert not (tmp_path / "m" / "firmware").exists() and (tmp_path / "m" / "generated" / "myogen.c").is_file()
    assert_user_error(run("build", tmp_path / "m" / "generated"), "arm-none-eabi-gcc")


_MISSING_BUILD = missing_tools(BUILD_TOOLS)


@pytest.mark.skipif(bool(_MISSING_BUILD), reason="missing on PATH: " + ", ".join(_MISSING_BUILD))
def test_train_builds_firmware_with_the_toolchain(tmp_path):
    from myogen.firmware import check_fcf

    result = run("train", "--out", tmp_path / "m", "--quiet", "--no-cv")
    assert result.exit_code == 0, result.output
    fw = tmp_path / "m" / "firmware"
    for name in ("myogen-mk22.elf", "myogen-mk22.bin", "myogen-mk22.hex", "myogen-mk22.map", "myogen-qemu.elf"):
        assert (fw / name).is_file(), name
    check_fcf(fw / "myogen-mk22.bin")
    assert "myogen-mk22.elf (flash" in result.output


def test_train_json_summary_is_machine_readable(tmp_path):
    result = run("train", "--out", tmp_path / "m", "--quiet", "--no-firmware", "--json")
    assert result.exit_code == 0, result.output
    summary = stdout_json(result)
    assert summary["prototypes"] == 9 and summary["firmware"] == {"skipped": "skipped with --no-firmware"}
    cv = summary["cross_validation"]
    assert cv["folds"] == 6 and 0.8 < cv["accuracy_no_gate"] <= 1
    # how close it is to the float figure: test_pipeline.py's test_fixed_point_inference_agrees_with_float_training
    assert 0.0 <= cv["accuracy_fixed"] <= 1.0 and 0.0 <= cv["false_activation"] <= 1.0
    assert summary["fixed_point"]["accumulator_bits"] == 32


def test_progress_draws_a_bar_on_a_terminal_and_lines_in_a_log(capsys, monkeypatch):
    import io
    import itertools
    import re
    import time

    from myogen.cli import Progress

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    clock = itertools.count(1000.0, 5.0)  # click's ETA clock: every reading 5 s later
    monkeypatch.setattr(time, "time", lambda: next(clock))
    bar = Progress(quiet=False)
    bar.stream, bar.tty = Terminal(), True
    bar("dsm-knn fold 1/4")
    bar("dsm-knn fold 3/4")
    bar("fitting the final model")
    err = bar.stream.getvalue()
    assert "\r" in err and "dsm-knn" in err
    assert "[############------------]" in err and "3/4" in err  # two of four folds done, the third under way
    assert re.search(r"\d\d:\d\d:\d\d", err), err  # the ETA
    assert err.rstrip().endswith("fitting the final model")
    log = Progress(quiet=False)
    log.tty = False
    log("dsm-knn fold 1/4")
    assert capsys.readouterr().err.endswith("dsm-knn fold 1/4\n")
    Progress(quiet=True)("anything")
    assert capsys.readouterr().err == ""
