"""Where the shipped data lives, installed or in a source checkout.

``templates/``, ``firmware/`` and ``cmake/`` sit at the top of the repository
and are copied into the wheel as ``myogen/_data/<name>``.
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
