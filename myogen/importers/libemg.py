"""The LibEMG layouts: a screen-guided-training folder, or one stream file.

A trial folder holds ``R_<rep>_C_<class>.csv`` files (LibEMG writes
``R_<rep>_C_<class>_EMG.csv`` beside the other modalities' files; both
names are read, never both for one file), one line of 8 comma-separated
integers per 200 Hz sample, no header and no label column. Class names
come from ``metadata.json`` beside them (LibEMG writes one: keys end in the
file name, values give ``class_name``) or, without it, from ``class_names``
(the CLI's ``--gestures``, in class-index order). Each file is one segment.

A stream file is one headerless file of the same lines (LibEMG's raw
stream log): it has no labels, so only a reader that ignores labels
(``labelled=False``: predict, verify) accepts it.
"""

from __future__ import annotations

import json
import re
import warnings
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..gestures import canonical_name
from ..limits import MAX_FRAMES, MAX_METADATA_BYTES
from ..recording import MYO_CHANNELS, Recording
from ._files import matching_files, stack_segments
from . import MyogenWarning, is_selected
from ._text import check_int8, open_text, read_head_line, read_table

_FILE = re.compile(r"R_(\d+)_C_(\d+)(?:_EMG)?\.csv\Z")
_STEM = re.compile(r"(R_\d+_C_\d+)(?:_EMG)?(?:\.csv)?\Z")

# the one gesture of a recording read without labels (a stream file; a class with no name)
UNLABELLED = "unlabelled"


def _stem(name: str) -> str:
    """``R_0_C_1`` for ``R_0_C_1.csv``, ``R_0_C_1_EMG.csv`` or ``R_0_C_1``: how files and metadata keys meet."""
    m = _STEM.match(name)
    return m.group(1) if m else name


def read_metadata(folder: Path) -> dict[str, str]:
    """File stem (``R_0_C_1``) -> class name from ``metadata.json`` (empty if there is none)."""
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
            names[_stem(key.replace("\\", "/").rsplit("/", 1)[-1])] = name
    return names


def _check_files_unique(folder: Path, found: list[tuple[tuple[int, ...], Path]]) -> None:
    """R_0_C_1.csv and R_0_C_1_EMG.csv together would read one repetition twice."""
    seen: dict[tuple[int, ...], Path] = {}
    for key, file in found:
        if key in seen:
            raise DataError(
                f"{folder}: {seen[key].name} and {file.name} are both repetition {key[0]} of class {key[1]}; "
                "keep one of them"
            )
        seen[key] = file


def _check_metadata_files(folder: Path, meta: dict[str, str], stems: set[str], select) -> None:
    """Classes the metadata names but no file holds: an error (the model would silently lack them);
    single missing repetitions of a class that has files: a warning."""
    missing: dict[str, list[str]] = {}
    for stem, name in meta.items():
        if stem not in stems and _STEM.match(stem) and is_selected(name, select):
            missing.setdefault(name, []).append(stem)
    if not missing:
        return
    present = {meta[s] for s in stems if s in meta}
    absent = {name: files for name, files in missing.items() if name not in present}
    where = folder / "metadata.json"
    if absent:
        listed = "; ".join(f"{name!r} ({', '.join(f + '.csv' for f in files[:3])}{', ...' if len(files) > 3 else ''})"
                           for name, files in absent.items())
        raise DataError(
            f"{where}: names {len(absent)} class(es) with no file in {folder}: {listed}; "
            "restore the files, or pick the classes that are there with --gestures"
        )
    files = sorted(f + ".csv" for fs in missing.values() for f in fs)
    warnings.warn(MyogenWarning(
        f"{where}: {len(files)} file(s) it names are not in {folder} ({', '.join(files[:4])}"
        f"{', ...' if len(files) > 4 else ''}); reading the repetitions that are there"
    ), stacklevel=2)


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
    labelled: bool = True,
) -> Recording:
    """Load one LibEMG folder (or stream file); with ``select``, only the files of those gestures are read.

    ``labelled=False`` is for readers that ignore labels: a stream file is
    accepted, and a class without a name is not an error. The 8 channels
    are fixed by the layout.
    """
    path = Path(path)
    if path.is_file():
        return _load_stream(path, labelled)
    if not path.is_dir():
        raise DataError(f"{path}: the LibEMG layout is a folder of R_<rep>_C_<class>.csv files")
    found = matching_files(path, _FILE, "R_<rep>_C_<class>.csv (or R_<rep>_C_<class>_EMG.csv)", "LibEMG")
    _check_files_unique(path, found)
    files = [(rep, cls, p) for (rep, cls), p in found]
    if not labelled:  # labels are ignored: no name (nor metadata.json) can stop the frames
        return _stack(path, files, [UNLABELLED] * len(files))
    meta = read_metadata(path)
    _check_metadata_files(path, meta, {_stem(p.name) for _, _, p in files}, select)

    def name_of(cls: int, file: Path) -> str | None:
        """The file's gesture, None if it is not selected."""
        stem = _stem(file.name)
        if stem in meta:
            if not is_selected(meta[stem], select):
                return None
            return canonical_name(meta[stem], f"{path / 'metadata.json'}, class_name for {file.name}")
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
    return _stack(path, files, names)


def _stack(path: Path, files: list[tuple[int, int, Path]], names: list[str]) -> Recording:
    """Read each (rep, class, file) as one segment of gesture ``names[i]``."""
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


def _load_stream(path: Path, labelled: bool) -> Recording:
    """One headerless file of samples: a single segment with no labels."""
    fields = _first_line_fields(path)
    if fields != MYO_CHANNELS:  # not a stream: perhaps a plain CSV without its header
        raise DataError(
            f"{path}, line 1: {fields} integers and no header: a LibEMG stream file has {MYO_CHANNELS} per line "
            f"(one per channel); a plain CSV table needs the header "
            f"{','.join(f'c{i}' for i in range(MYO_CHANNELS))},label,repetition"
        )
    if labelled:
        hint = ("pass its trial folder" if _FILE.match(path.name)
                else "train and evaluate need a trial folder of R_<rep>_C_<class>.csv files")
        raise DataError(
            f"{path}: a headerless LibEMG file has no labels ({hint}; predict and verify read a stream file)"
        )
    table = read_table(path, MYO_CHANNELS, f"{MYO_CHANNELS} channels", max_rows=MAX_FRAMES)
    check_int8(table, table.ints)
    return stack_segments([(table.ints.astype(np.int16), 0, 0)], (UNLABELLED,), path)


def _first_line_fields(path: Path) -> int:
    """The number of comma-separated fields on the first non-blank line (0 for a blank file)."""
    with open_text(path) as fh:
        number = 0
        while (raw := read_head_line(fh, path, number := number + 1)) is not None:
            if raw.strip():
                return raw.count(b",") + 1
    return 0
