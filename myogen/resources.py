"""Where the shipped data lives, installed or in a source checkout.

Installed, every non-Python file myogen reads is inside the package:
``myogen/_data/{templates,firmware,cmake}``, ``myogen/_kernels/*.c`` (the
cffi kernels) and ``myogen/data/`` (the demo). In a checkout the first three
sit at the top of the repository (where the firmware and CMake projects are
edited and built) and pyproject's force-include copies them into the wheel
under ``myogen/_data/<name>``; :func:`data_dir` finds either, the installed
copy first. host_tests/test_packaging.py checks that the wheel holds all of
them and that an installed copy uses its own.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path


def data_dir(name: str) -> Path:
    """Path of a shipped directory: ``templates``, ``firmware`` or ``cmake``."""
    installed = Path(str(resources.files("myogen"))) / "_data" / name
    if installed.is_dir():
        return installed
    checkout = Path(__file__).resolve().parent.parent / name
    if checkout.is_dir():
        return checkout
    raise FileNotFoundError(f"myogen's {name}/ directory is missing from this installation")


def package_file(*parts: str) -> Path:
    """A file inside the ``myogen`` package (e.g. the bundled demo)."""
    return Path(str(resources.files("myogen").joinpath(*parts)))
