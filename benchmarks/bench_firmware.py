#!/usr/bin/env python3
"""Cost of the MK22 firmware: instructions per frame, flash, RAM, stack.

    python benchmarks/bench_firmware.py GENERATED_DIR          # a generated directory
    python benchmarks/bench_firmware.py MODEL_DIR              # a `myogen train` output
    python benchmarks/bench_firmware.py --elf myogen-mk22.elf  # an image already built
    ... [--frames stream.bin | --recording rec.npz] [--n-frames N] [--json]

Builds the MK22 image (-O2, the flags of the real build) and executes its
``myogen_init`` once and ``myogen_step`` once per frame in unicorn (Cortex-M4
in Thumb/M-class mode), outside the board code: the ELF's loadable segments
are mapped at their run addresses (so .data holds its initial values and
.bss is zero), a stack is set up in a separate region, LR points at a magic
return address, and emulation runs until that address is reached.

Instructions are counted per executed basic block (UC_HOOK_BLOCK), each block's
count being the number of Thumb/Thumb-2 instructions in its bytes (a halfword
whose top five bits are 0b11101, 0b11110 or 0b11111 starts a 32-bit
instruction). Unicorn's per-instruction hook is not used: it skips the
instructions of an IT block whose condition fails, which the core still
issues. The count is of instructions, not cycles (the M4 needs one or more
cycles per instruction: loads, multiplies-with-accumulate into 64 bits and
taken branches take more; QEMU does not model the DWT cycle counter).

The frame stream is, in order of preference: --frames (raw int8, MYOGEN_CHANNELS
per frame), --recording (a .npz recording), the bundled demo recording
(myogen/data/demo.npz, a real Myo session), or a synthetic stream.

Flash and RAM come from arm-none-eabi-size, per-function stack frames from
-fstack-usage/-fcallgraph-info, and the stack ``myogen_step`` actually used
from a high-water mark in the emulated stack.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:  # run from a checkout without installing
    sys.path.insert(0, str(REPO))

from myogen.errors import MyogenError  # noqa: E402
from myogen.firmware import build_firmware, size_report, stack_usage  # noqa: E402

MAGIC_RETURN = 0x0F000000  # an unused page: LR points here, emulation stops here
STACK_BASE = 0x0E000000
STACK_SIZE = 0x10000
STACK_FILL = 0xA5
PAGE = 0x1000
MAX_INSTRUCTIONS_PER_CALL = 5_000_000

# myogen_result_t under the AAPCS: uint8 gesture @0, uint16 scale_q15 @2,
# int32 magnitude @4, uint16 prototype @8; 12 bytes.
RESULT_LAYOUT = np.dtype({"names": ["gesture", "scale_q15", "magnitude", "prototype"],
                          "formats": ["u1", "<u2", "<i4", "<u2"], "offsets": [0, 2, 4, 8], "itemsize": 12})
FRAME_BUDGET_CYCLES = {"120 MHz": 120_000_000 // 200, "20.97 MHz (reset FLL)": 20_971_520 // 200}


def thumb_instruction_count(code: bytes) -> int:
    """Number of Thumb-2 instructions in a run of code (16- and 32-bit encodings)."""
    i = n = 0
    while i + 1 < len(code):
        top5 = code[i + 1] >> 3
        i += 4 if top5 in (0b11101, 0b11110, 0b11111) else 2
        n += 1
    return n


class Cortex_M4:
    """The loadable part of an ELF in unicorn, with a counted function call.

    Each loadable segment is mapped at its run address (so .data already holds
    its initial values, .bss is zero) and, when that differs, also at its
    load address (the flash copy that the startup code copies).
    """

    def __init__(self, elf_path: Path):
        from elftools.elf.elffile import ELFFile
        from unicorn import UC_ARCH_ARM, UC_HOOK_BLOCK, UC_MODE_MCLASS, UC_MODE_THUMB, Uc
        from unicorn import arm_const

        self.arm = arm_const
        self.uc = Uc(UC_ARCH_ARM, UC_MODE_THUMB | UC_MODE_MCLASS)
        self.cpu_model = "unicorn default"
        cpu = getattr(arm_const, "UC_CPU_ARM_CORTEX_M4", None)
        if cpu is not None and hasattr(self.uc, "ctl_set_cpu_model"):
            self.uc.ctl_set_cpu_model(cpu)
            self.cpu_model = "Cortex-M4"

        with open(elf_path, "rb") as fh:
            elf = ELFFile(fh)
            segments = []
            for seg in elf.iter_segments():
                if seg["p_type"] != "PT_LOAD" or not seg["p_memsz"]:
                    continue
                data = seg.data()[: seg["p_filesz"]]
                segments.append((seg["p_vaddr"], seg["p_memsz"], data))  # where it runs
                if data and seg["p_paddr"] != seg["p_vaddr"]:  # .data's initial values in flash
                    segments.append((seg["p_paddr"], len(data), data))
            self.symbols = {}
            symtab = elf.get_section_by_name(".symtab")
            for sym in symtab.iter_symbols():
                kind = sym["st_info"]["type"]
                if sym.name and kind in ("STT_FUNC", "STT_OBJECT"):
                    value = sym["st_value"] & ~1 if kind == "STT_FUNC" else sym["st_value"]  # Thumb bit
                    self.symbols[sym.name] = (value, sym["st_size"])

        ranges = sorted((a & ~(PAGE - 1), (a + n + PAGE - 1) & ~(PAGE - 1)) for a, n, _ in segments)
        ranges.append((STACK_BASE, STACK_BASE + STACK_SIZE))
        ranges.append((MAGIC_RETURN, MAGIC_RETURN + PAGE))
        merged: list[list[int]] = []
        for lo, hi in sorted(ranges):
            if merged and lo <= merged[-1][1]:
                merged[-1][1] = max(merged[-1][1], hi)
            else:
                merged.append([lo, hi])
        for lo, hi in merged:
            self.uc.mem_map(lo, hi - lo)
        for addr, _, data in segments:
            self.uc.mem_write(addr, bytes(data))
        self.uc.mem_write(MAGIC_RETURN, b"\xfe\xe7")  # b . (never executed)

        self.instructions = 0
        self._block_counts: dict[tuple[int, int], int] = {}
        self.uc.hook_add(UC_HOOK_BLOCK, self._on_block)

    def _on_block(self, uc, address, size, _user):
        key = (address, size)
        n = self._block_counts.get(key)
        if n is None:
            n = thumb_instruction_count(bytes(uc.mem_read(address, size)))
            self._block_counts[key] = n
        self.instructions += n

    def symbol(self, name: str) -> tuple[int, int]:
        """(address, size) of a function or object; functions without the Thumb bit."""
        if name not in self.symbols:
            raise MyogenError(f"symbol {name} not found in the ELF")
        return self.symbols[name]

    def reset_stack(self) -> None:
        self.uc.mem_write(STACK_BASE, bytes([STACK_FILL]) * STACK_SIZE)

    def stack_used(self) -> int:
        """Bytes below the stack top written since reset_stack()."""
        data = bytes(self.uc.mem_read(STACK_BASE, STACK_SIZE))
        untouched = len(data) - len(data.lstrip(bytes([STACK_FILL])))
        return STACK_SIZE - untouched

    def call(self, func: str, *args: int) -> int:
        """Run func(args) to its return; the number of instructions it executed."""
        a = self.arm
        addr, _ = self.symbol(func)
        for reg, value in zip((a.UC_ARM_REG_R0, a.UC_ARM_REG_R1, a.UC_ARM_REG_R2, a.UC_ARM_REG_R3), args):
            self.uc.reg_write(reg, value)
        self.uc.reg_write(a.UC_ARM_REG_SP, STACK_BASE + STACK_SIZE)
        self.uc.reg_write(a.UC_ARM_REG_LR, MAGIC_RETURN | 1)
        before = self.instructions
        self.uc.emu_start(addr | 1, MAGIC_RETURN, count=MAX_INSTRUCTIONS_PER_CALL)
        pc = self.uc.reg_read(a.UC_ARM_REG_PC)
        if pc != MAGIC_RETURN:
            raise MyogenError(f"{func} did not return (stopped at 0x{pc:08X}, fault or runaway loop)")
        return self.instructions - before


def synthetic_frames(n: int, channels: int, seed: int = 0) -> np.ndarray:
    """Myo-like int8 frames: rest noise and gesture bursts with per-gesture channel patterns."""
    rng = np.random.default_rng(seed)
    patterns = rng.uniform(0.15, 1.0, size=(6, channels))
    frames = np.empty((n, channels), dtype=np.int8)
    i = 0
    while i < n:
        length = int(rng.integers(200, 400))
        g = int(rng.integers(0, 7))
        sigma = np.full(channels, 2.0) if g == 6 else 45.0 * rng.uniform(0.3, 1.0) * patterns[g]
        seg = rng.normal(0.0, 1.0, size=(length, channels)) * sigma
        frames[i:i + length] = np.clip(np.rint(seg), -128, 127).astype(np.int8)[: n - i]
        i += length
    return frames


def _load_frames(args, channels: int) -> tuple[np.ndarray, str]:
    if args.frames:
        raw = np.fromfile(args.frames, dtype=np.int8)
        if raw.size % channels:
            raise MyogenError(f"{args.frames}: {raw.size} bytes is not a whole number of {channels}-channel frames")
        return raw.reshape(-1, channels)[: args.n_frames], str(args.frames)
    recording = args.recording
    if recording is None:
        demo = REPO / "myogen" / "data" / "demo.npz"
        try:
            from myogen.resources import package_file
            demo = package_file("data", "demo.npz")
        except Exception:  # noqa: BLE001
            pass
        recording = demo if Path(demo).is_file() else None
    if recording is not None:
        emg = np.load(recording)["emg"]
        if emg.ndim == 2 and emg.shape[1] == channels and emg.dtype == np.int8:
            return emg[: args.n_frames], f"{recording} (first {min(len(emg), args.n_frames)} frames)"
    return synthetic_frames(args.n_frames, channels, args.seed), f"synthetic (seed {args.seed})"


def _generated_dir(path: Path, tmp: Path) -> Path:
    """A generated directory for PATH: itself, PATH/generated, or generated from PATH's model."""
    if (path / "myogen.h").is_file():
        return path
    if (path / "generated" / "myogen.h").is_file():
        return path / "generated"
    if (path / "model.json").is_file():
        from myogen.codegen import write_generated
        from myogen.model import load_model
        from myogen.quantize import quantize

        return write_generated(quantize(load_model(path)), tmp / "generated")
    raise MyogenError(f"{path}: neither a generated directory (myogen.h) nor a model directory (model.json)")


