"""Writing outputs safely: nothing read is overwritten, nothing is half-written.

Every file or folder myogen writes (``train --out``, ``generate --out``,
``build --out``, ``evaluate --json``, ``predict --csv``, the generated C and
the firmware images underneath) goes through this module. The rules:

* **Inputs are never outputs.** An output that is, contains or lies inside a
  file or folder the command reads (a source, the model) is refused, with
  or without ``--force``; paths are compared after resolving symlinks.
* **--force replaces only what myogen wrote.** An existing folder is
  replaced only if it holds the hidden :data:`MARKER` file (written into
  every output folder), holds nothing but names myogen writes (an output of
  an older version), or is empty, and never if it holds the current folder.
  An existing file is replaced only if it is a regular file (never a device
  such as ``/dev/null``). Without ``--force`` nothing existing is replaced.
* **Missing parents are created** (and removed again if the run fails); a
  parent that is a file is an error.
* **Checked before the work.** Constructing a :class:`StagedDir` or
  :class:`StagedFile` checks the rules, creates missing parent folders and
  creates the staging entry beside the destination, so an unwritable place
  fails before a long computation, not after it.
* **Atomic and exclusive.** Output is built in a staging entry beside the
  destination and renamed into place. A folder output is claimed by a lock
  file created with ``O_EXCL``, so a second run writing the same place fails
  at once; without ``--force`` the final rename never replaces anything that
  appeared meanwhile (a file is linked into place, which fails if the name
  exists).
* **Clean failure.** A failure, Ctrl-C or SIGTERM (:func:`signals_clean_up`)
  removes the staging entry, the lock and any parent folder created for it.
  Staging, backup and lock entries left by a killed run carry its pid in
  their name (``.<name>.myogen-tmp-<pid>-*``, ``.<name>.myogen-old-<pid>-*``,
  ``.<name>.myogen-lock``) and are removed by the next run once that process
  is gone (:func:`sweep_stale`).
* **Normal permissions.** Outputs get the user's umask (``0o666``/``0o777``
  minus umask), not the private modes of temporary files.

Every problem is an :class:`OutputError` (a :class:`ParameterError`) naming
the option and the path.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import secrets
import shutil
import signal
import stat
import time
from pathlib import Path
from typing import Iterable, Sequence

from .errors import ParameterError

#: Hidden file written into every output folder: "myogen wrote this, --force may replace it".
MARKER = ".myogen-output"
MARKER_TEXT = "This folder was written by myogen; `--force` may replace it as a whole.\n"

#: What myogen writes into its folders; a folder holding only these (an older output) may be replaced.
_KNOWN_ENTRY = re.compile(
    r"(\.myogen-output|model\.json|generated|firmware|myogen\.c|myogen\.h|myogen_model\.h|fixed_model\.json"
    r"|myogen-(mk22|qemu)\.(elf|bin|hex|map|size\.txt|su|ci))$"
)

#: Leftovers whose owner is alive are kept unless older than this (a reused pid).
STALE_AGE = 24 * 3600.0

FORCE_HELP = (f"Only what myogen wrote is replaced: a folder holding the hidden {MARKER} marker (myogen puts one "
              "in every output folder) or an empty one. An output may never be, contain or lie inside what the "
              "command reads, and one another run is writing is never replaced; missing parent folders are created; "
              "all this is checked before the work starts.")


class OutputError(ParameterError):
    """An output location that cannot or must not be written (``dest``, ``reason``: for re-wording)."""

    def __init__(self, message: str, dest=None, reason: str | None = None):
        super().__init__(message)
        self.dest, self.reason = dest, reason


Inputs = Sequence[tuple[str, "os.PathLike[str] | str"]]


# -- the rules ------------------------------------------------------------------------------


def _real(path) -> Path:
    return Path(os.path.realpath(path))


def _absolute(dest, option: str) -> Path:
    """``dest`` as an absolute path (so that ``.`` has a name and a parent)."""
    path = Path(os.path.abspath(dest))
    if not path.name:
        raise OutputError(f"{option} {dest}: the root folder cannot be an output")
    return path


def _is_inside(inner: Path, outer: Path) -> bool:
    return inner != outer and outer in inner.parents


def refuse_inputs(dest, inputs: Inputs, option: str) -> None:
    """Refuse an output that is, contains or lies inside one of ``inputs`` ((what, path) pairs)."""
    d = _real(dest)
    for what, path in inputs:
        s = _real(path)
        same = d == s
        if not same and os.path.exists(dest) and os.path.exists(path):
            with contextlib.suppress(OSError):
                same = os.path.samefile(dest, path)  # a hard link to the input
        if same:
            relation = "is"
        elif _is_inside(s, d):
            relation = "contains"
        elif _is_inside(d, s):
            relation = "lies inside"
        else:
            continue
        raise OutputError(f"{option} {dest} {relation} {what} {path}: myogen never writes over what it reads; "
                          "choose a place outside it")


def written_by_myogen(folder: Path) -> bool:
    """Whether ``folder`` may be replaced with --force (see the module docstring)."""
    try:
        entries = os.listdir(folder)
    except OSError:
        return False
    return not entries or MARKER in entries or _only_myogen_files(folder)


def _only_myogen_files(folder: Path) -> bool:
    try:
        return all(_KNOWN_ENTRY.match(e) for e in os.listdir(folder))
    except OSError:
        return False


def _check_existing(dest: Path, force: bool, option: str, want_dir: bool) -> bool:
    """Apply the replace rules to an existing ``dest``; True when it exists (and may be replaced)."""
    try:
        st = os.stat(dest)
    except FileNotFoundError:
        if os.path.islink(dest):
            raise OutputError(f"{option} {dest} is a broken symbolic link") from None
        return False
    except NotADirectoryError:
        return False  # a parent is a file: reported by _prepare_parent
    except OSError as exc:
        raise OutputError(f"{option} {dest}: cannot inspect ({exc.strerror})") from None
    if want_dir and not stat.S_ISDIR(st.st_mode):
        raise OutputError(f"{option} {dest} exists and is not a directory")
    if not want_dir and stat.S_ISDIR(st.st_mode):
        raise OutputError(f"{option} {dest} is a directory, not a file")
    if not want_dir and not stat.S_ISREG(st.st_mode):
        raise OutputError(f"{option} {dest} is not a regular file (a device, pipe or socket); "
                          "give the path of a file to write")
    if not force:
        raise OutputError(f"{option} {dest} already exists (use --force to replace it)")
    if want_dir and (_real(os.getcwd()) == _real(dest) or _is_inside(_real(os.getcwd()), _real(dest))):
        raise OutputError(f"{option} {dest} holds the current folder: replacing it would pull the folder from "
                          "under this shell; run from elsewhere or choose another " + option)
    if want_dir and not written_by_myogen(dest):
        raise OutputError(f"{option} {dest} was not written by myogen (no {MARKER} marker, not empty): "
                          f"--force replaces only myogen's outputs; remove it yourself or choose another {option}")
    return True


def _missing_parents(dest: Path, option: str) -> list[Path]:
    """The parents of ``dest`` that do not exist yet (deepest first); refuse one that is a file."""
    missing = []
    parent = dest.parent
    while not parent.exists() and not os.path.islink(parent):
        missing.append(parent)
        parent = parent.parent
    if not parent.is_dir():
        raise OutputError(f"{option} {dest}: {parent} is not a directory")
    return missing


def _prepare_parent(dest: Path, option: str) -> list[Path]:
    """Create the missing parents of ``dest``; return the ones created (deepest last)."""
    missing = _missing_parents(dest, option)
    created = []
    try:
        for p in reversed(missing):
            os.mkdir(p)
            created.append(p)
    except OSError as exc:
        _remove_dirs(created)
        raise OutputError(f"cannot write {option} {dest}: cannot create {p} ({exc.strerror})") from None
    return created


def _remove_dirs(created: list[Path]) -> None:
    for p in reversed(created):
        with contextlib.suppress(OSError):
            os.rmdir(p)


def check_dir_output(dest, force: bool, option: str, inputs: Inputs = ()) -> None:
    """The cheap checks of a folder output (no disk change): inputs, existing entry, parent."""
    dest = _absolute(dest, option)
    refuse_inputs(dest, inputs, option)
    _check_existing(dest, force, option, want_dir=True)
    _missing_parents(dest, option)


# -- leftovers of killed runs ---------------------------------------------------------------


def _staging_name(dest: Path, kind: str) -> str:
    return f".{dest.name}.myogen-{kind}-{os.getpid()}-{secrets.token_hex(4)}"


def _lock_name(dest: Path) -> str:
    return f".{dest.name}.myogen-lock"


def _pid_alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # exists, owned by someone else
    except OSError:
        return False
    return True


def _stale(path: Path, pid: int) -> bool:
    if pid == os.getpid():
        return False
    try:
        age = time.time() - os.lstat(path).st_mtime
    except OSError:
        return False
    return not _pid_alive(pid) or age > STALE_AGE


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(OSError):
            os.unlink(path)


def sweep_stale(folder: Path, name: str | None = None) -> list[Path]:
    """Remove staging/backup entries in ``folder`` left by dead runs (of output ``name``, or any).

    A backup (``-old-``) whose destination is missing is the previous output
    of a run killed in the middle of its final swap: it is put back, not
    removed. With ``name``, the leftovers of versions before this module are
    handled too (:func:`_sweep_legacy`). Returns what was removed or restored.
    """
    pattern = re.compile(r"\.(?P<name>.+)\.myogen-(?P<kind>tmp|old)-(?P<pid>\d+)-[0-9a-z_]+$")
    done: list[Path] = []
    try:
        entries = os.listdir(folder)
    except OSError:
        return done
    for entry in sorted(entries):
        m = pattern.match(entry)
        if not m or (name is not None and m["name"] != name):
            continue
        path = Path(folder) / entry
        if _stale(path, int(m["pid"])):
            _retire(path, Path(folder) / m["name"], restore=m["kind"] == "old", done=done)
    if name is not None:
        _sweep_legacy(Path(folder), name, entries, done)
    return done


def _retire(path: Path, dest: Path, restore: bool, done: list[Path]) -> None:
    """Remove a leftover, or put a backup back where its destination is missing."""
    if restore and not os.path.lexists(dest):
        try:
            os.rename(path, dest)
        except OSError:
            return  # left alone: never lose a previous output
    else:
        _remove(path)
    done.append(path)


#: Leftovers of versions before this module carry no pid; removed once this old, if they hold only myogen files.
LEGACY_AGE = 3600.0


def _sweep_legacy(folder: Path, name: str, entries: list[str], done: list[Path]) -> None:
    """``.<name>-XXXXXXXX`` and ``.generated-XXXXXXXX`` staging folders, ``.<name>-old-<pid>`` and
    ``<name>.old`` backups of older versions (a backup is put back if ``name`` is missing)."""
    dest = folder / name
    staging = re.compile(rf"\.({re.escape(name)}|generated)-[a-z0-9_]{{8}}$")
    backup = re.compile(rf"(\.{re.escape(name)}-old-(?P<pid>\d+)|{re.escape(name)}\.old)$")
    for entry in sorted(entries):
        path, stale = folder / entry, False
        s, b = staging.match(entry), backup.match(entry)
        if not (s or b) or path.is_symlink() or not path.is_dir() or not _only_myogen_files(path):
            continue
        if b and b["pid"] is not None:
            stale = _stale(path, int(b["pid"]))
        else:
            with contextlib.suppress(OSError):
                stale = time.time() - os.lstat(path).st_mtime > LEGACY_AGE
        if stale:
            _retire(path, dest, restore=bool(b), done=done)


# -- permissions ------------------------------------------------------------------------------


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _normal_mode(path: Path, is_dir: bool) -> None:
    os.chmod(path, (0o777 if is_dir else 0o666) & ~_umask())


# -- signals ------------------------------------------------------------------------------------


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so that every staging entry is discarded on the way out."""


