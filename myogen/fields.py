"""Typed reading of JSON documents (model.json, fixed_model.json).

Everything myogen reads back from a file it once wrote may have been edited,
truncated or replaced since. :class:`Fields` reads one JSON object and
checks every value it hands out: its JSON type (a boolean is not a number,
``NaN`` and ``Infinity`` -- which Python's json accepts -- are not finite
numbers), its range and its shape. A failure is one :class:`DataError`
naming the file and the field (``model.json: field 'gate.rest_index' ...``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from .errors import DataError

#: Far larger than any file myogen writes (a model with 65534 prototypes of
#: 16 channels is about 25 MB): a bigger file is refused before it is read.
MAX_DOCUMENT_BYTES = 64 << 20
_MISSING = object()


def kind(value) -> str:
    """The JSON name of a value's type."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, (int, float)):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "an array"
    if isinstance(value, dict):
        return "an object"
    return type(value).__name__


def shown(value, limit: int = 40) -> str:
    """A short rendering of a value for a message (long ones are cut)."""
    text = json.dumps(value) if isinstance(value, (int, float, str, bool, type(None))) else kind(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def read_document(path: Path, what: str) -> dict:
    """Parse a JSON file into a dict, refusing unreadable, huge or non-object files."""
    try:
        size = path.stat().st_size
        if size > MAX_DOCUMENT_BYTES:
            raise DataError(f"{path}: {size} bytes is far too large for a {what} "
                            f"(at most {MAX_DOCUMENT_BYTES >> 20} MiB)")
        text = path.read_bytes().decode("utf-8")
        data = json.loads(text)
    except DataError:
        raise
    # ValueError: bad JSON, an integer too long to convert; RecursionError: absurd nesting
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:
        reason = "nested too deeply" if isinstance(exc, RecursionError) else str(exc)
        raise DataError(f"{path}: cannot read the {what} ({type(exc).__name__}: {reason})") from None
    if not isinstance(data, dict):
        raise DataError(f"{path}: not a {what} (the top level is {kind(data)}, not an object)")
    return data


class Fields:
    """The fields of one JSON object; ``where`` names the file, ``prefix`` the enclosing field."""

    def __init__(self, data, where: str, prefix: str = ""):
        self.where = where
        self.prefix = prefix
        if not isinstance(data, dict):
            what = f"field '{prefix}'" if prefix else "the top level"
            raise DataError(f"{where}: {what} must be an object, got {kind(data)}")
        self.data = data

    def name(self, key: str) -> str:
        return f"{self.prefix}.{key}" if self.prefix else key

    def error(self, key: str, message: str) -> DataError:
        return DataError(f"{self.where}: field '{self.name(key)}' {message}")

    def has(self, key: str) -> bool:
        return key in self.data

    def get(self, key: str):
        if key not in self.data:
            raise self.error(key, "is missing")
        return self.data[key]

    def obj(self, key: str) -> "Fields":
        value = self.get(key)
        if not isinstance(value, dict):
            raise self.error(key, f"must be an object, got {kind(value)}")
        return Fields(value, self.where, self.name(key))

    def optional_obj(self, key: str) -> dict:
        """A free-form object (notes such as provenance); absent means empty."""
        value = self.data.get(key, {})
        if not isinstance(value, dict):
            raise self.error(key, f"must be an object, got {kind(value)}")
        return dict(value)

    # -- scalars -------------------------------------------------------------
    def integer(self, key: str, lo: int, hi: int, value=_MISSING, what: str = "") -> int:
        """Field ``key`` (or ``value``, an element of it named ``key + what``) as an int in [lo, hi]."""
        value = self.get(key) if value is _MISSING else value
        return check_int(value, lo, hi, lambda m: self.error(key + what, m))

    def number(self, key: str, lo: float | None = None, hi: float | None = None,
               above: float | None = None, value=_MISSING, what: str = "") -> float:
        value = self.get(key) if value is _MISSING else value
        return check_number(value, lambda m: self.error(key + what, m), lo=lo, hi=hi, above=above)

    def string(self, key: str, choices: tuple[str, ...] | None = None) -> str:
        value = self.get(key)
        if not isinstance(value, str):
            raise self.error(key, f"must be a string, got {kind(value)}")
        if choices is not None and value not in choices:
            raise self.error(key, f"must be one of {', '.join(choices)}, got {shown(value)}")
        return value

    # -- arrays --------------------------------------------------------------
    def array(self, key: str, min_len: int = 0, max_len: int | None = None, length: int | None = None) -> list:
        value = self.get(key)
        return check_array(value, lambda m: self.error(key, m), min_len, max_len, length)


def check_int(value, lo: int, hi: int, error) -> int:
    """``value`` as an int in [lo, hi]; ``error(message)`` makes the exception."""
    if isinstance(value, bool) or not isinstance(value, int):
        if isinstance(value, float) and math.isfinite(value) and value.is_integer() and abs(value) < 2**53:
            value = int(value)  # 3.0 is an integer in JSON's eyes
        else:
            raise error(f"must be an integer in {lo}..{hi}, got {kind(value)} {shown(value)}".rstrip())
    if not lo <= value <= hi:
        raise error(f"must be an integer in {lo}..{hi}, got {shown(value)}")
    return value


def check_number(value, error, lo: float | None = None, hi: float | None = None,
                 above: float | None = None) -> float:
    """``value`` as a finite float within the bounds (``above``: strictly greater)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise error(f"must be a number, got {kind(value)}")
    try:
        number = float(value)
    except OverflowError:
        raise error(f"is too large ({shown(value)})") from None
    if not math.isfinite(number):
        raise error(f"must be a finite number, got {shown(number)}")
    if lo is not None and number < lo:
        raise error(f"must be at least {lo:g}, got {number:g}")
    if hi is not None and number > hi:
        raise error(f"must be at most {hi:g}, got {number:g}")
    if above is not None and not number > above:
        raise error(f"must be greater than {above:g}, got {number:g}")
    return number


def check_array(value, error, min_len: int = 0, max_len: int | None = None, length: int | None = None) -> list:
    if not isinstance(value, list):
        raise error(f"must be an array, got {kind(value)}")
    if length is not None and len(value) != length:
        raise error(f"must have {length} entries, got {len(value)}")
    if len(value) < min_len:
        raise error(f"must have at least {min_len} entries, got {len(value)}")
    if max_len is not None and len(value) > max_len:
        raise error(f"must have at most {max_len} entries, got {len(value)}")
    return value