def run(elf: Path, frames: np.ndarray, su=None) -> dict:
    """Instructions per frame of myogen_step on frames, plus sizes and stack."""
    emu = Cortex_M4(elf)
    state, state_size = emu.symbol("myogen_app_state")
    frame_addr, channels = emu.symbol("myogen_app_frame")
    result_addr, result_size = emu.symbol("myogen_app_result")
    if frames.shape[1] != channels:
        raise MyogenError(f"the image has {channels} channels, the frames {frames.shape[1]}")
    if result_size != RESULT_LAYOUT.itemsize:
        raise MyogenError(f"myogen_result_t is {result_size} bytes, expected {RESULT_LAYOUT.itemsize}")

    emu.reset_stack()
    init_instructions = emu.call("myogen_init", state)
    counts = np.empty(len(frames), dtype=np.int64)
    results = np.zeros(len(frames), dtype=RESULT_LAYOUT)
    frames = np.ascontiguousarray(frames, dtype=np.int8)
    for k, frame in enumerate(frames):
        emu.uc.mem_write(frame_addr, frame.tobytes())
        counts[k] = emu.call("myogen_step", state, frame_addr, result_addr)
        results[k] = np.frombuffer(bytes(emu.uc.mem_read(result_addr, result_size)), dtype=RESULT_LAYOUT)[0]
    stack_measured = emu.stack_used()

    sizes = size_report(elf)
    report = {
        "elf": str(elf),
        "cpu_model": emu.cpu_model,
        "frames": int(len(frames)),
        "channels": int(channels),
        "state_bytes": int(state_size),
        "instructions_init": int(init_instructions),
        "instructions_per_frame_mean": float(counts.mean()) if len(counts) else 0.0,
        "instructions_per_frame_max": int(counts.max()) if len(counts) else 0,
        "instructions_per_frame_min": int(counts.min()) if len(counts) else 0,
        "flash_bytes": sizes["flash"],
        "ram_bytes": sizes["ram"],
        "size": sizes,
        "stack_measured_bytes": int(stack_measured),
        "myogen_step_size_bytes": int(emu.symbol("myogen_step")[1]),
        "frame_budget_cycles": FRAME_BUDGET_CYCLES,
    }
    if su is not None and Path(su).is_file():
        st = stack_usage(su)
        report["stack_myogen_step_frame_bytes"] = st["myogen_step"]
        report["stack_myogen_step_static_bytes"] = st["myogen_step_worst_case"]
        report["stack_unknown_callees"] = st["myogen_step_unknown_callees"]
        report["stack_max_function"] = [st["max_function"], st["max_bytes"]]
    report["_results"] = results  # decoded myogen_result_t per frame (not printed)
    return report


