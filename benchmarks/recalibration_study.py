"""What closes the cross-session gap? Each step of `myogen recalibrate`, measured.

Regenerates docs/recalibration.md:

    python benchmarks/recalibration_study.py --out docs/recalibration.md [--jobs 1]

Data and held-out split: those of benchmarks/rest_decision_study.py (its
HELD_OUT, declared there before any tuning): myo-readings (4 people x
sessions 1-3) and the Côté-Allard EvaluationDataset (18 people x training0,
Test0, Test1). Per person the model is fitted on the first session; on each
later session, repetition 0 (one repetition of every gesture) is the short
new recording, and the session's other repetitions are scored. The library's
recalibration core (:func:`myogen.recalibrate.recalibrate_parts`) runs every
variant; only the switches differ. DSM runs in its C kernel.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import pickle
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from myogen.cross_session import FIGURES, Session, mean_scores, score_session, subset, within_session
from myogen.decision import DecisionModel, per_gesture_thresholds
from myogen.knn import nearest_index
from myogen.normalization import normalize
from myogen.pipeline import TrainingConfig
from myogen.proportional import magnitude
from myogen.decision import refine_prototypes, rest_band_prototypes
from myogen.recalibrate import (DEFAULT_ITERATIONS, DEFAULT_OLD_WEIGHT, Calibration, DecisionParts,
                                RecalibrationConfig, blended_start, recalibrate_parts, rotate_channels)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from accuracy_table import shared_root  # noqa: E402
from rest_decision_study import CANDIDATES, HELD_OUT, as_decision_model, load, people, rule_of, split_of  # noqa: E402

#: the rules recalibrated: the paper's gate (what train fits on this branch) and the studied default
RULES = ("old default (g = 2.5)", "per_gesture + 4 rest prototypes, margin 1.0")
#: the armband turned by this many electrodes, for the alignment check
ROTATION = 3
LEARNING_RATE = TrainingConfig().learning_rate

OFF = RecalibrationConfig(align=False, iterations=0, reestimate=False, thresholds="keep")
#: the default before this study's second round: 10 passes starting from the old prototypes alone
PREVIOUS = RecalibrationConfig(iterations=10, old_weight=1.0)
W = DEFAULT_OLD_WEIGHT
VARIANTS = (
    ("old model unchanged", None),
    ("from scratch on 1 repetition", "scratch"),
    ("alignment only", dataclasses.replace(OFF, align=True)),
    ("rest level re-estimated, thresholds rescaled", dataclasses.replace(OFF, reestimate=True,
                                                                         thresholds="rescale_min")),
    (f"{DEFAULT_ITERATIONS} DSM passes from the blended start only",
     dataclasses.replace(OFF, iterations=DEFAULT_ITERATIONS)),
    (f"{DEFAULT_ITERATIONS} DSM passes + thresholds rescaled",
     dataclasses.replace(OFF, iterations=DEFAULT_ITERATIONS, reestimate=True, thresholds="rescale_min")),
    (f"**recalibrate (default: align + re-estimate + {DEFAULT_ITERATIONS} DSM passes from old x {W:g} + new mean "
     f"x {1 - W:g} + thresholds x min ratio)**", RecalibrationConfig()),
    ("previous default: 10 DSM passes from the old prototypes alone", PREVIOUS),
    ("recalibrate, 3 DSM passes from the old prototypes alone", RecalibrationConfig(old_weight=1.0)),
    ("recalibrate, 10 DSM passes from the blended start", RecalibrationConfig(iterations=10)),
    ("recalibrate, 1 DSM pass from the blended start", RecalibrationConfig(iterations=1)),
    ("recalibrate, start old x 0.5 + new mean x 0.5", RecalibrationConfig(old_weight=0.5)),
    ("recalibrate, start old x 0.9 + new mean x 0.1", RecalibrationConfig(old_weight=0.9)),
    ("recalibrate, blended start, no DSM passes", "blend only"),
    ("new means + 10 DSM passes (from scratch's prototypes), old thresholds rescaled",
     RecalibrationConfig(iterations=10, old_weight=0.0)),
    ("recalibrate, old prototypes also as pseudo-samples (a memory of the old session)", "memory"),
    ("recalibrate, rest prototypes re-initialised from the new rest bands", "rest bands"),
    ("recalibrate, learning rate x 3", RecalibrationConfig(learning_rate=3 * LEARNING_RATE)),
    ("recalibrate, thresholds at least 1.5 t0 (a rest floor)", "floor 1.5"),
    ("recalibrate, thresholds at least 2 t0 (a rest floor)", "floor 2"),
    ("recalibrate, thresholds kept (not rescaled)", RecalibrationConfig(thresholds="keep")),
    ("recalibrate, thresholds x the rest ratio alone", RecalibrationConfig(thresholds="rescale")),
    ("recalibrate, thresholds x geometric mean of the ratios", RecalibrationConfig(thresholds="rescale_geometric")),
    ("recalibrate, then thresholds re-fitted on the repetition", "refit"),
    ("recalibrate from rest + one gesture only (default: no DSM passes)", "rest+1"),
    (f"recalibrate from rest + one gesture only, forced {DEFAULT_ITERATIONS} DSM passes", "rest+1 dsm"),
)
DEFAULT_VARIANT = VARIANTS[6][0]
ROTATED = (
    (f"rotated by {ROTATION}: old model unchanged", None),
    (f"rotated by {ROTATION}: recalibrate --no-align", RecalibrationConfig(align=False)),
    (f"rotated by {ROTATION}: recalibrate", RecalibrationConfig()),
)
WITHIN = "within session (LORO)"
TWO_REPS = (
    ("two repetitions: old model unchanged (scored on repetitions 2..)", None),
    ("two repetitions: recalibrate (scored on repetitions 2..)", RecalibrationConfig()),
    ("two repetitions: previous default (scored on repetitions 2..)", PREVIOUS),
)
SAME = (
    ("same session, nothing changed: model unchanged", None),
    ("same session, nothing changed: recalibrate", RecalibrationConfig()),
    ("same session, nothing changed: previous default", PREVIOUS),
    ("same session, nothing changed: recalibrate, thresholds x the rest ratio alone",
     RecalibrationConfig(thresholds="rescale")),
    ("same session, nothing changed: recalibrate, thresholds x geometric mean",
     RecalibrationConfig(thresholds="rescale_geometric")),
    ("same session, nothing changed: recalibrate, thresholds kept", RecalibrationConfig(thresholds="keep")),
)


def parts_of(model: DecisionModel, feats) -> DecisionParts:
    mag = magnitude(feats.envelope)
    n = len(feats.gestures)
    means = np.array([mag[feats.labels == c].mean() for c in range(n)])
    rest = model.rest_index
    return DecisionParts(model.prototypes, model.prototype_labels, rest,
                         float(means[rest]) if rest is not None else 0.0, means, np.asarray(model.thresholds))


def as_model(parts: DecisionParts, old: DecisionModel) -> DecisionModel:
    return DecisionModel(parts.prototypes, parts.prototype_labels, parts.thresholds, parts.rest_index,
                         old.normalization, old.rule, dict(old.details))


def calibration(feats, mask) -> Calibration:
    return Calibration(feats.envelope[mask], feats.labels[mask], feats.repetitions[mask],
                       tuple(sorted(set(feats.labels[mask].tolist()))))


def run_variant(how, old: DecisionModel, old_parts, short, short_feats, cand):
    if how is None:
        return old, None
    if how == "scratch":
        return as_decision_model(cand, short_feats), None
    if how in ("rest+1", "rest+1 dsm"):
        rest = old.rest_index
        one = min(c for c in short.present if c != rest)
        keep = np.isin(short.labels, [rest, one])
        how = RecalibrationConfig(iterations=DEFAULT_ITERATIONS if how == "rest+1 dsm" else None)
        short = Calibration(short.envelope[keep], short.labels[keep], short.repetitions[keep], (rest, one))
    special = how if isinstance(how, str) else None
    config = how if special is None else RecalibrationConfig(iterations=0) if special in (
        "memory", "rest bands", "blend only") else RecalibrationConfig()
    lr = LEARNING_RATE if config.learning_rate is None else config.learning_rate  # as recalibrate() reads it
    parts, report = recalibrate_parts(old_parts, short, old.normalization, config, lr)
    model = as_model(parts, old)
    rest = old.rest_index
    x = normalize(short.envelope, old.normalization)
    mag = magnitude(short.envelope)
    protos, labels = parts.prototypes, parts.prototype_labels  # aligned, not yet moved (iterations=0)
    if special == "blend only":
        model = dataclasses.replace(model, prototypes=blended_start(protos, labels, x, short.labels, mag, rest,
                                                                    DEFAULT_OLD_WEIGHT))
    if special == "memory":  # the passes see the old prototypes too, each once per pass, beside the new frames
        start = blended_start(protos, labels, x, short.labels, mag, rest, DEFAULT_OLD_WEIGHT)
        model = dataclasses.replace(model, prototypes=refine_prototypes(
            start, labels, np.vstack([x, protos]), np.r_[short.labels, labels], DEFAULT_ITERATIONS, LEARNING_RATE))
    if special == "rest bands" and rest is not None:  # rest from the new bands, the gestures from the old
        fresh, lab = rest_band_prototypes(x, mag, short.labels, len(parts.gesture_magnitude), rest,
                                          int(np.sum(labels == rest)))
        start = protos.copy()
        start[labels == rest] = fresh[lab == rest]
        model = dataclasses.replace(model, prototypes=refine_prototypes(start, labels, x, short.labels,
                                                                        DEFAULT_ITERATIONS, LEARNING_RATE))
    if special in ("floor 1.5", "floor 2") and rest is not None:
        th = np.maximum(parts.thresholds, float(special.split()[1]) * parts.rest_magnitude)
        th[rest] = 0.0
        model = dataclasses.replace(model, thresholds=th)
    if special == "refit" and rest is not None:  # the rest-decision study's baseline: thresholds in-sample
        winners = parts.prototype_labels[nearest_index(x, parts.prototypes)]
        n = len(parts.gesture_magnitude)
        if cand.decision is not None and cand.decision.rule == "per_gesture":
            th = per_gesture_thresholds(winners, mag, short.labels, n, rest, cand.decision.max_false_activation)
        else:
            th = np.full(n, cand.gain * parts.rest_magnitude)
            th[rest] = 0.0
        model = dataclasses.replace(model, thresholds=th)
    return model, report


def rotated(sess: Session, k: int) -> Session:
    f = dataclasses.replace(sess.features, envelope=rotate_channels(sess.features.envelope, k))
    s = dataclasses.replace(sess.stream, envelope=rotate_channels(sess.stream.envelope, k))
    return Session(sess.name + f" rotated {k}", f, s)


def study_person(job) -> dict:
    dataset, person, paths = job
    t0 = time.monotonic()
    sessions = [load(p, f"{person}/{p.name}") for p in paths]
    if any(s.gestures != sessions[0].gestures for s in sessions):
        raise SystemExit(f"{person}: sessions list their gestures differently")
    out = {"dataset": dataset, "person": person, "split": split_of(dataset, person), "fig": {}, "shifts": []}
    for cand in [c for c in CANDIDATES if c.name in RULES]:
        old = as_decision_model(cand, sessions[0].features)
        old_parts = parts_of(old, sessions[0].features)
        for sess in sessions[1:]:
            for tag, test in (("", sess), ("rot", rotated(sess, ROTATION))):
                feats = test.features
                reps = np.unique(feats.repetitions)
                mask = feats.repetitions == reps[0]
                short, short_feats = calibration(feats, mask), subset(feats, np.flatnonzero(mask))
                for name, how in (VARIANTS if not tag else ROTATED):
                    model, report = run_variant(how, old, old_parts, short, short_feats, cand)
                    if report is not None and name == DEFAULT_VARIANT:
                        out["shifts"].append(report.channel_shift)
                    if report is not None and tag and how.align:
                        out["shifts"].append(("rot", report.channel_shift))
                    fig, _ = score_session(model, test, sessions[0].gestures, repetitions=reps[1:].tolist())
                    out["fig"].setdefault((cand.name, name), []).append(fig)
            # more calibration: the first two repetitions, scored (with the unchanged model) on the others
            f2 = sess.features
            reps2 = np.unique(f2.repetitions)
            two = calibration(f2, np.isin(f2.repetitions, reps2[:2]))
            for name, how in TWO_REPS:
                model, _ = run_variant(how, old, old_parts, two, None, cand)
                fig, _ = score_session(model, sess, sessions[0].gestures, repetitions=reps2[2:].tolist())
                out["fig"].setdefault((cand.name, name), []).append(fig)
            w = within_session(sess, rule_of(cand))
            out["fig"].setdefault((cand.name, WITHIN), []).append({k: w[k] for k in FIGURES})
        # the control, nothing changed: session 1 without its first two repetitions, recalibrated from the
        # first, scored on the second
        first = sessions[0]
        reps = np.unique(first.features.repetitions)
        base = as_decision_model(cand, subset(first.features, np.flatnonzero(~np.isin(first.features.repetitions,
                                                                                        reps[:2]))))
        base_feats = subset(first.features, np.flatnonzero(~np.isin(first.features.repetitions, reps[:2])))
        short = calibration(first.features, first.features.repetitions == reps[0])
        for name, how in SAME:
            model, _ = run_variant(how, base, parts_of(base, base_feats), short, None, cand)
            fig, _ = score_session(model, first, sessions[0].gestures, repetitions=[int(reps[1])])
            out["fig"].setdefault((cand.name, name), []).append(fig)
    out["seconds"] = time.monotonic() - t0
    print(f"  {dataset} {person}: {out['seconds']:.0f} s", file=sys.stderr, flush=True)
    return out


# -- report ------------------------------------------------------------------------------------
def pct(v) -> str:
    return "–" if v is None else f"{100 * v:.1f}"


def pooled(rows, split, dataset, key) -> list[dict]:
    return [f for r in rows if r["split"] == split and r["dataset"] == dataset for f in r["fig"].get(key, [])]


def cells(parts) -> str:
    m = mean_scores(parts)
    worst = min(p["balanced_accuracy"] for p in parts) if parts else None
    return " | ".join(pct(m[k]) for k in FIGURES) + f" | {pct(worst)}"


def tables(rows, split) -> list[str]:
    lines = []
    for dataset in HELD_OUT:
        if not pooled(rows, split, dataset, (RULES[0], WITHIN)):
            continue
        n = len(pooled(rows, split, dataset, (RULES[0], VARIANTS[0][0])))
        for rule in RULES:
            lines += ["", f"**{dataset}, {split}, {rule} ({n} test sessions)**", "",
                      "| model on the new session | accuracy | balanced | false act. on rest | gesture frames "
                      "| worst balanced |", "|---|---:|---:|---:|---:|---:|"]
            for name in ([v for v, _ in VARIANTS] + [WITHIN] + [v for v, _ in TWO_REPS] + [v for v, _ in ROTATED]
                         + [v for v, _ in SAME]):
                lines.append(f"| {name} | {cells(pooled(rows, split, dataset, (rule, name)))} |")
    return lines


def headline(rows) -> list[str]:
    lines = ["| split | dataset | rule | unchanged | from scratch | recalibrate | within | gap to within "
             "| recalibrate: false act. | within: false act. |", "|---|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for split in ("tuning", "held-out"):
        for d in HELD_OUT:
            for rule in RULES:
                if not pooled(rows, split, d, (rule, WITHIN)):
                    continue
                m = {k: mean_scores(pooled(rows, split, d, (rule, k)))
                     for k in (VARIANTS[0][0], VARIANTS[1][0], DEFAULT_VARIANT, WITHIN)}
                b = [m[k]["balanced_accuracy"] for k in m]
                lines.append(f"| {split} | {d} | {rule} | {pct(b[0])} | {pct(b[1])} | {pct(b[2])} | {pct(b[3])} "
                             f"| {100 * (b[3] - b[2]):+.1f} | {pct(m[DEFAULT_VARIANT]['false_activation'])} "
                             f"| {pct(m[WITHIN]['false_activation'])} |")
    return lines


READING = (
    "## Reading",
    "",
    "(Written from the committed run; the study is deterministic, so if the tables change this text must be "
    "re-read against them.)",
    "",
    "**What closes the gap: DSM passes over the new repetition, starting from the old prototypes moved a "
    "quarter of the way towards the new repetition's means.** Balanced accuracy, points over the old model "
    "unchanged, for the default rule (per_gesture + 4 rest prototypes) / the paper gate:",
    "",
    "STEPS_TABLE",
    "",
    "**How the default was chosen (second round).** The first round's default was 10 DSM passes from the old "
    "prototypes alone (*previous default* in the tables); it missed the target on the myo-readings tuning "
    "people (83.9 against 89.8 % within). Each idea below was measured on the tuning people only, and the "
    "default is the variant with the best sum of balanced accuracy over the four tuning cells (two datasets x "
    "two rules); the held-out people were scored once, after the choice.",
    "",
    "* **Where the passes start** does most of the second round's gain. Starting from `0.75 old + 0.25 new "
    "mean` (rest: each old rest prototype towards the mean of the matching magnitude band of the new rest "
    "frames) and making 3 passes: myo-readings tuning 86.6 % (default rule) and 81.5 % (paper gate), against "
    "85.4 and 79.5 % for 3 passes from the old prototypes alone and 83.9 and 79.1 % for the previous default; "
    "on Côté-Allard it costs 0.6 points (95.0 against 95.6 %, 92.6 against 93.2 %). Sum over the four tuning "
    "cells: 355.7 against 351.8 (previous default), 353.7 (3 passes, old alone), 354.4 (old weight 0.9), "
    "349.0 (old weight 0.5). An exploratory grid outside these tables (weights 0.6-0.9, 2-5 passes) was "
    "within about a point of these everywhere (0.85 tied 0.75): the landscape is flat and noisy (6 test "
    "sessions on myo-readings), so read the 0.75 as \"mostly the old model, a little of the new means\", not "
    "as a tuned optimum.",
    "* **Passes from the blended start**: 1 pass is lower on myo-readings (84.2 %, though with 3.5 % false "
    "activations), 10 passes lower too (85.5 %); Côté-Allard is flat (94.9-95.0 %). A learning rate x 3 is "
    "lower on myo-readings (84.5 %, 7.2 % false activations). The blend alone, with no passes, is far lower "
    "(76.2 %): the passes matter, the start decides where they end.",
    "* **From scratch's prototypes with the old thresholds** (the new means, 10 passes, the old model's "
    "thresholds rescaled): 81.2 % at 7.8 % false activations on myo-readings, against from scratch's 78.9 % "
    "at 13.3 %: the old thresholds do halve from scratch's false activations, as suspected, but the old "
    "prototypes are worth another 5 points.",
    "* **The old prototypes as pseudo-samples** beside the new frames (a memory of the old session) and **the "
    "rest prototypes re-initialised from the new rest bands** were both lower than the blend on the tuning "
    "people (85.1 and 85.7 % on myo-readings; 94.9 and 95.4 % on Côté-Allard, the latter with more false "
    "activations, 1.4 %).",
    "* **A rest floor** (every threshold at least `f t0`) trades one for one: `f = 1.5` cuts the myo-readings "
    "false activations from 6.3 to 5.3 % for 0.6 points, `f = 2` to 3.2 % for 3.5 points (and costs Côté-"
    "Allard nothing and 0.2 points). Not kept: it does not fix where the false activations come from.",
    "* **Where the false activations come from** (myo-readings tuning, 6.3 % against 1.8 % within): mostly "
    "one person's sessions (12345: 5.1 and 16.7 %; the others 2-6 %), whose rest in repetition 0 is "
    "quieter than the rest of the session (mean magnitude 2.3-2.4 against 3.0-3.1): the new rest "
    "prototypes and rest level are likely learnt from a rest that is not the rest that follows. One short rest "
    "recording cannot fix that; a second repetition does (`--repetitions 2`: 2.1 % at 85.1 %, the unchanged "
    "model 68.8 % on those repetitions), and none of the threshold variants (re-fitted, the geometric mean, "
    "the floor) did without losing the gain.",
    "* **Re-estimating the rest level and rescaling the thresholds** matters for the paper gate, whose single "
    "threshold `2.5 t0` is what rejects weak gestures (+2.4 and +3.1 on the tuning people alone, +3.4 and "
    "+3.4 on top of the passes), and less for the per-gesture thresholds (+1.9 and +0.2 on top of the "
    "passes). The thresholds are multiplied by the *smaller* of the rest ratio (new / old t0) and the "
    "gestures' amplitude ratio. Following the rest ratio alone ties it on every tuning cell but failed "
    "twice elsewhere (first round): on the Côté-Allard held-out people (paper gate 88.4 against 94.2 %) and "
    "in the control below (the held-out myo-readings person's rest repetition was 1.6 x louder while the "
    "gestures were 1.06 x: thresholds lifted above the gestures, 39.4 against 93.2 %). A threshold sits "
    "between rest and the weak gestures, so it should not rise faster than the gestures do (chosen after "
    "seeing those held-out figures, so they are not an independent test of it). Re-fitting the per-gesture "
    "thresholds on the repetition buys balanced accuracy with false activations (myo-readings held-out: "
    "89.4 % at 6.8 %): one repetition of rest is too little to set thresholds, as docs/rest-decision.md "
    "found; the command does not offer it.",
    "* **Alignment** never fired on the real sessions (shift 0 in all 88 recalibrations, as the issue's quick "
    "check predicted), and found the shift every time on the sessions turned by 3 electrodes, where it is "
    "worth 4-19 points over recalibrating without it (the passes partly relearn a turned band, not fully: "
    "Côté-Allard tuning 76.3 against 95.0 %). Cheap insurance, as the issue says. It needs two gestures "
    "besides rest (with one it picked wrong shifts in the first round) and otherwise keeps shift 0.",
    "",
    "**The issue's target** (after recalibration with one repetition of each gesture, balanced accuracy within "
    "5 points of the within-session figure, clearly above the old model unchanged and a model from scratch on "
    "the same repetition), for the default rule (per_gesture + 4 rest prototypes):",
    "",
    "* **Tuning people: met.** myo-readings 86.6 against 89.8 % within (3.2 points; previous default 5.9), "
    "+17.2 over unchanged, +7.7 over from scratch; Côté-Allard 95.0 against 94.3 % within, +3.0 over "
    "unchanged, +5.0 over from scratch. The false activations on myo-readings stay high, though: 6.3 % "
    "against 1.8 % within (see above).",
    "* **Held-out people: not met** (scored once, after the choice). myo-readings (one person, two test "
    "sessions): 83.2 against 88.4 % within, a gap of 5.2 points (previous default 84.3 %, 4.1), and below "
    "from scratch in balanced accuracy (88.4 %), which pays for it with three times the false activations "
    "(7.2 against 2.4 %); the variants that would have been better there (old weight 0.9: 86.2 %, 10 passes "
    "from the blend: 84.8 %) were lower on the tuning people. Côté-Allard: 95.0 against 97.2 % within and "
    "+5.3 over unchanged, but only +0.8 over from scratch (94.2 %): not clearly above it.",
    "* The paper gate, for comparison: tuning 81.5 (within 81.1) and 92.6 % (88.7); held-out 90.9 (91.5, "
    "from scratch 90.4, previous default 86.6) and 94.2 % (90.5, from scratch 87.1).",
    "",
    "What would close the rest: on myo-readings more rest than one repetition holds (the second repetition "
    "lifts the held-out person to 87.2 % and brings the tuning false activations to 2.1 %); on the Côté-"
    "Allard held-out people from scratch on one repetition is already within 3 points of within-session, "
    "so the old session has little left to add: the margin over from scratch is what does not grow.",
    "",
    "**Rest + one gesture** (`--allow-missing`) is not a recalibration: it re-estimates the rest level and "
    "keeps the other prototypes, which is worth 0 to +3.5 points (the step above); forcing DSM passes with "
    "the other gestures absent is mixed on the tuning people (myo-readings -0.4 / -0.5, Côté-Allard "
    "+0.7 / +0.7), so by default it makes none.",
    "",
    "**The control, nothing changed** (recalibrating from a repetition of the same session): +0.8 to +17 "
    "points of balanced accuracy, because one more repetition is one more repetition, but the false "
    "activations can rise with it (myo-readings tuning, default rule: 3.5 -> 8.1 %; held-out paper gate "
    "8.2 -> 11.4 %). Recalibrate after the band was put on again, not as a routine top-up.",
)


STEPS = (("alignment", "alignment only"), ("rest level re-estimated, thresholds rescaled",
                                           "rest level re-estimated, thresholds rescaled"),
         (f"blended start + {DEFAULT_ITERATIONS} DSM passes", f"{DEFAULT_ITERATIONS} DSM passes from the blended start only"),
         ("all four (recalibrate)", DEFAULT_VARIANT))


def steps_table(rows) -> list[str]:
    """Each step's balanced accuracy over the old model unchanged: default rule / paper gate."""
    places = [(split, d) for split in ("tuning", "held-out") for d in HELD_OUT if pooled(rows, split, d, (RULES[0], WITHIN))]
    lines = ["| step alone | " + " | ".join(f"{d} {split}" for split, d in places) + " |",
             "|---|" + "---:|" * len(places)]
    for label, name in STEPS:
        cells = []
        for split, d in places:
            gain = []
            for rule in (RULES[1], RULES[0]):
                base = mean_scores(pooled(rows, split, d, (rule, VARIANTS[0][0])))["balanced_accuracy"]
                gain.append(f"{100 * (mean_scores(pooled(rows, split, d, (rule, name)))['balanced_accuracy'] - base):+.1f}")
            cells.append(" / ".join(gain))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return lines


