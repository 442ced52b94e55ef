"""Shared fixtures for the host tests."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent


def _shared_datasets_location() -> Path:
    env = os.environ.get("MYOGEN_SHARED_DATASETS")
    return Path(env) if env else REPO_ROOT.parent / "shared" / "datasets"


def shared_datasets_or_none() -> Path | None:
    """The shared datasets folder, or None when absent (for parametrising at collection)."""
    location = _shared_datasets_location()
    return location if location.is_dir() else None


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """The repository checkout the tests run from."""
    return REPO_ROOT


@pytest.fixture(scope="session")
def shared_datasets() -> Path:
    """The read-only real recordings (``../shared/datasets`` or $MYOGEN_SHARED_DATASETS)."""
    location = _shared_datasets_location()
    if not location.is_dir():
        pytest.skip(
            f"real Myo datasets not found at {location} "
            "(set MYOGEN_SHARED_DATASETS to the folder holding myo-readings-subset/ etc.)"
        )
    return location


#: scikit-learn checks that do not apply to myogen, deselected (pytest reports the count) rather than
#: skipped: myogen's estimators take numpy arrays, with no array-API dispatch, and scikit-learn runs this
#: check only with SCIPY_ARRAY_API set and array-api-compat installed (docs/scikit-learn.md).
NOT_APPLICABLE_SKLEARN_CHECKS = ("check_array_api_input",)


def pytest_collection_modifyitems(config, items):
    keep, drop = [], []
    for item in items:
        (drop if any(c in item.nodeid for c in NOT_APPLICABLE_SKLEARN_CHECKS) else keep).append(item)
    if drop:
        config.hook.pytest_deselected(items=drop)
        items[:] = keep
