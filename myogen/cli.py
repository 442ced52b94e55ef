"""The ``myogen`` command line.

Exit status: 0 success, 2 bad usage or bad input (one line on stderr, no
traceback), 1 internal failure, and for ``verify`` 1 when any frame differs.
Output directories and files are written atomically: a failed run leaves
nothing half-written and an existing output is replaced only with --force.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import re
import shutil
import sys
import tempfile
import time
import warnings
from pathlib import Path

import click
import numpy as np

from . import __version__
from .errors import MyogenError, ParameterError
from .firmware import OPT_LEVELS
from .gestures import parse_gesture_list

FORMAT_CHOICES = ("auto", "myo-readings", "cote-allard", "libemg", "csv", "npz")

DATA_HELP = f"""
\b
SOURCES are session folders or files; several are combined (e.g. several
sessions of one person; repetition r of every source forms CV block r).
Formats ({', '.join(FORMAT_CHOICES[1:])}) are detected from the folder's
files unless --format says. With no SOURCES, the demo recording bundled
with myogen is used (cut from the MIT-licensed myo-readings dataset).
\b
Bad lines: a text file with a few malformed lines (at most 5 or 0.1 % of
its lines, whichever is more) is read with a warning that counts them;
more than that is an error naming the file and the first bad line.
"""


def _fail(message: str, code: int = 2) -> None:
    click.echo(f"myogen: error: {message}", err=True)
    sys.exit(code)


def user_errors(fn):
    """Turn MyogenError into one line on stderr and exit 2; warnings into one line each."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        def show(message, category, filename, lineno, file=None, line=None):
            click.echo(f"myogen: warning: {message}", err=True)

        old = warnings.showwarning
        warnings.showwarning = show
        try:
            return fn(*args, **kwargs)
        except MyogenError as exc:
            _fail(str(exc))
        except KeyboardInterrupt:
            _fail("interrupted", 130)
        finally:
            warnings.showwarning = old

    return wrapper


class Progress:
    """Progress on stderr, silent with --quiet.

    A message ending in ``i/n`` (a fold, a sweep step) is a step of a loop:
    on a terminal it redraws one progress-bar line; in a log (not a
    terminal) every message is its own line, with the elapsed time.
    """

    _STEP = re.compile(r"(.*?)\s*(\d+)/(\d+)$")
    WIDTH = 24

    def __init__(self, quiet: bool):
        self.quiet = quiet
        self.start = time.monotonic()
        self.tty = sys.stderr.isatty()
        self.open_bar = False

    def __call__(self, message: str) -> None:
        if self.quiet:
            return
        stamp = f"[{time.monotonic() - self.start:6.1f}s]"
        step = self._STEP.match(message) if self.tty else None
        if step:
            label, current, total = step.group(1), int(step.group(2)), int(step.group(3))
            filled = self.WIDTH * (current - 1) // max(total, 1)  # step `current` is under way
            bar = "#" * filled + "-" * (self.WIDTH - filled)
            click.echo(f"\r{stamp} {label} [{bar}] {current}/{total}\033[K", err=True, nl=False)
            self.open_bar = True
            return
        if self.open_bar:
            click.echo("", err=True)
            self.open_bar = False
        click.echo(f"{stamp} {message}", err=True)

    def close(self) -> None:
        if self.open_bar:
            click.echo("", err=True)
            self.open_bar = False


# -- shared options ----------------------------------------------------------
def data_options(fn):
    opts = [
        click.option("--format", "fmt", type=click.Choice(FORMAT_CHOICES), default="auto", show_default=True,
                     help="Layout of SOURCES."),
        click.option("--gestures", default=None,
                     help="Comma-separated gestures to keep, in order (e.g. rest,flexion,extension,pronation,"
                          "supination,fist). Aliases work: fist = hand_close = power_grasp, rest = neutral. "
                          "For the LibEMG layout without metadata it names the classes in index order. "
                          "Default: every gesture in the data."),
        click.option("--settle", type=float, default=0.5, show_default=True,
                     help="Seconds dropped after every label change (and at the start of every file): the 1 Hz "
                          "envelope lags the muscle, so those frames still carry the previous gesture."),
        click.option("--feature-rate", type=float, default=50.0, show_default=True,
                     help="Rate (Hz) at which settled frames are used for fitting and scoring; the filter "
                          "always runs on every frame."),
        click.option("--envelope", type=click.Choice(["fixed", "float"]), default="fixed", show_default=True,
                     help="Train on the firmware's fixed-point envelope or on scipy's float envelope."),
    ]
    for opt in reversed(opts):
        fn = opt(fn)
    return fn