def _table(report: dict, source: str) -> str:
    rows = [
        ("image", report["elf"]),
        ("frames", f"{report['frames']} from {source}"),
        ("emulated core", f"unicorn, {report['cpu_model']}"),
        ("myogen_init", f"{report['instructions_init']} instructions"),
        ("myogen_step mean", f"{report['instructions_per_frame_mean']:.1f} instructions/frame"),
        ("myogen_step max", f"{report['instructions_per_frame_max']} instructions/frame"),
        ("myogen_step min", f"{report['instructions_per_frame_min']} instructions/frame"),
        ("frame budget", ", ".join(f"{v} cycles at {k}" for k, v in report["frame_budget_cycles"].items())),
        ("flash", f"{report['flash_bytes']} B (text {report['size']['text']} + data {report['size']['data']})"),
        ("RAM (static)", f"{report['ram_bytes']} B (data {report['size']['data']} + bss {report['size']['bss']}),"
                         f" state {report['state_bytes']} B"),
        ("stack measured", f"{report['stack_measured_bytes']} B (myogen_init + myogen_step, high-water mark)"),
    ]
    if "stack_myogen_step_frame_bytes" in report:
        unknown = report["stack_unknown_callees"]
        rows.append(("stack static", f"myogen_step frame {report['stack_myogen_step_frame_bytes']} B, call tree "
                                     f"{report['stack_myogen_step_static_bytes']} B"
                                     + (f" + {', '.join(unknown)}" if unknown else "")))
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("path", nargs="?", type=Path, help="generated directory or model directory")
    p.add_argument("--elf", type=Path, help="use this MK22 image instead of building one")
    p.add_argument("--frames", type=Path, help="raw int8 stream file (MYOGEN_CHANNELS bytes per frame)")
    p.add_argument("--recording", type=Path, help=".npz recording whose 'emg' array is the stream")
    p.add_argument("--n-frames", type=int, default=2000, help="frames to run (default 2000)")
    p.add_argument("--seed", type=int, default=0, help="seed of the synthetic stream")
    p.add_argument("--build-dir", type=Path, help="keep the CMake build tree here")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    args = p.parse_args(argv)
    if (args.path is None) == (args.elf is None):
        p.error("give a generated/model directory or --elf")
    try:
        with tempfile.TemporaryDirectory(prefix="myogen-bench-") as tmp:
            tmp = Path(tmp)
            su = None
            if args.elf is None:
                generated = _generated_dir(args.path.resolve(), tmp)
                paths = build_firmware(generated, tmp / "out", "mk22", build_dir=args.build_dir)
                elf, su = paths["elf"], paths["su"]
            else:
                elf = args.elf
                guess = elf.with_suffix(".su")
                su = guess if guess.is_file() else None
            emu_channels = Cortex_M4(elf).symbol("myogen_app_frame")[1]
            frames, source = _load_frames(args, emu_channels)
            report = run(elf, frames, su)
    except MyogenError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    report.pop("_results")
    report["frames_source"] = source
    if args.json:
        print(json.dumps(report, indent=1, sort_keys=True))
    else:
        print(_table(report, source))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
