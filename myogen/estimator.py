"""A small base class for the scikit-learn estimator protocol, without scikit-learn.

Estimators take plain keyword parameters in ``__init__`` and store them
unchanged under the same names; ``fit(X, y)`` validates them, learns, sets
attributes whose names end in ``_`` and returns ``self``. That is all
:func:`get_params` / :func:`set_params` / :func:`clone` need, so myogen's
estimators can be dropped into scikit-learn pipelines and grid searches
(scikit-learn itself is never imported here).
"""

from __future__ import annotations

import inspect
import sys
from typing import Any

import numpy as np

from .errors import DataError


class NotFittedError(ValueError, AttributeError):
    """``predict`` (or similar) was called before ``fit``.

    Both a ValueError and an AttributeError, like scikit-learn's own
    ``NotFittedError``, so code catching either works. When scikit-learn is
    loaded (it checks for its own class), the error raised is also an instance
    of ``sklearn.exceptions.NotFittedError``: see :func:`not_fitted_error`.
    """


_not_fitted_classes: dict = {}


def not_fitted_error(message: str) -> NotFittedError:
    """A :class:`NotFittedError`; also scikit-learn's, when scikit-learn is loaded.

    scikit-learn (>= 1.8) recognises an unfitted estimator only by its own
    exception class. Only scikit-learn's callers can need that, and then it is
    imported already: it is looked up in ``sys.modules``, never imported here.
    """
    exceptions = sys.modules.get("sklearn.exceptions")
    theirs = getattr(exceptions, "NotFittedError", None)
    if theirs is None or issubclass(NotFittedError, theirs):
        return NotFittedError(message)
    cls = _not_fitted_classes.get(theirs)
    if cls is None:
        cls = type("NotFittedError", (NotFittedError, theirs), {"__module__": __name__})
        _not_fitted_classes[theirs] = cls
    return cls(message)


class DataTypeError(DataError, TypeError):
    """An array holding values that are not numbers (a TypeError too, as numpy raises)."""


class BaseEstimator:
    """``get_params`` / ``set_params`` / ``__repr__`` from the ``__init__`` signature."""

    @classmethod
    def _get_param_names(cls) -> list[str]:
        init = cls.__init__
        if init is object.__init__:
            return []
        params = []
        for p in inspect.signature(init).parameters.values():
            if p.name == "self":
                continue
            if p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
                raise TypeError(f"{cls.__name__}.__init__ must take explicit keyword parameters")
            params.append(p.name)
        return sorted(params)

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """The constructor parameters and their current values."""
        out: dict[str, Any] = {}
        for name in self._get_param_names():
            value = getattr(self, name)
            if deep and hasattr(value, "get_params") and not isinstance(value, type):
                for k, v in value.get_params(deep=True).items():
                    out[f"{name}__{k}"] = v
            out[name] = value
        return out

    def set_params(self, **params: Any) -> "BaseEstimator":
        """Set constructor parameters (``name`` or ``name__sub`` for nested ones)."""
        valid = set(self._get_param_names())
        nested: dict[str, dict[str, Any]] = {}
        for key, value in params.items():
            name, sep, sub = key.partition("__")
            if name not in valid:
                raise ValueError(
                    f"invalid parameter {name!r} for {type(self).__name__}; "
                    f"valid parameters: {sorted(valid)}"
                )
            if sep:
                nested.setdefault(name, {})[sub] = value
            else:
                setattr(self, name, value)
        for name, sub_params in nested.items():
            getattr(self, name).set_params(**sub_params)
        return self

    def __repr__(self) -> str:
        # Like scikit-learn: only the parameters that differ from the defaults.
        sig = inspect.signature(type(self).__init__)
        parts = []
        for name in self._get_param_names():
            value = getattr(self, name, None)
            default = sig.parameters[name].default
            try:
                same = default is not inspect.Parameter.empty and bool(value == default)
            except Exception:  # arrays and other odd values
                same = False
            if not same:
                parts.append(f"{name}={value!r}")
        return f"{type(self).__name__}({', '.join(parts)})"

    def __sklearn_tags__(self):
        """Estimator tags, which scikit-learn >= 1.6 asks every estimator for.

        Only scikit-learn calls this, so it is loaded already; nothing is imported
        here (``sys.modules`` lookup), and without scikit-learn there are no tags.
        """
        utils = sys.modules.get("sklearn.utils")
        if utils is None or not hasattr(utils, "Tags"):
            raise AttributeError("__sklearn_tags__ (scikit-learn >= 1.6 is not loaded)")
        classifier = getattr(self, "_estimator_type", None) == "classifier"
        return utils.Tags(
            estimator_type="classifier" if classifier else None,
            target_tags=utils.TargetTags(required=True),
            classifier_tags=utils.ClassifierTags() if classifier else None,
        )

    def _check_fitted(self, attribute: str) -> None:
        if not hasattr(self, attribute):
            raise not_fitted_error(
                f"this {type(self).__name__} is not fitted yet; call fit(X, y) first"
            )


