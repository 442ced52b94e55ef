"""Canonical gesture names and the aliases a user would try.

Every importer maps its dataset's labels to these names, so that
``--gestures rest,flexion,fist`` means the same thing whatever the source.
"""

from __future__ import annotations

from .errors import ParameterError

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
    "rest": ("neutral", "hibernation", "no_motion", "relax", "relaxed", "none"),
    "flexion": ("wrist_flexion", "flex"),
    "extension": ("wrist_extension", "ext"),
    "radial_deviation": ("radial", "radial_dev", "wrist_radial_deviation"),
    "ulnar_deviation": ("ulnar", "ulnar_dev", "wrist_ulnar_deviation"),
    "pronation": ("wrist_pronation",),
    "supination": ("wrist_supination",),
    "fist": ("power_grasp", "hand_close", "close", "closed_hand", "grasp"),
    "hand_open": ("open", "open_hand", "hand_opening"),
}

_LOOKUP = {name: name for name in CANONICAL}
for _name, _aliases in _ALIASES.items():
    for _alias in _aliases:
        _LOOKUP[_alias] = _name


def _key(text: str) -> str:
    return "_".join(text.strip().lower().replace("-", " ").replace("_", " ").split())


def canonical_name(name: str) -> str:
    """The canonical name for ``name``; unknown names are kept, normalised.

    Datasets may hold gestures we have no name for (LibEMG metadata can name
    anything); those pass through as lower-case snake case.
    """
    key = _key(name)
    if not key:
        raise ParameterError("empty gesture name")
    return _LOOKUP.get(key, key)


def parse_gesture_list(text: str, option: str = "--gestures") -> tuple[str, ...]:
    """Parse ``rest,flexion,fist`` into canonical names, rejecting repeats."""
    names = [part for part in (p.strip() for p in text.split(",")) if part]
    if not names:
        raise ParameterError(f"{option}: no gesture names given")
    result: list[str] = []
    for raw in names:
        name = canonical_name(raw)
        if name in result:
            raise ParameterError(f"{option}: gesture {raw!r} is listed twice (as {name!r})")
        result.append(name)
    return tuple(result)