def model_options(fn):
    opts = [
        click.option("--reduction", type=click.Choice(["dsm", "lvq3", "none"]), default="dsm", show_default=True,
                     help="Prototype reduction; none keeps every training sample (plain 1-NN)."),
        click.option("--prototypes", type=int, default=None,
                     help="Number of prototypes M (at least one per gesture). Default: one per gesture."),
        click.option("--iterations", type=int, default=40, show_default=True, help="Training iterations."),
        click.option("--iteration-unit", type=click.Choice(["pass", "sample"]), default="pass", show_default=True,
                     help="What one iteration is: a pass over all samples (the paper) or one sample (KEEL)."),
        click.option("--learning-rate", type=float, default=0.01, show_default=True, help="DSM/LVQ3 learning rate."),
        click.option("--init", type=click.Choice(["mean", "median", "random"]), default="mean", show_default=True,
                     help="Prototype initialisation: class means, class medians or stratified random samples."),
        click.option("--metric", type=click.Choice(["euclidean", "manhattan", "chebyshev", "mahalanobis"]),
                     default="euclidean", show_default=True,
                     help="Distance of the nearest-neighbour search (generated into the C; mahalanobis is for "
                          "`myogen evaluate` only)."),
        click.option("--normalize", type=click.Choice(["none", "l1", "l2", "max"]), default="none",
                     show_default=True, help="Feature normalisation before classification."),
        click.option("--gain", type=float, default=2.5, show_default=True,
                     help="Rest gate: rest when the magnitude is below gain x mean rest magnitude; 0 disables."),
        click.option("--offset-divisor", type=float, default=5.0, show_default=True,
                     help="Proportional scale starts at threshold / offset-divisor."),
        click.option("--seed", type=int, default=0, show_default=True, help="Seed for shuffles and random init."),
    ]
    for opt in reversed(opts):
        fn = opt(fn)
    return fn


def _config(**kw):
    from .pipeline import TrainingConfig

    cfg = TrainingConfig(
        settle=kw["settle"], feature_rate=kw["feature_rate"], envelope=kw["envelope"],
        normalize=kw["normalize"], metric=kw["metric"], reduction=kw["reduction"], prototypes=kw["prototypes"],
        iterations=kw["iterations"], iteration_unit=kw["iteration_unit"], learning_rate=kw["learning_rate"],
        init=kw["init"], gain=kw["gain"], offset_divisor=kw["offset_divisor"], seed=kw["seed"],
    )
    cfg.check()
    return cfg


def _load(sources, fmt, gestures, progress):
    from .importers import demo_path, load_sources
    from .recording import select_gestures

    names = parse_gesture_list(gestures) if gestures else None
    paths = list(sources) or [demo_path()]
    if not sources:
        progress(f"no SOURCES given: using the bundled demo recording {demo_path().name}")
    progress(f"reading {len(paths)} source(s)")
    rec = load_sources(paths, None if fmt == "auto" else fmt, class_names=names)
    if names:
        rec = select_gestures(rec, names)
    rec.require_channels(8, "the data")
    progress(f"{rec.n_frames} frames, {rec.n_channels} channels at {rec.sample_rate:g} Hz, "
             f"gestures: {', '.join(rec.gestures)}")
    return rec, paths


def _provenance(rec, paths) -> dict:
    return {
        "sources": [str(p) for p in paths],
        "files": list(rec.sources),
        "frames": rec.n_frames,
        "sample_rate": rec.sample_rate,
        "frames_per_gesture": rec.counts(),
    }


