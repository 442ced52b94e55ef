"""Gesture names: the one rule, the C escaping filters, and hostile names end to end.

Names reach the generated C (the ``myogen_gesture_names`` table and
comments). The rule (``myogen.gestures``) keeps them to ``[a-z][a-z0-9_]*``;
the filters (``myogen.codegen.c_string``/``c_comment``) make anything that
is rendered safe C anyway. Compiles use the firmware's warning level.
"""

from __future__ import annotations

import dataclasses
import json
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st

from badinput import error_lines, run_cli
from myogen.codegen import c_comment, c_string, render
from myogen.errors import DataError, MyogenError, ParameterError
from myogen.gestures import CANONICAL, MAX_NAME_LENGTH, canonical_name, check_names, name_problem, parse_gesture_list
from myogen.quantize import quantize
from myogen.recording import Recording
from myogen.resources import data_dir
from synthetic import make_model

CC = shutil.which("cc") or shutil.which("gcc")
needs_cc = pytest.mark.skipif(CC is None, reason="no host C compiler")
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror"]

# what a hostile name is made of: C string/comment breakers, preprocessor lines, unicode
PIECES = ['"', "\\", "*/", "/*", "??/", "??=", "??'", "\n", "\r", "\t", "#include <stdio.h>", "#error boom",
          "#pragma once", "'", "%s", " ", "-", "_", ",", "é", "Ω", "\u2028", "\x7f", "\x1b", "Rest", "neutral",
          "fist", "a", "7"]
hostile_text = st.one_of(
    st.text(max_size=40),
    st.lists(st.one_of(st.sampled_from(PIECES), st.text("abcXYZ09 _-", max_size=4)), max_size=7).map("".join),
    st.text("abcdXYZ019 _-", min_size=1, max_size=36),  # mostly valid: the run must then succeed
)


# -- the rule -------------------------------------------------------------

@pytest.mark.parametrize("raw,canonical", [
    ("radial_deviation", "radial_deviation"),
    ("hand_open", "hand_open"),
    ("z_thumb", "z_thumb"),
    ("z_rest", "rest"),  # LibEMG's rest, sorted last
    ("No Movement", "rest"),
    ("Hand Close", "fist"),
    ("Radial-Deviation", "radial_deviation"),
    ("  wrist  flexion ", "flexion"),
    ("Neutral", "rest"),
    ("thumb_up2", "thumb_up2"),
    ("a" * MAX_NAME_LENGTH, "a" * MAX_NAME_LENGTH),
])
def test_friendly_names_canonicalise(raw, canonical):
    assert canonical_name(raw) == canonical


def test_every_canonical_name_obeys_the_rule():
    assert all(name_problem(g) is None for g in CANONICAL)
    assert check_names(CANONICAL, "here") == CANONICAL


@pytest.mark.parametrize("raw", [
    "", "   ", "_-_", 'fi"st', "fist\\", "fist*/", "fist??/", "fist\n#include <stdio.h>", "fist\r", "fist\t",
    "Fäust", "\u212aelvin", "fist\x00", "2fist", "fist!", "a" * (MAX_NAME_LENGTH + 1), "hand.open", "#error",
])
def test_hostile_names_are_refused_with_the_name_visible(raw):
    with pytest.raises(DataError) as err:
        canonical_name(raw, "rec.csv, line 7")
    message = str(err.value)
    assert message.startswith("rec.csv, line 7: gesture name ")
    assert repr(raw) in message and "\n" not in message


@given(hostile_text)
def test_an_accepted_name_is_always_safe_c_text(raw):
    try:
        name = canonical_name(raw)
    except DataError:
        return
    assert re.fullmatch(r"[a-z][a-z0-9_]*", name) and len(name) <= MAX_NAME_LENGTH


@pytest.mark.parametrize("names,words", [
    (("rest", "fist", "rest"), "listed twice"),
    (("rest", "neutral"), "same gesture as 'rest'"),
    (("rest", ""), "is empty"),
    (("rest", "Fist"), "'Fist'"),
    (("rest", 3), "not text"),
    ("rest", "must be a list"),
])
def test_model_name_lists_must_be_valid_and_distinct(names, words):
    with pytest.raises(DataError, match=re.escape(words)):
        check_names(names, "model.json")


@pytest.mark.parametrize("gestures", [("rest", 'fi"st'), ("rest", "rest"), ("rest", "neutral"), ("rest", "")])
def test_a_recording_built_in_code_obeys_the_rule_too(gestures):
    with pytest.raises(DataError, match=r"recording a\.csv: gesture name"):
        Recording(emg=np.zeros((2, 8)), labels=np.array([0, 1]), repetitions=np.zeros(2, dtype=int),
                  segments=np.zeros(2, dtype=int), sample_rate=200.0, gestures=gestures, sources=("a.csv",))


