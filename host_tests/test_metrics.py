"""Offline metrics on hand-made label sequences."""

import numpy as np
import pytest

from myogen.errors import DataError
from myogen.metrics import (accuracy, active_error, balanced_accuracy, change_rate,
                            confusion_matrix, instability, offline_metrics)

# LibEMG's own docstring example (OfflineMetrics.extract_offline_metrics), null label 2
LIBEMG_TRUE = np.array([1, 1, 1, 2, 2, 2, 3, 3, 3, 4, 4, 4])
LIBEMG_PRED = np.array([1, 1, 2, 2, 2, 1, 3, 3, 3, 4, 1, 4])


def test_accuracy():
    assert accuracy([0, 1, 2, 2], [0, 1, 1, 2]) == 0.75
    assert accuracy(LIBEMG_TRUE, LIBEMG_PRED) == 9 / 12
    assert accuracy([3, 3], [3, 3]) == 1.0


def test_balanced_accuracy_averages_recall_over_true_classes():
    # class 0: 3/3, class 1: 0/1 -> 0.5 (plain accuracy 0.75)
    assert balanced_accuracy([0, 0, 0, 1], [0, 0, 0, 0]) == 0.5
    # class 5 appears only among predictions: not averaged over
    assert balanced_accuracy([0, 0, 1, 1], [0, 5, 1, 1]) == pytest.approx((0.5 + 1.0) / 2)


def test_confusion_matrix():
    C = confusion_matrix([0, 0, 1, 2, 2, 2], [0, 1, 1, 2, 0, 2], n_classes=4)
    assert C.tolist() == [[1, 1, 0, 0], [0, 1, 0, 0], [1, 0, 2, 0], [0, 0, 0, 0]]
    assert C.sum() == 6
    assert confusion_matrix([1, 0], [1, 1]).tolist() == [[0, 1], [0, 1]]
    with pytest.raises(DataError):
        confusion_matrix([0, 3], [0, 1], n_classes=3)


def test_active_error_libemg_definition():
    # frames predicted as the null class 2 (indices 2, 3, 4) are left out; of the other 9,
    # two are wrong (true 2 -> 1, true 4 -> 1)
    assert active_error(LIBEMG_TRUE, LIBEMG_PRED, rest_class=2) == pytest.approx(2 / 9)
    # a rest frame predicted as a gesture is an active error; a gesture predicted as rest is not
    assert active_error([0, 0, 1, 1], [1, 0, 0, 1], rest_class=0) == 0.5
    assert active_error([1, 1], [0, 0], rest_class=0) == 0.0  # nothing predicted active


def test_instability_libemg_definition():
    # 6 prediction changes, 3 true changes, 12 frames: (6 - 3) / 12
    assert instability(LIBEMG_TRUE, LIBEMG_PRED) == 0.25
    assert instability(LIBEMG_TRUE, LIBEMG_TRUE) == 0.0
    # fewer changes than the truth: floored at 0, never negative
    assert instability([0, 1, 0, 1], [0, 0, 0, 0]) == 0.0
    assert instability([0, 0, 0, 0], [0, 1, 0, 1]) == 0.75


def test_change_rate():
    assert change_rate([0, 0, 1, 1, 0]) == 0.5  # 2 changes over 4 transitions
    assert change_rate([2]) == 0.0
    assert change_rate([1, 2, 1]) == 1.0


def test_summary_and_errors():
    m = offline_metrics(LIBEMG_TRUE, LIBEMG_PRED, n_classes=5, rest_class=2)
    assert m["accuracy"] == 0.75 and m["instability"] == 0.25
    assert m["active_error"] == pytest.approx(2 / 9)
    assert m["confusion"].shape == (5, 5) and m["confusion"][4, 1] == 1
    assert "active_error" not in offline_metrics([0, 1], [0, 1])
    with pytest.raises(DataError):
        accuracy([0, 1], [0])
    with pytest.raises(DataError):
        accuracy([], [])


# -- rest-decision metrics (issue 7) ------------------------------------------------------
def test_false_activation_counts_rest_frames_predicted_active():
    from myogen.metrics import false_activation

    # rest = 0: four rest frames, one predicted 2 -> 1/4; gesture frames do not count
    assert false_activation([0, 0, 0, 0, 1, 2], [0, 2, 0, 0, 0, 1], rest_class=0) == 0.25
    # rest at another index
    assert false_activation([3, 3, 1], [1, 1, 1], rest_class=3) == 1.0
    assert false_activation([0, 0, 1], [0, 0, 0], rest_class=0) == 0.0


def test_gesture_accuracy_counts_rejected_gestures_as_wrong():
    from myogen.metrics import gesture_accuracy

    # gesture frames: 1->1 right, 1->0 rejected, 2->1 confused, 2->2 right -> 2/4
    assert gesture_accuracy([0, 1, 1, 2, 2], [1, 1, 0, 1, 2], rest_class=0) == 0.5


def test_rest_metrics_need_the_frames_they_measure():
    from myogen.metrics import false_activation, gesture_accuracy

    with pytest.raises(DataError, match="no rest frames"):
        false_activation([1, 2], [1, 2], rest_class=0)
    with pytest.raises(DataError, match="no gesture"):
        gesture_accuracy([0, 0], [0, 1], rest_class=0)