class AtomicDir:
    """Build a directory beside its destination, move it into place at the end."""

    def __init__(self, dest: Path, force: bool, option: str = "--out"):
        self.dest = dest
        if dest.exists() and not force:
            raise ParameterError(f"{option} {dest} already exists (use --force to replace it)")
        if dest.exists() and not dest.is_dir():
            raise ParameterError(f"{option} {dest} exists and is not a directory")
        dest.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}-", dir=dest.parent))

    def commit(self) -> None:
        if self.dest.exists():
            old = self.dest.with_name(f".{self.dest.name}-old-{os.getpid()}")
            os.replace(self.dest, old)
            os.replace(self.tmp, self.dest)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(self.tmp, self.dest)

    def discard(self) -> None:
        shutil.rmtree(self.tmp, ignore_errors=True)


def _write_file_atomic(path: Path, text: str, force: bool, option: str) -> None:
    if path.exists() and not force:
        raise ParameterError(f"{option} {path} already exists (use --force to replace it)")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}-", dir=path.parent)
    try:
        with os.fdopen(fd, "w", newline="") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _pct(v) -> str:
    return "   -  " if v is None else f"{100 * v:5.1f}%"


def _table(result: dict) -> str:
    cols = [("accuracy", "acc"), ("balanced_accuracy", "bal.acc"), ("accuracy_no_gate", "acc(no gate)"),
            ("balanced_accuracy_no_gate", "bal(no gate)"), ("accuracy_fixed", "acc(fixed)"),
            ("active_error", "active err"), ("instability", "instab.")]
    lines = ["method    " + "".join(f"{h:>13}" for _, h in cols)]
    for method, r in result["methods"].items():
        lines.append(f"{method:<10}" + "".join(f"{_pct(r.get(k)):>13}" for k, _ in cols))
    return "\n".join(lines)


# -- commands ----------------------------------------------------------------
@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(__version__, prog_name="myogen")
def main():
    """myogen: from an EMG calibration recording to verified firmware.

    \b
    Typical use:
      myogen train SESSION_DIR --out model/      fit, cross-validate, generate C, build firmware
      myogen evaluate SESSION_DIR --json r.json  compare kNN, DSM, LVQ3, RR, RR-RFF
      myogen verify model/ SESSION_DIR           reference vs native C vs QEMU, bit for bit
    """


@main.command(epilog=DATA_HELP)
@click.argument("sources", nargs=-1, type=click.Path(path_type=Path))
@click.option("--out", "out_dir", required=True, type=click.Path(path_type=Path),
              help="Model directory to write (model.json, generated/, firmware/).")
