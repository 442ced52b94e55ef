"""Bad-input catalogue, ``--cv`` (train and evaluate).

``--cv source`` holds out one input source per fold: with a single source
(or none, the bundled demo) there is nothing to hold out, and it is refused
before anything is read or written. Every case: exit 2, one error line
naming the option and the value, nothing on disk changed.
"""

from __future__ import annotations

import pytest

from badinput import assert_refused, run_cli, snapshot
from myogen.importers import save_npz

from synthetic_sessions import make_recording


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    root = tmp_path_factory.mktemp("cvbad")
    return root, [save_npz(make_recording(seed=s, repetitions=2), root / f"{n}.npz") for s, n in ((1, "a"), (2, "b"))]


CASES = {
    # id: (command line after the sources are put in, words the error names)
    "cv-source-one-source": (lambda a, b, out: ["evaluate", a, "--cv", "source", "--json", out / "r.json"],
                             ("--cv source", "at least 2 SOURCES", "got 1: a.npz")),
    "cv-source-demo": (lambda a, b, out: ["train", "--cv", "source", "--out", out / "model"],
                       ("--cv source", "at least 2 SOURCES", "demo.npz")),
    "cv-source-train-one": (lambda a, b, out: ["train", b, "--cv", "source", "--out", out / "model"],
                            ("--cv source", "got 1: b.npz")),
    "cv-unknown": (lambda a, b, out: ["evaluate", a, b, "--cv", "session"], ("--cv", "session")),
    "cv-source-across": (lambda a, b, out: ["evaluate", "--train", a, "--test", b, "--cv", "source"],
                         ("--cv source", "--train/--test")),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_cv_refused(case, sources, tmp_path):
    root, (a, b) = sources
    args, words = CASES[case]
    before = snapshot(root, tmp_path)
    result = run_cli(*args(a, b, tmp_path))
    assert_refused(result, *words, before=before, after=snapshot(root, tmp_path))
