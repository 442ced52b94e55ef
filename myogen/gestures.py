"""Canonical gesture names, the aliases a user would try, and the one name rule.

Every importer maps its dataset's labels to these names, so that
``--gestures rest,flexion,fist`` means the same thing whatever the source.

Gesture names end up in the generated C (a string table and comments), so
they obey one strict rule, checked wherever a name enters myogen (every
importer, ``--gestures``, model.json, fixed_model.json): 1 to
:data:`MAX_NAME_LENGTH` characters from ``a-z``, ``0-9`` and ``_``,
starting with a letter, and no two names of one list the same gesture.
User-written labels are canonicalised first (lower case; runs of spaces,
hyphens and underscores become one ``_``; aliases resolved), so
``"Hand Close"`` is ``fist`` and ``"Radial-Deviation"`` is
``radial_deviation``. Model files store canonical names and are checked
as they are.
"""

from __future__ import annotations

import re
from collections.abc import Iterable

from .errors import DataError, MyogenError, ParameterError

CANONICAL = (
    "rest",
    "flexion",
    "extension",
    "radial_deviation",
    "ulnar_deviation",
    "pronation",
    "supination",
    "fist",
    "hand_open",
)

_ALIASES = {
    # LibEMG's datasets name rest z_rest (sorted last), no_motion or no_movement
    "rest": ("neutral", "hibernation", "no_motion", "no_movement", "nomotion", "z_rest", "relax", "relaxed",
             "resting", "rest_state", "none"),
    "flexion": ("wrist_flexion", "flex"),
    "extension": ("wrist_extension", "ext"),
    "radial_deviation": ("radial", "radial_dev", "wrist_radial_deviation"),
    "ulnar_deviation": ("ulnar", "ulnar_dev", "wrist_ulnar_deviation"),
    "pronation": ("wrist_pronation",),
    "supination": ("wrist_supination",),
    "fist": ("power_grasp", "hand_close", "close", "closed_hand", "grasp"),
    "hand_open": ("open", "open_hand", "hand_opening"),
}

# what a rest class may be called (for messages: a recording without one has no rest decision)
REST_NAMES = ("rest", *_ALIASES["rest"])

_LOOKUP = {name: name for name in CANONICAL}
for _name, _aliases in _ALIASES.items():
    for _alias in _aliases:
        _LOOKUP[_alias] = _name


MAX_NAME_LENGTH = 32
RULE = (f"gesture names are 1-{MAX_NAME_LENGTH} characters a-z, 0-9 and _, starting with a letter "
        "(case is ignored; spaces and hyphens become _)")
_VALID = re.compile(r"[a-z][a-z0-9_]*\Z")
_SEPARATORS = re.compile(r"[ _-]+")


def gesture_key(text: str) -> str:
    """``text`` lower-cased with runs of spaces, hyphens and underscores made one ``_`` (no alias lookup)."""
    return _SEPARATORS.sub(" ", text.lower()).strip().replace(" ", "_")


def name_problem(name: object) -> str | None:
    """Why ``name`` breaks the rule (as stored, no canonicalisation), or None."""
    if not isinstance(name, str):
        return f"is not text (a {type(name).__name__})"
    if not name:
        return "is empty"
    if len(name) > MAX_NAME_LENGTH:
        return f"is longer than {MAX_NAME_LENGTH} characters"
    if not _VALID.match(name):
        return "is not a letter a-z followed by a-z, 0-9 or _"
    return None


def _refuse(where: str, name: object, problem: str, error: type[MyogenError], shown: str = "") -> MyogenError:
    at = f"{where}: " if where else ""
    return error(f"{at}gesture name {name!r}{shown} {problem}; {RULE}")


def canonical_name(name: str, where: str = "", error: type[MyogenError] = DataError) -> str:
    """The canonical name for a user-written ``name``, checked against the rule.

    Datasets may hold gestures we have no name for (LibEMG metadata can name
    anything); those pass through as lower-case snake case. ``where`` (a
    file, a line, an option) starts the error message; ``error`` is its type.
    """
    if not isinstance(name, str):
        raise _refuse(where, name, f"is not text (a {type(name).__name__})", error)
    # printable ASCII only, before lower() can fold a foreign letter into a-z
    if any(not (" " <= c <= "~") for c in name):
        raise _refuse(where, name, "holds a control or non-ASCII character", error)
    key = gesture_key(name)
    if not key:
        raise _refuse(where, name, "is empty", error)
    canonical = _LOOKUP.get(key, key)
    problem = name_problem(canonical)
    if problem:
        shown = f" (as {canonical!r})" if canonical != name else ""
        raise _refuse(where, name, problem, error, shown)
    return canonical


def check_names(names: Iterable[object], where: str, error: type[MyogenError] = DataError) -> tuple[str, ...]:
    """``names`` (a model's or recording's gesture list) if each obeys the rule as
    stored and no two are the same gesture (aliases count: rest and neutral are one)."""
    at = f"{where}: " if where else ""
    if isinstance(names, (str, bytes)) or not isinstance(names, Iterable):
        raise error(f"{at}the gesture names must be a list, got {names!r:.40}")
    names = tuple(names)
    seen: dict[str, str] = {}
    for name in names:
        problem = name_problem(name)
        if problem:
            raise _refuse(where, name, problem, error)
        same = seen.get(_LOOKUP.get(name, name))
        if same is not None:
            what = "is listed twice" if same == name else f"is the same gesture as {same!r}"
            raise error(f"{at}gesture name {name!r} {what}; every gesture must have one name")
        seen[_LOOKUP.get(name, name)] = name
    return names


def parse_gesture_list(text: str, option: str = "--gestures") -> tuple[str, ...]:
    """Parse ``rest,flexion,fist`` into canonical names, rejecting repeats and empty entries."""
    parts = [p.strip() for p in text.split(",")]
    if not any(parts):
        raise ParameterError(f"{option}: no gesture names given")
    result: list[str] = []
    for position, raw in enumerate(parts, start=1):
        if not raw:
            raise ParameterError(f"{option}: gesture {position} of {len(parts)} is empty (check the commas in {text!r})")
        name = canonical_name(raw, option, ParameterError)
        if name in result:
            first = parts[result.index(name)]
            what = "is listed twice" if first == raw else f"is the same gesture as {first!r} (both mean {name!r})"
            raise ParameterError(f"{option}: gesture {raw!r} {what}")
        result.append(name)
    return tuple(result)