@click.option("--force", is_flag=True, help="Replace --out if it exists.")
@click.option("--no-firmware", is_flag=True, help="Skip the arm-none-eabi build even if the toolchain is there.")
@click.option("--no-cv", is_flag=True, help="Skip the cross-validation (faster; no accuracy printed).")
@click.option("--quiet", "-q", is_flag=True, help="No progress messages.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as one JSON object instead of text.")
@data_options
@model_options
@user_errors
def train(sources, out_dir, force, no_firmware, no_cv, quiet, as_json, fmt, gestures, **kw):
    """Fit a model on SOURCES and write it, with generated C and firmware, to --out.

    Prints the leave-one-repetition-out accuracy of the configured pipeline
    (float and fixed-point) and a summary of what was written.
    """
    from .codegen import write_generated
    from .pipeline import REDUCTION_OF_METHOD, evaluate, extract_features, fit_model
    from .quantize import quantize

    progress = Progress(quiet)
    config = _config(**kw)
    staging = AtomicDir(out_dir, force)
    try:
        rec, paths = _load(sources, fmt, gestures, progress)
        feats = extract_features(rec, config)
        progress(f"{len(feats.labels)} training frames after a {config.settle:g} s settle trim at "
                 f"{config.feature_rate:g} Hz")
        method = {v: k for k, v in REDUCTION_OF_METHOD.items()}[config.reduction]
        cv = None
        if not no_cv:
            cv = evaluate(feats, config, (method,), progress=progress)
        progress("fitting the final model on all data")
        model = fit_model(feats, config, _provenance(rec, paths))
        if cv is not None:
            r = cv["methods"][method]
            model = dataclasses.replace(model, evaluation={
                "method": method, "folds": cv["folds"],
                **{k: v for k, v in r.items() if k not in ("folds", "confusion")},
                "confusion": r["confusion"],
            })
        fixed = quantize(model)
        for note in fixed.notes:
            progress(f"quantiser: {note}")
        (staging.tmp / "model.json").write_text(model.to_json())
        write_generated(fixed, staging.tmp / "generated")
        firmware = _maybe_build_firmware(staging.tmp, no_firmware, progress)
        staging.commit()
    except BaseException:
        staging.discard()
        raise
    progress.close()
    summary = {
        "model": str(out_dir / "model.json"),
        "gestures": list(model.gestures),
        "prototypes": int(len(model.prototypes)),
        "cross_validation": None if cv is None else {
            "method": method, "folds": cv["folds"],
            **{k: v for k, v in cv["methods"][method].items() if k not in ("folds", "confusion")},
        },
        "generated": str(out_dir / "generated"),
        "fixed_point": {"feature_shift": fixed.feature_shift, "accumulator_bits": fixed.accumulator_bits,
                        "distance_bound": fixed.distance_bound, "notes": list(fixed.notes)},
        "firmware": firmware,
    }
    if as_json:
        click.echo(json.dumps(summary, indent=1, sort_keys=True))
        return
    click.echo(f"model: {out_dir / 'model.json'} ({len(model.gestures)} gestures, "
               f"{len(model.prototypes)} prototypes, {model.metric}, normalise {model.normalization})")
    if cv is not None:
        r = cv["methods"][method]
        click.echo(f"cross-validated ({cv['folds']} folds, leave one repetition out), {method}:")
        click.echo(f"  accuracy {_pct(r['accuracy'])}  balanced {_pct(r['balanced_accuracy'])}  "
                   f"(no rest gate: {_pct(r['accuracy_no_gate'])})")
        if "accuracy_fixed" in r:
            delta = 100 * (r["accuracy_fixed"] - r["accuracy"])
            click.echo(f"  fixed point {_pct(r['accuracy_fixed'])} ({delta:+.2f} points from quantisation; "
                       f"differs from the float model on at most {100 * r['max_fixed_disagreement']:.2f} % of a fold's frames)")
    click.echo(f"generated C: {out_dir / 'generated'} (feature shift {fixed.feature_shift}, "
               f"{fixed.accumulator_bits}-bit distance, bound {fixed.distance_bound})")
    if "skipped" in firmware:
        click.echo(f"firmware: not built: {firmware['skipped']}")
    for image in (v for k, v in firmware.items() if k != "skipped"):
        click.echo(f"firmware: {out_dir / 'firmware' / image['elf']} (flash {image['flash']} B, RAM {image['ram']} B)")


def _maybe_build_firmware(model_dir: Path, skip: bool, progress) -> dict:
    """Build both images into model_dir/firmware; board -> sizes, or {"skipped": why}."""
    if skip:
        return {"skipped": "skipped with --no-firmware"}
    from .firmware import BUILD_TOOLS, build_firmware, missing_tools, size_report

    missing = missing_tools(BUILD_TOOLS)
    if missing:
        return {"skipped": f"{', '.join(missing)} not found; install with apt-get install "
                           "--no-install-recommends gcc-arm-none-eabi libnewlib-arm-none-eabi cmake"}
    images = {}
    for board in ("mk22", "qemu"):
        progress(f"building the {board} image")
        paths = build_firmware(model_dir / "generated", model_dir / "firmware", board)
        size = size_report(Path(paths["elf"]))
        images[board] = {"elf": Path(paths["elf"]).name, "flash": size["flash"], "ram": size["ram"]}
    return images


@main.command(epilog=DATA_HELP)
@click.argument("sources", nargs=-1, type=click.Path(path_type=Path))
@click.option("--methods", default="knn,dsm-knn,lvq3-knn,rr,rr-rff", show_default=True,
              help="Comma-separated methods to compare.")
@click.option("--json", "json_path", type=click.Path(path_type=Path), default=None,
              help="Also write the full results (per fold, confusion matrices, every parameter) as JSON.")
