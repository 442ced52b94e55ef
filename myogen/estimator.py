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
    """``predict`` (or similar) was called before ``fit``."""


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
            raise NotFittedError(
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


def check_X(X, name: str = "X", n_features: int | None = None) -> np.ndarray:
    """A finite 2-D float64 array (a new array only when a conversion is needed)."""
    try:
        arr = np.asarray(X, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise DataError(f"{name} must be a numeric array: {exc}") from None
    if arr.ndim != 2:
        raise DataError(f"{name} must be 2-D (samples x features), got shape {arr.shape}")
    if arr.shape[0] == 0 or arr.shape[1] == 0:
        raise DataError(f"{name} is empty (shape {arr.shape})")
    if not np.all(np.isfinite(arr)):
        raise DataError(f"{name} contains NaN or infinite values")
    if n_features is not None and arr.shape[1] != n_features:
        raise DataError(
            f"{name} has {arr.shape[1]} features, the estimator was fitted with {n_features}"
        )
    return arr


def check_labels(y, n_samples: int, name: str = "y") -> np.ndarray:
    """A 1-D int64 label array of length ``n_samples`` (integer-valued input only)."""
    arr = np.asarray(y)
    if arr.ndim != 1:
        raise DataError(f"{name} must be 1-D, got shape {arr.shape}")
    if arr.shape[0] != n_samples:
        raise DataError(f"{name} has {arr.shape[0]} labels for {n_samples} samples")
    if arr.dtype.kind in "iub":
        return arr.astype(np.int64, copy=False)
    if arr.dtype.kind == "f" and np.all(np.isfinite(arr)) and np.all(arr == np.round(arr)):
        return arr.astype(np.int64)
    raise DataError(f"{name} must hold integer class labels (got dtype {arr.dtype})")