@pytest.mark.parametrize("text,words", [
    ("rest,neutral", "same gesture as 'rest'"),
    ("rest,fist,rest", "listed twice"),
    ("rest,,fist", "gesture 2 of 3 is empty"),
    ("rest,fist,", "gesture 3 of 3 is empty"),
    (" , ", "no gesture names"),
    ('rest,fi"st', "'fi\"st'"),
    ("rest,fist\n#error x", "control"),
])
def test_gesture_option_refuses_bad_lists(text, words):
    with pytest.raises(ParameterError) as err:
        parse_gesture_list(text)
    assert str(err.value).startswith("--gestures: ") and words in str(err.value)


def test_gesture_option_keeps_order_and_canonicalises():
    assert parse_gesture_list(" Rest , Hand Close,radial-dev") == ("rest", "fist", "radial_deviation")


# -- the filters ----------------------------------------------------------

def _compile_and_run(tmp: Path, source: str, *include_dirs: Path) -> bytes:
    (tmp / "main.c").write_text(source)
    exe = tmp / "main"
    flags = [f"-I{d}" for d in include_dirs]
    build = subprocess.run([CC, *CFLAGS, *flags, str(tmp / "main.c"), "-o", str(exe)],
                           capture_output=True, text=True, timeout=60)
    assert build.returncode == 0, build.stderr
    return subprocess.run([str(exe)], capture_output=True, timeout=60, check=True).stdout


def _printer(strings: list[str], comments: list[str]) -> str:
    """A C program printing each string (NUL-terminated); the comments sit between code lines."""
    lines = ["#include <stdio.h>", "static const char *const s[] = {"]
    for text in strings:
        lines.append(f"    {c_string(text)}, /* {c_comment(text)} */")
    lines.append("    0 };")
    for text in comments:
        lines.append(f"/* {c_comment(text)} */")
        lines.append(f"#define AFTER_COMMENT_{len(lines)} 1 /* {c_comment(text)} */")
    lines += ["int main(void) {",
              "    for (int i = 0; s[i]; i++) { fputs(s[i], stdout); fputc(0, stdout); }",
              "    return 0;", "}", ""]
    return "\n".join(lines)


def test_c_string_escapes():
    assert c_string('a"b\\c') == '"a\\"b\\\\c"'
    assert c_string("??/") == '"\\?\\?/"'
    assert c_string("\n1") == '"\\0121"'  # octal: three digits, so a digit after is not swallowed
    assert c_string("é") == '"\\303\\251"'
    with pytest.raises(ValueError):
        c_string("a\x00b")


@pytest.mark.parametrize("text", ["*/ int x; /*", "a??/", "x\\", "\n#error boom", "/*", "*", "/", "??????", "é*/"])
def test_c_comment_has_no_way_out(text):
    safe = c_comment(text)
    for bad in ("*/", "/*", "??", "\\", "\n", "\r"):
        assert bad not in f"/* {safe} */"[2:-2]
    assert safe.isascii() and safe.isprintable()
    assert not safe.startswith(("*", "/")) and not safe.endswith(("*", "/"))


@needs_cc
@settings(max_examples=25, deadline=None)
@given(st.lists(hostile_text.map(lambda s: s.replace("\x00", "")), min_size=1, max_size=4))
def test_hostile_strings_compile_with_werror_and_round_trip(texts):
    with tempfile.TemporaryDirectory() as tmp:
        out = _compile_and_run(Path(tmp), _printer(texts, texts))
    assert out == b"".join(t.encode("utf-8") + b"\0" for t in texts)


@needs_cc
def test_codegen_renders_any_name_only_through_the_filters(tmp_path):
    """A FixedModel that bypassed the rule (built in code) still gives C that
    compiles and whose name table is exactly the names."""
    # "rest" first: without a rest gesture the C fails -Wextra today (type-limits), an unrelated bug
    names = ("rest", 're"st', "a*/b\n#error boom\n/*", "??/", "Ω\\", "#include <nowhere.h>", "tail\\")
    model = make_model(gestures=names)
    fixed = dataclasses.replace(quantize(model), model_hash="*/ #error hash ??/")
    files = render(fixed)
    gen = tmp_path / "gen"
    gen.mkdir()
    for name, text in files.items():
        (gen / name).write_text(text)
    source = ('#include <stdio.h>\n#include "myogen.c"\nint main(void) {\n'
              "    for (int i = 0; i < MYOGEN_GESTURES; i++) { fputs(myogen_gesture_names[i], stdout); "
              "fputc(0, stdout); }\n    return 0;\n}\n")
    out = _compile_and_run(tmp_path, source, gen)
    assert out == b"".join(n.encode() + b"\0" for n in names)