@click.option("--force", is_flag=True, help="Replace --json if it exists.")
@click.option("--quiet", "-q", is_flag=True, help="No progress messages.")
@data_options
@model_options
@click.option("--k", "k", type=int, default=1, show_default=True, help="k of the knn method (the others use 1-NN).")
@click.option("--weighting", type=click.Choice(["uniform", "inv_sqrt", "inverse", "inv_square", "inv_cube"]),
              default="uniform", show_default=True, help="Neighbour weighting of the knn method: 1, 1/sqrt(d), "
              "1/d, 1/d^2 or 1/d^3.")
@click.option("--k-sweep", is_flag=True,
              help="Also sweep kNN accuracy over every k (one sort per query) for every weighting; "
                   "summary printed, curves in --json.")
@user_errors
def evaluate(sources, methods, json_path, force, quiet, fmt, gestures, k, weighting, k_sweep, **kw):
    """Leave-one-repetition-out cross-validation of several methods on SOURCES.

    Reduction and the rest gate are fitted on the training folds only. The
    accuracy is that of the whole configured pipeline, rest gate included
    (--gain 0 to disable); the table also shows it without the gate.
    """
    from .pipeline import evaluate as run_evaluation
    from .pipeline import extract_features

    progress = Progress(quiet)
    config = _config(**kw)
    config.k, config.weighting = k, weighting
    config.check()
    method_list = tuple(m.strip() for m in methods.split(",") if m.strip())
    if json_path is not None and json_path.exists() and not force:
        raise ParameterError(f"--json {json_path} already exists (use --force to replace it)")
    rec, paths = _load(sources, fmt, gestures, progress)
    feats = extract_features(rec, config)
    t0 = time.monotonic()
    result = run_evaluation(feats, config, method_list, progress=progress)
    result["seconds"] = round(time.monotonic() - t0, 3)
    result["provenance"] = _provenance(rec, paths)
    result["myogen_version"] = __version__
    progress.close()
    click.echo(_table(result))
    if k_sweep:
        from .pipeline import k_sweep as run_sweep

        sweep = run_sweep(feats, config, progress=progress)
        progress.close()
        result["k_sweep"] = sweep
        click.echo(f"\nk sweep (no rest gate), k = 1..{sweep['k'][-1]}:")
        click.echo(f"{'metric/weighting':<24}{'k=1':>8}{'best':>8}{'best k':>8}{'k/n':>9}")
        for name, c in sweep["curves"].items():
            click.echo(f"{name:<24}{_pct(c['accuracy_k1']):>8}{_pct(c['best_accuracy']):>8}{c['best_k']:>8}"
                       f"{sweep['relative_k'][c['best_k'] - 1]:>9.4f}")
    if json_path is not None:
        _write_file_atomic(json_path, json.dumps(result, indent=1, sort_keys=True) + "\n", True, "--json")
        progress(f"wrote {json_path}")


def _fixed_model_for(model_dir: Path):
    from .model import load_model
    from .quantize import FixedModel, quantize

    fixed_json = model_dir / "generated" / "fixed_model.json"
    if fixed_json.is_file():
        try:
            return FixedModel.from_dict(json.loads(fixed_json.read_text()), str(fixed_json))
        except (ValueError, TypeError, KeyError) as exc:
            raise MyogenError(f"{fixed_json}: malformed ({exc})") from None
    return quantize(load_model(model_dir))


def _stream(source: Path, fmt: str):
    from .importers import load_sources

    rec = load_sources([source], None if fmt == "auto" else fmt)
    rec.require_int8_range(str(source))
    return rec, rec.emg.astype(np.int8)


