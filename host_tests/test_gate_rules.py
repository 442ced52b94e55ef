"""The learned rest decision in float: RestGate's rule and thresholds, its model.json form and
:meth:`RestGate.decide` (docs/architecture.md, "The firmware's semantics", steps 3 and 6b), hand-checkable."""

from __future__ import annotations

import json

import numpy as np
import pytest

from myogen.errors import DataError, ParameterError
from myogen.model import Model
from myogen.proportional import RestGate
from synthetic import make_model

MAGS = (1.0, 3.0, 4.0, 5.0)


def _gate(**kw):
    return RestGate(2.5, 5.0, 0, 1.0, MAGS, **kw)


def test_old_gate_reads_as_gain_and_writes_as_before():
    gate = _gate()
    d = gate.to_dict()
    assert "rule" not in d and "thresholds" not in d  # model.json (and the model id) as before
    back = RestGate.from_dict(json.loads(json.dumps(d)), n_gestures=4)
    assert back == gate and back.rule == "gain" and back.thresholds is None
    assert back.gesture_thresholds == (0.0, 2.5, 2.5, 2.5) and back.floor == 2.5


def test_learned_gate_round_trips():
    gate = _gate(rule="per_gesture", thresholds=(0.0, 2.0, 3.0, 0.5))
    d = json.loads(json.dumps(gate.to_dict()))
    assert d["rule"] == "per_gesture" and d["thresholds"] == [0.0, 2.0, 3.0, 0.5]
    assert RestGate.from_dict(d, n_gestures=4) == gate
    assert gate.floor == 0.5 and gate.threshold == 2.5 and gate.offset == 0.5  # m0 stays g t0 / v


@pytest.mark.parametrize("field, value, words", [
    ("rule", "magic", ["gate.rule", "one of"]),
    ("rule", 3, ["gate.rule", "string"]),
    ("thresholds", [0.0, 1.0], ["gate.thresholds", "4 entries"]),
    ("thresholds", [0.0, 1.0, -1.0, 2.0], ["gate.thresholds[2]", "at least 0"]),
    ("thresholds", [0.0, 1.0, float("nan"), 2.0], ["gate.thresholds[2]", "finite"]),
    ("thresholds", "high", ["gate.thresholds", "array"]),
])
def test_bad_stored_fields_are_refused(field, value, words):
    d = _gate(rule="per_gesture", thresholds=(0.0, 2.0, 3.0, 0.5)).to_dict()
    d[field] = value
    with pytest.raises(DataError) as err:
        RestGate.from_dict(d, "m.json", n_gestures=4)
    assert all(w in str(err.value) for w in words), str(err.value)


def test_constructor_checks_rule_and_thresholds():
    with pytest.raises(ParameterError, match="one threshold per gesture"):
        _gate(thresholds=(1.0,))
    with pytest.raises(ParameterError, match="rule"):
        _gate(rule="nope")


def test_decide_every_branch():
    gate = _gate(rule="per_gesture", thresholds=(0.0, 2.0, 3.0, 4.0))  # floor 2
    mag = np.array([1.9, 1.9, 2.5, 2.5, 3.0, 3.9, 4.0, 2.0])
    win = np.array([1, 0, 0, 2, 2, 3, 3, 1])
    gesture, rejected = gate.decide(mag, win)
    # below the floor (rest winner too), rest winner, below own, at own, below own, at own, at the floor
    assert gesture.tolist() == [0, 0, 0, 0, 2, 0, 3, 1]
    assert rejected.tolist() == [True, True, False, True, False, True, False, False]


def test_all_zero_thresholds_disable_the_gate():
    gate = _gate(rule="rest_prototypes", thresholds=(5.0, 0.0, 0.0, 0.0))  # rest's entry is ignored
    assert not gate.enabled and gate.floor == 0.0
    gesture, rejected = gate.decide(np.array([-1.0, 0.0]), np.array([1, 0]))
    assert gesture.tolist() == [1, 0] and not rejected.any()


def test_gain_rule_decides_as_the_paper_gate():
    """Thresholds equal to g t0 everywhere give the paper gate's decisions, frame by frame."""
    model = make_model(seed=3, n_prototypes=12)
    rng = np.random.default_rng(0)
    env = rng.uniform(0, 20, (4000, model.channels))
    t = model.gate.threshold
    explicit = Model(**{**model.__dict__, "gate": RestGate(
        **{**model.gate.__dict__, "thresholds": (0.0,) + (t,) * (len(model.gestures) - 1)})})
    g0, s0 = model.predict_envelope(env)
    g1, s1 = explicit.predict_envelope(env)
    assert np.array_equal(g0, g1) and np.array_equal(s0, s1)
    mag = env.mean(axis=1)
    assert np.all(g0[mag < t] == 0) and (mag < t).any() and (g0[mag >= t] != 0).any()
