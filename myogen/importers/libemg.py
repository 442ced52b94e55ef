"""The LibEMG screen-guided-training layout.

A folder holds ``R_<rep>_C_<class>.csv`` files, one line of 8
comma-separated integers per 200 Hz sample, no label column. Class names
come from ``metadata.json`` beside them (LibEMG writes one: keys end in the
file name, values give ``class_name``) or, without it, from ``class_names``
(the CLI's ``--gestures``, in class-index order). Each file is one segment.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..gestures import canonical_name
from ..limits import MAX_FRAMES, MAX_METADATA_BYTES
from ..recording import MYO_CHANNELS, Recording
from ._files import matching_files, stack_segments
from . import is_selected
from ._text import check_int8, read_table

_FILE = re.compile(r"R_(\d+)_C_(\d+)\.csv\Z")


def read_metadata(folder: Path) -> dict[str, str]:
    """File name -> class name from ``metadata.json`` (empty if there is none)."""
    meta = folder / "metadata.json"
    if not meta.is_file():
        return {}
    try:
        size = meta.stat().st_size
        if size > MAX_METADATA_BYTES:
            raise DataError(f"{meta}: {size} bytes is more than the {MAX_METADATA_BYTES >> 20} MiB LibEMG metadata may have")
        data = json.loads(meta.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"{meta}: cannot read LibEMG metadata ({exc})") from exc
    except RecursionError:  # nesting deeper than Python's parser goes: not LibEMG's flat object
        raise DataError(f"{meta}: cannot read LibEMG metadata (nested too deeply)") from None
    if not isinstance(data, dict):
        raise DataError(f"{meta}: LibEMG metadata should be a JSON object")
    names = {}
    for key, value in data.items():
        if isinstance(value, dict) and "class_name" in value:
            name = value["class_name"]
            if not isinstance(name, str):
                raise DataError(f"{meta}: class_name for {key!r} must be a string, got {name!r}")
            names[key.replace("\\", "/").rsplit("/", 1)[-1]] = name
    return names


def _check_one_name_per_class(folder: Path, files: list[tuple[int, int, Path]], names: list[str]) -> None:
    """Each class number has one name and each name one class: otherwise two
    classes would silently merge (or one split) by name."""
    by_class: dict[int, tuple[str, Path]] = {}
    by_name: dict[str, tuple[int, Path]] = {}
    for (_, cls, file), name in zip(files, names):
        seen_name, seen_file = by_class.setdefault(cls, (name, file))
        if seen_name != name:
            raise DataError(
                f"{folder / 'metadata.json'}: class {cls} is {seen_name!r} for {seen_file.name} "
                f"but {name!r} for {file.name}; a class needs one name"
            )
        seen_cls, seen_file = by_name.setdefault(name, (cls, file))
        if seen_cls != cls:
            raise DataError(
                f"{folder / 'metadata.json'}: classes {seen_cls} ({seen_file.name}) and {cls} ({file.name}) "
                f"are both gesture {name!r}; give every class its own gesture name"
            )


def load(
    path: Path,
    class_names: tuple[str, ...] | None = None,
    *,
    select: tuple[str, ...] | None = None,
    channels: int | None = None,
) -> Recording:
    """Load one LibEMG folder; with ``select``, only the files of those gestures are read.

    The 8 channels are fixed by the layout.
    """
    path = Path(path)
    if not path.is_dir():
        raise DataError(f"{path}: the LibEMG layout is a folder of R_<rep>_C_<class>.csv files")
    files = [(rep, cls, p) for (rep, cls), p in matching_files(path, _FILE, "R_<rep>_C_<class>.csv", "LibEMG")]
    meta = read_metadata(path)

    def name_of(cls: int, file: Path) -> str | None:
        """The file's gesture, None if it is not selected."""
        if file.name in meta:
            if not is_selected(meta[file.name], select):
                return None
            return canonical_name(meta[file.name], f"{path / 'metadata.json'}, class_name for {file.name}")
        if select is not None and (class_names is None or cls >= len(class_names)):
            return None  # a class no name is given for was not asked for
        if class_names is None:
            where = "has no entry for it" if meta else "is missing"
            raise DataError(
                f"{file}: no class name for class {cls} ({path / 'metadata.json'} {where}); "
                "pass --gestures with the class names in class-index order"
            )
        if cls >= len(class_names):
            raise DataError(
                f"{file}: class {cls} has no name: --gestures lists {len(class_names)} "
                f"name(s) ({', '.join(class_names)}), in class-index order from 0"
            )
        name = canonical_name(class_names[cls], "--gestures")
        return name if is_selected(name, select) else None

    named = [(f, name_of(f[1], f[2])) for f in files]
    files = [f for f, name in named if name is not None]
    names = [name for _, name in named if name is not None]
    _check_one_name_per_class(path, files, names)  # the selected classes: the others are not used
    gestures: list[str] = []
    for (_, cls, _), name in sorted(zip(files, names), key=lambda t: t[0][1]):
        if name not in gestures:
            gestures.append(name)
    parts = []
    for (rep, _, file), name in zip(files, names):
        read = sum(len(p[0]) for p in parts)
        table = read_table(file, MYO_CHANNELS, f"{MYO_CHANNELS} channels", max_rows=MAX_FRAMES - read)
        check_int8(table, table.ints)
        parts.append((table.ints.astype(np.int16), gestures.index(name), rep))
    return stack_segments(parts, tuple(gestures), path)