@main.command()
@click.argument("model_dir", type=click.Path(path_type=Path))
@click.argument("source", type=click.Path(path_type=Path))
@click.option("--csv", "csv_path", required=True, type=click.Path(path_type=Path), help="CSV file to write.")
@click.option("--format", "fmt", type=click.Choice(FORMAT_CHOICES), default="auto", show_default=True)
@click.option("--force", is_flag=True, help="Replace --csv if it exists.")
@click.option("--quiet", "-q", is_flag=True, help="No progress messages.")
@user_errors
def predict(model_dir, source, csv_path, fmt, force, quiet):
    """Run every frame of SOURCE through the model, in file order.

    Labels are ignored and nothing is trimmed: the frames form one
    continuous stream from power-up. Uses the bit-exact fixed-point
    reference, so the output is what the firmware computes. Writes one row
    per frame, in order, with the columns gesture,scale_q15 (the gesture's
    name; the proportional scale as a Q15 integer, 0..32767 = 0..1).
    """
    from .reference import predict_stream

    fixed = _fixed_model_for(model_dir)
    if csv_path.exists() and not force:
        raise ParameterError(f"--csv {csv_path} already exists (use --force to replace it)")
    progress = Progress(quiet)
    _, frames = _stream(source, fmt)
    progress(f"running {len(frames)} frames through the fixed-point reference")
    results = predict_stream(fixed, frames)
    names = np.asarray(fixed.gestures)
    rows = ["gesture,scale_q15"]
    rows += [f"{g},{s}" for g, s in zip(names[results["gesture"]], results["scale_q15"])]
    _write_file_atomic(csv_path, "\n".join(rows) + "\n", force, "--csv")
    counts = {g: int(c) for g, c in zip(fixed.gestures, np.bincount(results["gesture"], minlength=len(names)))}
    click.echo(f"{len(results)} frames -> {csv_path}: " + ", ".join(f"{g} {c}" for g, c in counts.items()))


@main.command()
@click.argument("model_dir", type=click.Path(path_type=Path))
@click.option("--out", "out_dir", required=True, type=click.Path(path_type=Path), help="Directory for the C files.")
@click.option("--force", is_flag=True, help="Replace --out if it exists.")
@click.option("--accumulator", type=click.Choice(["auto", "32", "64"]), default="auto", show_default=True,
              help="Distance accumulator width: auto takes 32 bits when the proved bound allows.")
@user_errors
def generate(model_dir, out_dir, force, accumulator):
    """Quantise MODEL_DIR's model and write the generated C to --out."""
    from .codegen import write_generated
    from .model import load_model
    from .quantize import quantize

    if out_dir.exists() and not force:
        raise ParameterError(f"--out {out_dir} already exists (use --force to replace it)")
    fixed = quantize(load_model(model_dir), None if accumulator == "auto" else int(accumulator), where=str(model_dir))
    write_generated(fixed, out_dir)
    click.echo(f"generated {out_dir}: {fixed.n_prototypes} prototypes, feature shift {fixed.feature_shift}, "
               f"{fixed.accumulator_bits}-bit distance (bound {fixed.distance_bound})")


@main.command()
@click.argument("generated_dir", type=click.Path(path_type=Path))
@click.option("--board", type=click.Choice(["mk22", "qemu"]), default="mk22", show_default=True)
@click.option("--out", "out_dir", type=click.Path(path_type=Path), default=None,
              help="Where the images go (default: GENERATED_DIR/../firmware).")
@click.option("--force", is_flag=True, help="Replace the board's images if --out already holds them.")
@click.option("--opt", type=click.Choice(OPT_LEVELS), default=None,
              help="Optimisation level instead of the default -O2.")
@click.option("--define", "defines", multiple=True, metavar="NAME[=VALUE]",
              help="Preprocessor definition for every source (repeatable), e.g. --define MYOGEN_PORTABLE.")
@user_errors
def build(generated_dir, board, out_dir, force, opt, defines):
    """Build a firmware image from a generated directory with arm-none-eabi-gcc.

    Every warning in the generated code is an error. A failed build prints
    its first error and the path of the kept log; nothing in --out changes.
    """
    from .firmware import build_firmware, check_define, check_generated_dir, size_report

    check_generated_dir(generated_dir)
    out_dir = out_dir or generated_dir.resolve().parent / "firmware"
    _check_build_out(out_dir, board, force)
    defines = [check_define(d, "--define") for d in defines]
    # build_firmware checks the model's sample rate against the board's, then the tools, before CMake
    paths = build_firmware(generated_dir, out_dir, board, opt=opt, defines=defines)
    size = size_report(Path(paths["elf"]))
    for kind, p in sorted(paths.items()):
        click.echo(f"{kind}: {p}")
    click.echo(f"flash {size['flash']} B, RAM {size['ram']} B")


