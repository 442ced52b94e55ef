"""Bad-input catalogue, the CMake path commands: ``myogen cmake-dir`` and
``myogen include-dir`` take no arguments and no options; anything given is
refused with one line naming it, exit 2, and nothing written.

(A CMake project that points MYOGEN_GENERATED_DIR at nothing, or at a
directory that is not a generated one, is refused by CMake itself; see
test_cmake_integration.py.)
"""

from __future__ import annotations

import os

import pytest

from badinput import assert_refused, run_cli, snapshot

CASES = [
    ("cmake-dir-extra-argument", ["cmake-dir", "model/generated"],
     ["unexpected extra argument", "model/generated", "myogen cmake-dir --help"]),
    ("cmake-dir-unknown-option", ["cmake-dir", "--out", "{t}/x"], ["no such option", "--out"]),
    ("include-dir-extra-argument", ["include-dir", "model/generated"],
     ["unexpected extra argument", "model/generated", "myogen include-dir --help"]),
    ("include-dir-unknown-option", ["include-dir", "--board", "mk22"], ["no such option", "--board"]),
]


@pytest.mark.parametrize("args,words", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_path_commands_take_nothing(tmp_path, monkeypatch, args, words):
    monkeypatch.chdir(tmp_path)  # a relative name given would be resolved here: nothing may appear
    before = snapshot(tmp_path)
    result = run_cli(*[a.format(t=tmp_path) for a in args])
    assert "Usage:" not in result.output
    assert_refused(result, *words, before=before, after=snapshot(tmp_path))
    assert os.listdir(tmp_path) == []