class ClassifierMixin:
    """``score(X, y)`` = accuracy, as scikit-learn's classifiers define it."""

    _estimator_type = "classifier"

    def score(self, X, y) -> float:
        y = np.asarray(y)
        return float(np.mean(self.predict(X) == y))


def clone(estimator: BaseEstimator) -> BaseEstimator:
    """A new, unfitted estimator with the same parameters."""
    params = estimator.get_params(deep=False)
    return type(estimator)(
        **{k: (clone(v) if isinstance(v, BaseEstimator) else v) for k, v in params.items()}
    )


# --- input validation shared by the estimators -------------------------------------
#
# Messages name the estimator's parameter or argument (``X``, ``y``, ``k``), never a
# CLI flag: the CLI checks its options before any estimator sees them. Some phrases
# ("is expecting N features as input", "Unknown label type", "sparse") are the ones
# scikit-learn's estimator checks look for, so they are worded the same way.


def _is_sparse(X) -> bool:
    # scipy.sparse matrices and arrays, without importing scipy
    return type(X).__module__.startswith("scipy.sparse")


def check_X(X, name: str = "X", n_features: int | None = None, estimator: str | None = None) -> np.ndarray:
    """A finite 2-D float64 array (a new array only when a conversion is needed)."""
    if _is_sparse(X):
        raise DataError(f"{name} is a sparse matrix; sparse input is not supported, pass a dense array")
    try:
        arr = np.asarray(X)
        if arr.dtype.kind == "c":
            raise DataError(f"{name} holds complex numbers: Complex data not supported, pass real values")
        arr = arr.astype(np.float64, copy=False)
    except TypeError as exc:
        raise DataTypeError(f"{name} must be a numeric array: {exc}") from None
    except DataError:
        raise
    except ValueError as exc:
        raise DataError(f"{name} must be a numeric array: {exc}") from None
    if arr.ndim != 2:
        raise DataError(f"{name} must be 2-D (samples x features), got shape {arr.shape}; Reshape your data "
                        "(one row per sample)")
    if arr.shape[0] == 0 or arr.shape[1] == 0:
        raise DataError(f"{name} is empty: {arr.shape[0]} sample(s) and {arr.shape[1]} feature(s) "
                        f"(shape={arr.shape}) while a minimum of 1 is required.")
    if not np.all(np.isfinite(arr)):
        raise DataError(f"{name} contains NaN or infinite values")
    if n_features is not None and arr.shape[1] != n_features:
        raise DataError(
            f"{name} has {arr.shape[1]} features, but {estimator or 'the estimator'} is expecting "
            f"{n_features} features as input"
        )
    return arr


def check_labels(y, n_samples: int, name: str = "y", estimator: str | None = None) -> np.ndarray:
    """A 1-D array of class labels of length ``n_samples``: integers or strings.

    Integer-valued floats become int64 (as before); other floats are refused,
    as are NaN, None and mixtures of strings and numbers.
    """
    if y is None:
        raise DataError(f"{estimator or 'this estimator'} requires y to be passed, but the target y is None")
    arr = np.asarray(y)
    if arr.ndim != 1:
        raise DataError(f"{name} must be 1-D, got shape {arr.shape}")
    if arr.shape[0] != n_samples:
        raise DataError(f"{name} has {arr.shape[0]} labels for {n_samples} samples")
    if arr.dtype.kind in "iub":
        return arr.astype(np.int64, copy=False)
    if arr.dtype.kind in "US":
        return arr
    if arr.dtype.kind == "f":
        if not np.all(np.isfinite(arr)):
            raise DataError(f"Input {name} contains NaN or infinite values")
        if np.all(arr == np.round(arr)):
            return arr.astype(np.int64)
        raise DataError(f"Unknown label type: continuous ({name} must hold class labels: integers or strings)")
    if arr.dtype.kind == "O":
        values = arr.tolist()
        if all(isinstance(v, str) for v in values):
            return arr.astype(str)
        if all(isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)) for v in values):
            return arr.astype(np.int64)
        kinds = sorted({type(v).__name__ for v in values})
        raise DataError(f"Unknown label type: {name} must hold integers or strings, not {', '.join(kinds)}")
    raise DataError(f"Unknown label type: {name} must hold class labels (integers or strings), got dtype {arr.dtype}")


def check_int_labels(y, n_samples: int, name: str = "y") -> np.ndarray:
    """Class indices: int64 labels (the sweeps count classes 0 .. C-1)."""
    arr = check_labels(y, n_samples, name)
    if arr.dtype.kind != "i":
        raise DataError(f"{name} must hold integer class indices 0 .. n_classes-1 (got dtype {arr.dtype})")
    return arr