def _check_build_out(out_dir: Path, board: str, force: bool) -> None:
    """Refuse an --out that cannot take the images, or that holds them already without --force."""
    from .firmware import image_files

    existing = out_dir
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise ParameterError(f"--out {out_dir}: {existing} is not a directory")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ParameterError(f"--out {out_dir}: {existing} is not writable")
    if existing == out_dir and not force:
        present = [name for name in image_files(board) if os.path.lexists(out_dir / name)]
        if present:
            raise ParameterError(f"--out {out_dir} already holds {present[0]} (use --force to replace "
                                 f"the {board} images)")


@main.command()
@click.argument("model_dir", type=click.Path(path_type=Path))
@click.argument("source", type=click.Path(path_type=Path))
@click.option("--format", "fmt", type=click.Choice(FORMAT_CHOICES), default="auto", show_default=True)
@click.option("--no-qemu", is_flag=True, help="Compare the reference with the native build only.")
@click.option("--json", "json_out", is_flag=True, help="Print the report as JSON.")
@click.option("--quiet", "-q", is_flag=True, help="No progress messages.")
@user_errors
def verify(model_dir, source, fmt, no_qemu, json_out, quiet):
    """Run SOURCE through the reference, the native C and the QEMU image; compare.

    Every field of every frame's result must agree bit for bit. Exit 1 on
    any mismatch. The QEMU image is taken from MODEL_DIR/firmware (built
    if missing and the toolchain is there).
    """
    from .native import load_native
    from .reference import predict_stream

    generated = model_dir / "generated"
    fixed = _fixed_model_for(model_dir)
    progress = Progress(quiet)
    _, frames = _stream(source, fmt)
    progress(f"reference: {len(frames)} frames")
    reference = predict_stream(fixed, frames)
    report = {"frames": int(len(frames)), "targets": {}}
    progress("native build (cffi)")
    report["targets"]["native"] = _compare(reference, load_native(generated).run(frames))
    if not no_qemu:
        progress("QEMU image (mps2-an386)")
        report["targets"]["qemu"] = _qemu_compare(model_dir, generated, frames, reference)
    mismatches = sum(t.get("mismatches", 0) for t in report["targets"].values())
    report["mismatches"] = mismatches
    if json_out:
        click.echo(json.dumps(report, indent=1, sort_keys=True))
    else:
        for name, t in report["targets"].items():
            if "skipped" in t:
                click.echo(f"{name:>7}: skipped ({t['skipped']})")
            else:
                click.echo(f"{name:>7}: {t['compared']} frames compared, {t['mismatches']} mismatches"
                           + (f" (first at frame {t['first_mismatch']})" if t["mismatches"] else ""))
    sys.exit(1 if mismatches else 0)


def _compare(reference: np.ndarray, other: np.ndarray) -> dict:
    n = min(len(reference), len(other))
    bad = np.flatnonzero(reference[:n] != other[:n])
    out = {"compared": int(n), "mismatches": int(len(bad) + abs(len(reference) - len(other)))}
    if len(bad):
        out["first_mismatch"] = int(bad[0])
    return out


def _qemu_compare(model_dir: Path, generated: Path, frames, reference) -> dict:
    from .firmware import arm_toolchain_available, build_firmware, qemu_available
    from .qemu import run_qemu

    if not qemu_available():
        return {"skipped": "qemu-system-arm is not installed"}
    elf = model_dir / "firmware" / "myogen-qemu.elf"
    if not elf.is_file():
        if not arm_toolchain_available():
            return {"skipped": "no QEMU image and arm-none-eabi-gcc is not installed"}
        with tempfile.TemporaryDirectory() as tmp:
            elf = Path(build_firmware(generated, Path(tmp), "qemu")["elf"])
            return _compare(reference, run_qemu(elf, frames))
    return _compare(reference, run_qemu(elf, frames))


if __name__ == "__main__":  # pragma: no cover
    main()
