"""Leave-one-repetition-out folds keep repetitions apart; reduction sees training folds only."""

import numpy as np
import pytest

from myogen.crossval import (cross_val_accuracy, cross_val_predict, fold_ids,
                             leave_one_repetition_out)
from myogen.errors import DataError
from myogen.estimator import BaseEstimator
from myogen.reduction import DSM


def test_one_fold_per_repetition_sorted():
    reps = np.array([5, 3, 5, 9, 3, 3, 9])
    folds = leave_one_repetition_out(reps)
    assert len(folds) == 3
    assert [sorted(set(reps[test])) for _, test in folds] == [[3], [5], [9]]
    assert [test.tolist() for _, test in folds] == [[1, 4, 5], [0, 2], [3, 6]]
    for train, test in folds:
        assert set(reps[train]).isdisjoint(set(reps[test]))  # no test repetition in train
        assert np.array_equal(np.sort(np.r_[train, test]), np.arange(len(reps)))
    assert fold_ids(reps).tolist() == [1, 0, 1, 2, 0, 0, 2]


def test_needs_two_repetitions():
    with pytest.raises(DataError, match="2 distinct repetitions"):
        leave_one_repetition_out([4, 4, 4])
    with pytest.raises(DataError):
        leave_one_repetition_out(np.zeros((2, 2)))


class _Spy(BaseEstimator):
    """Records the rows it is fitted on (X holds the row index)."""

    seen: list = []

    def __init__(self, tag=0):
        self.tag = tag

    def fit(self, X, y):
        _Spy.seen.append(np.asarray(X)[:, 0].astype(int).tolist())
        self.label_ = int(np.bincount(y).argmax())
        return self

    def predict(self, X):
        return np.full(len(X), self.label_)


def test_cross_val_fits_on_training_rows_only():
    reps = np.array([0, 0, 1, 1, 2, 2, 2])
    X = np.arange(7.0)[:, None]
    y = np.array([1, 1, 0, 0, 1, 0, 0])
    _Spy.seen = []
    pred = cross_val_predict(_Spy(), X, y, reps)
    assert _Spy.seen == [[2, 3, 4, 5, 6], [0, 1, 4, 5, 6], [0, 1, 2, 3]]
    assert pred.tolist() == [0, 0, 1, 1, 0, 0, 0]  # majority of the *other* repetitions


def test_cross_val_with_dsm():
    rng = np.random.default_rng(0)
    reps = np.repeat(np.arange(4), 60)
    y = np.tile(np.repeat(np.arange(3), 20), 4)
    X = np.array([[0, 0], [5, 0], [0, 5]])[y] + 0.5 * rng.normal(size=(240, 2))
    mean, per_fold = cross_val_accuracy(DSM(iterations=5), X, y, reps)
    assert per_fold.shape == (4,) and mean == 1.0
    np.testing.assert_array_equal(cross_val_predict(DSM(iterations=5), X, y, reps), y)


def test_repetition_folds_accept_gaps_and_name_empty_blocks():
    from myogen.crossval import repetition_folds

    reps = np.array([7, 7, 2, 2, 9])
    folds = repetition_folds(reps, values=[2, 5, 7, 9])
    assert [r for r, _, _ in folds] == [2, 5, 7, 9]  # sorted values, gaps kept as they are
    by_rep = {r: (tr.tolist(), te.tolist()) for r, tr, te in folds}
    assert by_rep[5] == ([0, 1, 2, 3, 4], [])  # recorded, but nothing left: an empty test block
    assert by_rep[7] == ([2, 3, 4], [0, 1])
    assert repetition_folds(np.array([4, 4]))[0][1].size == 0  # one repetition: nothing to train on