_critical_depth = 0
_pending: list[int] = []


def _on_signal(signum, frame):
    if _critical_depth:
        _pending.append(signum)  # never in the middle of a final rename
        return
    raise Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()


@contextlib.contextmanager
def _critical():
    """Defer SIGINT/SIGTERM (when :func:`signals_clean_up` is active) until the block is done."""
    global _critical_depth
    _critical_depth += 1
    try:
        yield
    finally:
        _critical_depth -= 1
        if not _critical_depth and _pending:
            signum = _pending.pop()
            _pending.clear()
            _on_signal(signum, None)


@contextlib.contextmanager
def signals_clean_up():
    """Within the block, SIGTERM raises :class:`Terminated` (a KeyboardInterrupt) as SIGINT does."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    for s in old:
        signal.signal(s, _on_signal)
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)


# -- the writers ------------------------------------------------------------------------------


def _os_error(option: str, dest, exc: OSError) -> OutputError:
    reason = exc.strerror or str(exc)
    return OutputError(f"cannot write {option} {dest}: {reason}", dest=dest, reason=reason)


def write_file(path: Path, data: bytes, new: bool = True) -> None:
    """Write ``data`` to a file (a new one unless ``new`` is false) with plain ``os.write`` calls."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | (os.O_EXCL if new else os.O_TRUNC), 0o666)
    try:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
    finally:
        os.close(fd)


