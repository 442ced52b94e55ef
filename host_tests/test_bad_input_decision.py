"""Bad-input catalogue, the rest decision's options: --rule, --max-false-activation, --rest-prototypes.

Each refused value gets one error line naming the option and the value (and
the limit), exit 2, before the recording is read, and nothing on disk
(``--out`` / ``--json`` do not exist afterwards, their parent is unchanged).
"""

from __future__ import annotations

import pytest

from badinput import assert_refused, run_cli, snapshot
from myogen.limits import MAX_FALSE_ACTIVATION, MAX_REST_PROTOTYPES

# (id, options, words the error line must contain)
CASES = [
    ("rule-unknown", ["--rule", "vote"], ["--rule", "vote", "per_gesture"]),
    ("max-false-activation-zero", ["--max-false-activation", "0"],
     ["--max-false-activation", "0", f"{MAX_FALSE_ACTIVATION:g}"]),
    ("max-false-activation-negative", ["--max-false-activation", "-0.01"], ["--max-false-activation", "-0.01"]),
    ("max-false-activation-above-half", ["--max-false-activation", "0.6"],
     ["--max-false-activation", "0.6", f"{MAX_FALSE_ACTIVATION:g}"]),
    ("max-false-activation-percent", ["--max-false-activation", "2"], ["--max-false-activation", "2"]),
    ("max-false-activation-nan", ["--max-false-activation", "nan"], ["--max-false-activation", "nan"]),
    ("max-false-activation-inf", ["--max-false-activation", "inf"], ["--max-false-activation", "inf"]),
    ("max-false-activation-text", ["--max-false-activation", "2%"], ["--max-false-activation", "2%"]),
    ("rest-prototypes-zero", ["--rest-prototypes", "0"], ["--rest-prototypes", "0", str(MAX_REST_PROTOTYPES)]),
    ("rest-prototypes-negative", ["--rest-prototypes", "-3"], ["--rest-prototypes", "-3"]),
    ("rest-prototypes-above-limit", ["--rest-prototypes", str(MAX_REST_PROTOTYPES + 1)],
     ["--rest-prototypes", str(MAX_REST_PROTOTYPES + 1), str(MAX_REST_PROTOTYPES)]),
    ("rest-prototypes-fraction", ["--rest-prototypes", "2.5"], ["--rest-prototypes", "2.5"]),
    ("rule-rest-prototypes-with-one", ["--rule", "rest_prototypes", "--rest-prototypes", "1"],
     ["--rule rest_prototypes", "--rest-prototypes", "1"]),
]


def _never_read(monkeypatch):
    import myogen.importers as importers

    def never(*a, **k):
        raise AssertionError("the data was read before the option was checked")

    monkeypatch.setattr(importers, "load_sources", never)


@pytest.mark.parametrize("options,words", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_train_refuses_before_reading_data(tmp_path, monkeypatch, options, words):
    _never_read(monkeypatch)
    out = tmp_path / "model"
    before = snapshot(tmp_path)
    result = run_cli("train", "--out", out, "--no-firmware", "--quiet", *options)
    assert_refused(result, *words, before=before, after=snapshot(tmp_path))
    assert not out.exists()


@pytest.mark.parametrize("options,words", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_evaluate_refuses_and_writes_no_json(tmp_path, monkeypatch, options, words):
    _never_read(monkeypatch)
    js = tmp_path / "r.json"
    before = snapshot(tmp_path)
    result = run_cli("evaluate", "--json", js, "--quiet", *options)
    assert_refused(result, *words, before=before, after=snapshot(tmp_path))
    assert not js.exists()


def test_help_explains_the_trade_off_and_cites_the_study():
    from myogen.pipeline import TrainingConfig

    text = " ".join(run_cli("train", "--help").output.split())
    for option in ("--rule", "--max-false-activation", "--rest-prototypes"):
        assert option in text
    assert text.replace(" ", "").count("docs/rest-decision.md") >= 3  # click may wrap at its hyphen
    # the defaults the help states are TrainingConfig's (declared once there)
    t = TrainingConfig()
    assert f"Default: {t.rule}." in text
    assert f"Default: {t.max_false_activation:g}." in text
    assert f"Default: {t.rest_prototypes}." in text