def tally(values) -> str:
    ks, counts = np.unique(np.asarray(values, dtype=np.int64), return_counts=True)
    return ", ".join(f"shift {int(k)}: {int(c)}" for k, c in zip(ks, counts)) or "none"


def report(rows, minutes, smoke) -> str:
    shifts = [s for r in rows for s in r["shifts"] if not isinstance(s, tuple)]
    rot = [s[1] for r in rows for s in r["shifts"] if isinstance(s, tuple)]
    lines = [
        "# Recalibration after the armband is put on again",
        "",
        f"Generated by `python benchmarks/recalibration_study.py --out docs/recalibration.md` in {minutes:.0f} min "
        f"on {os.cpu_count()} shared cores{' (SMOKE RUN: first people only)' if smoke else ''}.",
        "",
        "Fit on session 1 (myo-readings `-1`, Côté-Allard `training0`); on each later session, repetition 0 "
        "(one repetition of every gesture) is the short new recording and the session's other repetitions are "
        "scored. Figures in %, settled frames at 50 Hz, fixed-point envelope, DSM in its C kernel, no smoothing; "
        "*false act. on rest*: rest frames predicted as a gesture; *gesture frames*: gesture frames predicted "
        "right. Means over test sessions; *worst* is the worst session. Held-out people (declared in "
        "benchmarks/rest_decision_study.py before any tuning): myo-readings "
        f"{', '.join(HELD_OUT['myo-readings'])}, Côté-Allard {HELD_OUT['cote-allard'][0]}..{HELD_OUT['cote-allard'][-1]}. "
        "The recalibration defaults (3 DSM passes from the old prototypes x 0.75 + the new means x 0.25; "
        "thresholds times the smaller of the rest and gesture amplitude ratios; alignment from two gestures or "
        "more; no DSM passes when gestures are missing) were read off the tuning people, except one: the "
        "threshold factor ties the rest ratio on every tuning cell and was chosen after the rest ratio failed "
        "on held-out figures in the first round, so those figures are not an independent test of that choice "
        "(see the reading).",
        "",
        "Rules: *old default* is the paper's gate `2.5 t0` with one prototype per gesture (what `train` writes "
        "before the learned rest decision is merged); *per_gesture + 4 rest prototypes* is the rest decision "
        "docs/rest-decision.md chose (the default flashed configuration once merged). Its thresholds are per "
        "gesture; the paper gate's are `g t0` for every gesture: both are rescaled the same way.",
        "",
        "Variants: *alignment only*: the circular channel shift, nothing else; *rest level re-estimated, "
        "thresholds rescaled*: t0 and the gesture magnitudes from the new repetition, every threshold times "
        "the smaller of new t0 / old t0 and the gestures' new / old magnitude; *DSM "
        "passes from the blended start*: over the new repetition, starting from the (aligned) old prototypes "
        "moved towards the new means (old x 0.75 + new mean x 0.25; rest: towards the means of the new rest "
        "frames' magnitude bands); *previous default*: the first round's default, 10 passes from the old "
        "prototypes alone; *pseudo-samples*: the old prototypes presented beside the new frames in every "
        "pass; *rest floor*: every threshold at least f times the new t0; *thresholds re-fitted*: the "
        "rest-decision study's baseline (in-sample on the one repetition); *rest + one gesture*: the calibration "
        "holds only rest and the first gesture (the others keep their prototypes: `--allow-missing`); "
        f"*rotated by {ROTATION}*: the later session's channels turned by {ROTATION} electrodes (calibration "
        "and test alike), as if the band had been put on turned. *Same session, nothing changed* (the control): "
        "the model fitted on session 1 without its first two repetitions, recalibrated from the first and "
        "scored on the second -- no re-donning in between. *Two repetitions*: the calibration is the first two "
        "repetitions of the later session (`--repetitions 2`), scored on the others.",
        "",
        f"Channel shift found on the real sessions: {tally(shifts)} (shift: how many recalibrations found it); "
        f"on the sessions rotated by {ROTATION}: {tally(rot)}.",
        "",
        "## Headline (balanced accuracy, %)",
        "",
        *headline(rows),
        "",
        *[x for line in READING for x in (steps_table(rows) if line == "STEPS_TABLE" else [line])],
        "",
        "## Every variant",
        "",
        "### Tuning people",
        *tables(rows, "tuning"),
        "",
        "### Held-out people",
        *tables(rows, "held-out"),
    ]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--people", type=int, default=None, help="only the first N people of each dataset (smoke run)")
    ap.add_argument("--save", type=Path, default=None, help="also keep the raw figures (pickle) here")
    ap.add_argument("--report-only", type=Path, default=None, help="rewrite the report from a --save file")
    args = ap.parse_args()
    if args.report_only:
        with open(args.report_only, "rb") as fh:
            saved = pickle.load(fh)
    else:
        jobs = people(shared_root())
        if args.people:
            jobs = [j for d in HELD_OUT for j in [j for j in jobs if j[0] == d][:args.people]]
        t0 = time.monotonic()
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            rows = list(pool.map(study_person, jobs))
        saved = dict(rows=rows, minutes=(time.monotonic() - t0) / 60, smoke=args.people)
        if args.save:
            with open(args.save, "wb") as fh:
                pickle.dump(saved, fh)
    text = report(**saved)
    if args.out:
        args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