def test_templates_render_text_only_through_the_filters():
    """Every template expression that prints a name, the hash, the version,
    the metric or the normalisation ends in c_string or c_comment."""
    fields = r"m\.(?:gestures|model_hash|myogen_version|metric|normalization|notes)"
    unfiltered = []
    for template in sorted(data_dir("templates").glob("*.j2")):
        text = template.read_text()
        loop_vars = re.findall(r"\{%-?\s*for\s+(\w+)\s+in\s+" + fields, text)  # {% for g in m.gestures %}
        text_fields = re.compile(r"\b(?:" + "|".join([fields, *loop_vars]) + r")\b")
        for expr in re.findall(r"\{\{(.*?)\}\}", text, flags=re.S):
            if text_fields.search(expr) and not re.search(r"\|\s*(c_string|c_comment|c_enumerator\([\w.]+\))\s*$", expr.strip()):
                unfiltered.append(f"{template.name}: {{{{{expr}}}}}")
    assert not unfiltered, unfiltered


# -- hostile names end to end: train -> generate -> compile ------------------

def _write_csv(path: Path, labels: tuple[str, str], per: int = 160, reps: int = 2) -> Path:
    rng = np.random.default_rng(0)
    rows = ["c0,c1,c2,c3,c4,c5,c6,c7,label,repetition"]
    for rep in range(reps):
        for label, amp in zip(labels, (3, 60)):
            for _ in range(per):
                rows.append(",".join(str(v) for v in rng.integers(-amp, amp + 1, 8)) + f",{label},{rep}")
    path.write_text("\n".join(rows) + "\n", encoding="utf-8")
    return path


def _write_npz(path: Path, names: list[str], per: int = 320, reps: int = 2) -> Path:
    rng = np.random.default_rng(1)
    labels = np.repeat(np.tile(np.arange(2), reps), per)
    amp = np.where(labels == 0, 3, 60)[:, None]
    np.savez_compressed(
        path, format_version=np.array(1), sample_rate=np.array(200.0),
        emg=(rng.integers(-60, 61, (len(labels), 8)) * amp // 60).astype(np.int8),
        labels=labels.astype(np.int8), repetitions=np.repeat(np.arange(reps), 2 * per).astype(np.int8),
        segments=np.zeros(len(labels), dtype=np.int8), gestures=np.array(names, dtype=str),
        sources=np.array([], dtype=str))
    return path


def _accepted(entry: str, name: str) -> tuple[str, ...] | None:
    """The gesture list myogen must train on, or None if it must refuse."""
    try:
        if entry == "label":
            if len(f"x{name}x".splitlines()) > 1:
                return None  # the label breaks its line: malformed lines
            names = ("rest", canonical_name(name.strip()))
        elif entry == "gestures":
            names = parse_gesture_list(f"rest,{name}")
        else:
            names = check_names([canonical_name(str(g)) for g in np.array(["rest", name], dtype=str)], "npz")
    except MyogenError:
        return None
    return names if len(names) == 2 and names[1] != "rest" else None


@needs_cc
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(entry=st.sampled_from(["label", "gestures", "npz"]), name=hostile_text)
@example(entry="label", name="Hand Open").via("friendly")
@example(entry="gestures", name="radial-dev").via("friendly")
@example(entry="npz", name="z_thumb").via("friendly")
@example(entry="label", name='fi"st*/').via("hostile")
@example(entry="gestures", name="fist\n#include <stdio.h>").via("hostile")
@example(entry="npz", name="fist??/").via("hostile")
def test_hostile_names_end_to_end(entry, name):
    expected = _accepted(entry, name)
    event("accepted" if expected else "refused")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        args = []
        if entry == "label":
            source = _write_csv(tmp / "rec.csv", ("rest", name))
        elif entry == "gestures":
            source = _write_csv(tmp / "rec.csv", ("0", "1"))
            args = ["--gestures", f"rest,{name}"]
        else:
            source = _write_npz(tmp / "rec.npz", ["rest", name])
        result = run_cli("train", source, "--out", tmp / "m", *args, "--no-firmware", "--no-cv", "--quiet",
                         "--iterations", "3")
        assert "Traceback" not in result.output, result.output
        if expected is None:
            assert result.exit_code == 2, result.output
            assert len(error_lines(result.output)) == 1, result.output
            assert not (tmp / "m").exists()
            return
        assert result.exit_code == 0, result.output
        assert tuple(json.loads((tmp / "m" / "model.json").read_text())["gestures"]) == expected
        generated = run_cli("generate", tmp / "m", "--out", tmp / "gen")
        assert generated.exit_code == 0, generated.output
        source = ('#include <stdio.h>\n#include "myogen.c"\nint main(void) {\n'
                  "    for (int i = 0; i < MYOGEN_GESTURES; i++) { fputs(myogen_gesture_names[i], stdout); "
                  "fputc(0, stdout); }\n    return 0;\n}\n")
        out = _compile_and_run(tmp, source, tmp / "gen")
    assert out == b"".join(n.encode() + b"\0" for n in expected)
