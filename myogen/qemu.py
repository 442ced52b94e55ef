"""Run the QEMU firmware image (``myogen-qemu.elf``) on an EMG stream.

The image (built by :func:`myogen.firmware.build_firmware` with
``board="qemu"``) runs on QEMU's ``mps2-an386`` Cortex-M4 board. It reads
the input stream from a host file and writes one result record per frame to
another host file, through ARM semihosting; QEMU's exit status is the
firmware's (SYS_EXIT_EXTENDED).

Stream files (also used by the native runner):

* input: raw frames, ``MYOGEN_CHANNELS`` int8 per frame, no header;
* output: one 10-byte little-endian record per frame, ``struct '<BBHHi'``:
  gesture, reserved (0), scale_q15, prototype, magnitude = :data:`RESULT_DTYPE`.

The file names reach the firmware as its semihosting command line,
``argv[1]`` = input and ``argv[2]`` = output (``argv[0]`` is a program name
and ignored), given to QEMU as ``-semihosting-config ...,arg=myogen,arg=IN,arg=OUT``.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Sequence, Union

import numpy as np

from .errors import MyogenError

from .reference import RESULT_DTYPE  # one output record, struct '<BBHHi'

assert RESULT_DTYPE.itemsize == 10

QEMU = "qemu-system-arm"

#: The firmware's exit codes (firmware/core/board.h, firmware/boards/qemu/board.c).
EXIT_CODES = {
    0: "ok",
    1: "bad semihosting command line, or a file could not be opened",
    2: "read error, or the input stream ends with a partial frame",
    3: "write error on the output file",
}

INPUT_NAME = "myogen-input.bin"
OUTPUT_NAME = "myogen-output.bin"


def qemu_command(elf: Union[str, os.PathLike], input_name: str = INPUT_NAME,
                 output_name: str = OUTPUT_NAME, qemu: str = QEMU) -> list[str]:
    """The QEMU command line that runs ``elf`` on ``input_name`` into ``output_name``.

    File names are relative to QEMU's working directory and cannot contain
    spaces or commas (QEMU joins the arguments with spaces; commas separate
    its options).
    """
    for name in (input_name, output_name):
        if " " in name or "," in name or not name:
            raise MyogenError(f"stream file name {name!r}: must be non-empty, without spaces or commas")
    return [
        qemu, "-M", "mps2-an386", "-cpu", "cortex-m4",
        "-nographic", "-monitor", "none", "-serial", "none",
        "-kernel", str(elf),
        "-chardev", "stdio,id=c0",
        "-semihosting-config",
        f"enable=on,target=native,chardev=c0,arg=myogen,arg={input_name},arg={output_name}",
    ]


def _elf_channels(elf: Path) -> int | None:
    """MYOGEN_CHANNELS of an image: the size of its ``myogen_app_frame`` buffer."""
    try:
        from elftools.elf.elffile import ELFFile
    except ImportError:  # pragma: no cover - optional check
        return None
    try:
        with open(elf, "rb") as fh:
            symtab = ELFFile(fh).get_section_by_name(".symtab")
            if symtab is None:
                return None
            syms = symtab.get_symbol_by_name("myogen_app_frame")
            return int(syms[0]["st_size"]) if syms else None
    except Exception:  # noqa: BLE001 - a malformed ELF is reported by QEMU itself
        return None


def run_qemu(
    elf: Union[str, os.PathLike],
    frames: np.ndarray,
    *,
    timeout: float | None = None,
    qemu: str = QEMU,
    workdir: Union[str, os.PathLike, None] = None,
) -> np.ndarray:
    """Run ``frames`` (int8, shape (n, channels)) through the QEMU image.

    Returns a structured array of :data:`RESULT_DTYPE`, one record per frame.
    Raises :class:`MyogenError` when QEMU is missing, times out (default
    timeout: 60 s plus 1 s per 20 000 frames), exits nonzero (the message
    carries the firmware's exit code, its meaning and QEMU's output) or writes
    the wrong number of records.
    """
    elf = Path(elf).resolve()
    if not elf.is_file():
        raise MyogenError(f"QEMU image {elf} does not exist")
    exe = shutil.which(qemu)
    if exe is None:
        raise MyogenError(f"{qemu} not found on PATH (Debian/Ubuntu: apt-get install qemu-system-arm)")
    frames = np.asarray(frames)
    if frames.ndim != 2:
        raise MyogenError(f"frames must be a 2-D array (n, channels), got shape {frames.shape}")
    if frames.dtype != np.int8:
        if not np.issubdtype(frames.dtype, np.integer) or (
            frames.size and (frames.min() < -128 or frames.max() > 127)
        ):
            raise MyogenError("frames must be int8 samples (integers in -128..127)")
        frames = frames.astype(np.int8)
    channels = _elf_channels(elf)
    if channels is not None and frames.shape[1] != channels:
        raise MyogenError(f"{elf.name} is built for {channels} channels, the frames have {frames.shape[1]}")
    n = frames.shape[0]
    if timeout is None:
        timeout = 60.0 + n / 20000.0

    with tempfile.TemporaryDirectory(prefix="myogen-qemu-", dir=workdir) as tmp:
        tmpdir = Path(tmp)
        np.ascontiguousarray(frames).tofile(tmpdir / INPUT_NAME)
        cmd = qemu_command(elf, INPUT_NAME, OUTPUT_NAME, qemu=exe)
        try:
            proc = subprocess.run(cmd, cwd=tmpdir, stdin=subprocess.DEVNULL, capture_output=True,
                                  timeout=timeout)
        except subprocess.TimeoutExpired as exc:
            raise MyogenError(f"QEMU did not finish within {timeout:.0f} s on {n} frames") from exc
        output = (proc.stdout.decode(errors="replace") + proc.stderr.decode(errors="replace")).strip()
        if proc.returncode != 0:
            code = proc.returncode
            meaning = EXIT_CODES.get(code)
            if meaning is None and code >= 0x80:
                meaning = f"unexpected exception {code - 0x80} in the firmware"
            raise MyogenError(
                f"QEMU firmware run failed with exit code {code} ({meaning or 'unknown'}):\n{output}"
            )
        out_path = tmpdir / OUTPUT_NAME
        if not out_path.is_file():
            raise MyogenError(f"QEMU exited 0 but wrote no output file:\n{output}")
        raw = out_path.read_bytes()
    if len(raw) != n * RESULT_DTYPE.itemsize:
        raise MyogenError(
            f"QEMU wrote {len(raw)} bytes for {n} frames, expected {n * RESULT_DTYPE.itemsize}"
        )
    return np.frombuffer(raw, dtype=RESULT_DTYPE).copy()


def read_results(path: Union[str, os.PathLike]) -> np.ndarray:
    """Read an output stream file into a :data:`RESULT_DTYPE` array."""
    raw = Path(path).read_bytes()
    if len(raw) % RESULT_DTYPE.itemsize:
        raise MyogenError(f"{path}: {len(raw)} bytes is not a whole number of 10-byte records")
    return np.frombuffer(raw, dtype=RESULT_DTYPE).copy()


def write_frames(path: Union[str, os.PathLike], frames: np.ndarray) -> None:
    """Write int8 frames as an input stream file."""
    frames = np.asarray(frames)
    if frames.ndim != 2 or frames.dtype != np.int8:
        raise MyogenError("frames must be an int8 array of shape (n, channels)")
    np.ascontiguousarray(frames).tofile(path)


__all__: Sequence[str] = ["RESULT_DTYPE", "run_qemu", "qemu_command", "read_results", "write_frames",
                          "EXIT_CODES"]