class StagedDir:
    """A folder output: built in a staging folder beside ``dest``, renamed into place on success.

    ``with StagedDir(dest, force, "--out", inputs) as out: ... out.path / "x"``;
    on an exception nothing is left behind and ``dest`` is untouched.
    """

    def __init__(self, dest, force: bool = False, option: str = "--out", inputs: Inputs = ()):
        self.dest = _absolute(dest, option)
        self.force, self.option = force, option
        self.lock: Path | None = None
        self.path: Path | None = None
        refuse_inputs(self.dest, inputs, option)
        _check_existing(self.dest, force, option, want_dir=True)
        self._created = _prepare_parent(self.dest, option)
        try:
            self._claim()
            sweep_stale(self.dest.parent, self.dest.name)
            _check_existing(self.dest, force, option, want_dir=True)
            staging = self.dest.parent / _staging_name(self.dest, "tmp")
            os.mkdir(staging, 0o700)
            self.path = staging
            write_file(self.path / MARKER, MARKER_TEXT.encode())
        except OSError as exc:
            self.discard()
            raise _os_error(option, self.dest, OSError(exc.errno, f"cannot create a folder in "
                                                       f"{self.dest.parent} ({exc.strerror})")) from None
        except BaseException:
            self.discard()
            raise

    def _claim(self) -> None:
        lock = self.dest.parent / _lock_name(self.dest)
        for _ in range(3):
            try:
                fd = os.open(lock, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:
                try:
                    pid = int(lock.read_text().strip() or 0)
                except (OSError, ValueError):
                    pid = 0
                if _stale(lock, pid):
                    with contextlib.suppress(OSError):
                        os.unlink(lock)
                    continue
                raise OutputError(f"{self.option} {self.dest} is being written by another myogen run "
                                  f"(pid {pid}, lock {lock}); wait for it to finish") from None
            with os.fdopen(fd, "w") as fh:
                fh.write(f"{os.getpid()}\n")
            self.lock = lock
            return
        raise OutputError(f"{self.option} {self.dest}: cannot take the lock {lock}")

    def write_text(self, name: str, text: str) -> Path:
        """Write one file (``name`` relative to the staging folder); OSError becomes OutputError."""
        target = self.path / name
        with self.writing():
            write_file(target, text.encode("utf-8"))
        return target

    @contextlib.contextmanager
    def writing(self):
        """Report an OSError (full disk, read-only file system ...) raised inside as an OutputError."""
        try:
            yield
        except OSError as exc:
            raise _os_error(self.option, self.dest, exc) from None
        except OutputError as exc:
            inner = exc.dest is not None and self.path is not None and _is_inside(_real(exc.dest), _real(self.path))
            if inner and exc.reason:  # a writer underneath failed inside the staging folder
                raise _os_error(self.option, self.dest, OSError(0, exc.reason)) from None
            raise

    def commit(self) -> Path:
        """Move the staging folder into place (replacing ``dest`` only as the rules allow)."""
        with _critical(), self.writing():
            _normal_mode(self.path, is_dir=True)
            old = None
            if os.path.lexists(self.dest):
                if not self.force:
                    raise self._raced()
                _check_existing(self.dest, True, self.option, want_dir=True)
                old = self.dest.parent / _staging_name(self.dest, "old")
                os.rename(self.dest, old)
            try:
                os.rename(self.path, self.dest)  # fails if a non-empty dest appeared meanwhile
            except OSError as exc:
                if old is not None:
                    os.rename(old, self.dest)
                if exc.errno in (errno.ENOTEMPTY, errno.EEXIST, errno.ENOTDIR, errno.EISDIR):
                    raise self._raced() from None
                raise
            self.path = None
            if old is not None:
                _remove(old)
        self.discard()
        return self.dest

    def _raced(self) -> OutputError:
        return OutputError(f"{self.option} {self.dest} was created by another program while this run was "
                           "working (use --force to replace it)")

    def discard(self) -> None:
        """Remove the staging folder, the lock and the parents created for it."""
        if self.path is not None:
            _remove(self.path)
            self.path = None
        if self.lock is not None:
            with contextlib.suppress(OSError):
                os.unlink(self.lock)
            self.lock = None
        if self._created and not os.path.lexists(self.dest):
            _remove_dirs(self._created)
        self._created = []

    def __enter__(self) -> "StagedDir":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.discard()


class StagedFile:
    """A file output: a staging file beside ``dest`` is created at once, filled, renamed on commit."""

    def __init__(self, dest, force: bool = False, option: str = "--out", inputs: Inputs = ()):
        self.dest = _absolute(dest, option)
        self.force, self.option = force, option
        self.path: Path | None = None
        refuse_inputs(self.dest, inputs, option)
        _check_existing(self.dest, force, option, want_dir=False)
        self._created = _prepare_parent(self.dest, option)
        try:
            sweep_stale(self.dest.parent, self.dest.name)
            self.path = self.dest.parent / _staging_name(self.dest, "tmp")
            write_file(self.path, b"")  # proves the folder is writable
        except OSError as exc:
            self.path = None
            self.discard()
            raise _os_error(option, self.dest, OSError(exc.errno, f"cannot create a file in "
                                                       f"{self.dest.parent} ({exc.strerror})")) from None

    def write(self, text: str) -> Path:
        """Fill the staging file and move it into place."""
        try:
            write_file(self.path, text.encode("utf-8"), new=False)
            with _critical():
                _normal_mode(self.path, is_dir=False)
                if self.force:
                    _check_existing(self.dest, True, self.option, want_dir=False)
                    os.replace(self.path, self.dest)
                else:
                    _place_new(self.path, self.dest, self.option)
                self.path = None
        except OSError as exc:
            self.discard()
            raise _os_error(self.option, self.dest, exc) from None
        except BaseException:
            self.discard()
            raise
        self._created = []
        return self.dest

    def discard(self) -> None:
        if self.path is not None:
            _remove(self.path)
            self.path = None
        if self._created and not os.path.lexists(self.dest):
            _remove_dirs(self._created)
        self._created = []


def _place_new(src: Path, dest: Path, option: str) -> None:
    """Rename ``src`` to ``dest`` only if ``dest`` does not exist, atomically (hard link + unlink)."""
    try:
        os.link(src, dest)
    except FileExistsError:
        raise OutputError(f"{option} {dest} was created by another program while this run was working "
                          "(use --force to replace it)") from None
    except OSError as exc:
        if exc.errno not in (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EXDEV, errno.EMLINK):
            raise
        if os.path.lexists(dest):  # no hard links here: a check and a rename instead
            raise OutputError(f"{option} {dest} already exists (use --force to replace it)") from None
        os.rename(src, dest)
        return
    os.unlink(src)


# -- several files into an existing folder (firmware images) --------------------------------------


def check_files_output(folder, names: Iterable[str], force: bool, option: str, inputs: Inputs = ()) -> None:
    """Check that ``names`` may be written into ``folder`` (before the work that produces them)."""
    folder = _absolute(folder, option)
    refuse_inputs(folder, inputs, option)
    if os.path.lexists(folder):
        if not folder.is_dir():
            raise OutputError(f"{option} {folder} exists and is not a directory")
        for name in names:
            target = folder / name
            if os.path.lexists(target):
                try:
                    _check_existing(target, force, option, want_dir=False)
                except OutputError as exc:
                    raise OutputError(str(exc).replace(f"{option} {target}", f"{option} {folder}: {name}")) from None
    else:
        check_dir_output(folder, force, option, inputs)


def place_files(folder, files: dict[str, Path], force: bool, option: str, inputs: Inputs = ()) -> dict[str, Path]:
    """Copy ``files`` (name -> produced file) into ``folder`` as one unit.

    A missing ``folder`` is created as a whole (a :class:`StagedDir`). In an
    existing one each name is replaced only with ``force``; on any failure
    the files already placed are taken back and the previous ones restored.
    """
    folder = _absolute(folder, option)
    check_files_output(folder, files, force, option, inputs)
    if not os.path.lexists(folder):
        with StagedDir(folder, force, option, inputs) as staging:
            with staging.writing():
                for name, src in files.items():
                    shutil.copyfile(src, staging.path / name)
        return {name: folder / name for name in files}
    staged, placed, backups, done = {}, [], {}, False
    try:
        sweep_stale(folder)
        for name, src in files.items():
            staged[name] = folder / _staging_name(folder / name, "tmp")
            shutil.copyfile(src, staged[name])
            _normal_mode(staged[name], is_dir=False)
        with _critical():
            for name, tmp in staged.items():
                target = folder / name
                if os.path.lexists(target):
                    _check_existing(target, force, option, want_dir=False)
                    backups[name] = folder / _staging_name(target, "old")
                    os.rename(target, backups[name])
                _place_new(tmp, target, option)
                placed.append(target)
            done = True
    except OSError as exc:
        raise _os_error(option, folder, exc) from None
    finally:
        if not done:  # failed midway: take back what was placed, restore what was there
            for target in placed:
                _remove(target)
            for name, b in backups.items():
                with contextlib.suppress(OSError):
                    os.rename(b, folder / name)
        else:
            for b in backups.values():
                _remove(b)
        for tmp in staged.values():
            if os.path.lexists(tmp):
                _remove(tmp)
    return {name: folder / name for name in files}
