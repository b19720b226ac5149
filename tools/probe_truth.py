#!/usr/bin/env python
"""Is a joint lost to the search or to the model? Track a sequence with its true joints offered.

    python tools/probe_truth.py SEQ OUTDIR --joints r_wrist,l_wrist [--config F] [--seed 0]
        [--end 200] [--score-only | --force]

Tracks ``SEQ/video.mp4`` from ``SEQ/INIT.json`` with one tracker (whatever ``ensemble`` the
config says) and, in each coarse pass of the joints named, offers their true position from
``SEQ/gt/joints2d.csv`` as one more candidate (about every parent hypothesis, both depth roots;
:class:`torchtrack.tracker.TruthProbe`). Writes ``OUTDIR/probe.csv`` (a row per joint and
coarse pass), ``OUTDIR/probe.png`` (per joint over time: the truth's match, the best other
candidate's, the run's error) and ``OUTDIR/joints2d.csv`` (the run's raw rows, unsmoothed), and
prints per joint, over the frames probed (a frame's first pass):

* ``err`` / ``err truth``: the joint's mean 2D error of this run and of the truth as offered
  (the offer lies on the truth unless the tracked parent is too far for the bone to reach it:
  it then lies where the bone ends, towards the truth);
* ``missed``: the share of frames whose coarse pass's best other candidate lies 10 px or more
  from the truth; over those frames, ``match >=`` the share where the truth (its better depth
  root) matches the image at least as well as that best, and ``match gap`` the mean of the
  truth's match minus the best's: negative, the appearance model prefers what it found (over
  all frames the best of hundreds of draws near the truth outscores the truth itself by a
  little: the noise of the pixels scored, which is why only the missed frames count);
* ``total >=`` / ``total gap``: over all frames, the same for the score with the priors, which
  ranks the candidates; ``motion``, ``length``, ``depth``, ``other``: what the motion prior,
  the prior on a bone's change of foreshortening, the depth continuity and the rest (joint
  limits, torso stiffness, the foreground explained, ...) cost the truth beyond the best, on
  average;

and then ``parent off``, the share of the missed frames whose tracked parent lies 10 px or more
from its own truth, and over the other missed frames which of the match's terms prefer the
best: for each, the truth's minus the best's on average (``hist``: the colour histogram's
Bhattacharyya coefficient; ``layout``: the share of pixels in the template's own colour bin;
``coverage``: the share not hidden by a nearer placed part nor outside the frame;
``foreground``: the background model's foreground probability; ``edge``: the share of outline
pairs crossing the part's outline; ``explains``: the share on foreground no placed part
covers). The match is the weighted mean of hist, layout, foreground and edge (``w_hist``,
``w_layout``, ``w_foreground``, ``w_edge``) times ``0.4 + 0.6 coverage``, plus ``hidden_score``
times the share not seen; a limb's total adds ``w_explain`` times explains times its 2D length
over the bone's. Last, the run's mean 2D error of every joint (the
frames after the annotated one, raw rows).

A joint's truth is offered from its tracked parent: where the parent is off, the segment to
the true joint lies elsewhere and may match poorly (probe the parent too).

With ``--score-only`` the truth is scored but never chosen, so the track is the tracker's own
(but for the one random draw the offer replaces). A truth that matches better but is not
chosen without the offer is lost to the search (more or wider candidates would find it) or to
the priors (``total gap``); a truth that matches worse than what is chosen is lost to the model
(no search helps).

With ``--force`` the joints named are placed on their truth instead (its better depth root,
wherever the tracked parent lets the bone reach it): how well the rest of the body is tracked
once they are right, e.g. the limbs under a true torso. The pelvis is found by its own search
(translation and scale), not from candidates about a parent, and cannot be probed: where it
goes astray, forced joints lie only as near their truth as their bones reach from it.
"""
from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from torchtrack.errors import UserError  # noqa: E402
from torchtrack.skeleton import JOINTS, PARENTS  # noqa: E402
from torchtrack.tracker import PROBED_PRIORS as PRIORS  # noqa: E402
from torchtrack.tracker import PROBED_TERMS  # noqa: E402

TERMS = tuple(PROBED_TERMS)
COLUMNS = (("frame", "joint", "parent_u", "parent_v", "u", "v", "match_near", "match_far",
            "total_near", "total_far", "best_u", "best_v", "best_match", "best_total")
           + tuple(c for name in PRIORS + TERMS for c in (name, f"best_{name}")))
_TERM0 = 14 + 2 * len(PRIORS)      # the first term's column
LOST_PX = 10.0      # a pass whose best candidate lies this far from the truth missed it


def _first_rows(rows: np.ndarray, joint: int) -> np.ndarray:
    """``joint``'s rows, each frame's first (its regular coarse pass), in frame order."""
    mine = rows[rows[:, 1] == joint]
    return mine[np.unique(mine[:, 0], return_index=True)[1]]


def summarise(rows: np.ndarray, truth: np.ndarray, tracked: np.ndarray) -> dict:
    """Per probed joint index, over each frame's first row: ``frames``, ``err`` (tracked),
    ``err_truth`` (the offer), ``missed`` (the share of frames whose best other candidate lies
    ``LOST_PX`` or more from the truth), over those frames ``match_ge`` (the share where the
    truth's better root matches at least as well as that best) and ``match_gap`` (the mean of
    the truth's match minus the best's; None without such frames), and over all frames
    ``total_ge`` and ``total_gap``, the same for the score with the priors, and what the
    priors cost the truth (its better-scoring root) beyond the best: ``motion``, ``length``
    (the foreshortening change), ``depth`` and ``other`` (the rest: joint limits, torso
    stiffness, girdle, a bone too short for the candidate). ``parent_off``: the share of the
    missed frames whose tracked parent lies ``LOST_PX`` or more from its own truth;
    ``terms``: over the other missed frames (the parent on its truth), each term of the match
    (:data:`TERMS`) of the truth's better root minus the best's, on average (None without such
    frames, or for a term not scored).

    ``rows``: ``(R, 14 + 2 * (len(PRIORS) + len(TERMS)))`` as :data:`COLUMNS`; ``truth`` /
    ``tracked``: ``(F, J, 2)`` by frame."""
    out = {}
    for j in sorted({int(x) for x in rows[:, 1]}):
        r = _first_rows(rows, j)
        f = r[:, 0].astype(int)
        match, total = r[:, 6:8].max(1), r[:, 8:10].max(1)
        missed = np.linalg.norm(r[:, 10:12] - truth[f, j], axis=-1) >= LOST_PX
        out[j] = {"frames": len(r),
                  "err": float(np.linalg.norm(tracked[f, j] - truth[f, j], axis=-1).mean()),
                  "err_truth": float(np.linalg.norm(r[:, 4:6] - truth[f, j], axis=-1).mean()),
                  "missed": float(missed.mean()),
                  "match_ge": (float((match >= r[:, 12])[missed].mean()) if missed.any()
                               else None),
                  "match_gap": (float((match - r[:, 12])[missed].mean()) if missed.any()
                                else None),
                  "total_ge": float((total >= r[:, 13]).mean()),
                  "total_gap": float((total - r[:, 13]).mean())}
        root = r[:, 8:10].argmax(1)
        priors = (r[:, 6:8] - r[:, 8:10])[np.arange(len(r)), root] - (r[:, 12] - r[:, 13])
        for k, name in enumerate(PRIORS):
            out[j][name] = float((r[:, 14 + 2 * k] - r[:, 15 + 2 * k]).mean())
        out[j]["other"] = float(priors.mean()) - sum(out[j][name] for name in PRIORS)
        # A wrong parent spoils its child's truth (the segment to it lies elsewhere): the
        # terms are compared where the tracked parent is on its own truth.
        parent_off = np.linalg.norm(r[:, 2:4] - truth[f, PARENTS[j]], axis=-1) >= LOST_PX
        out[j]["parent_off"] = float(parent_off[missed].mean()) if missed.any() else None
        fair = missed & ~parent_off
        gaps = r[fair, _TERM0::2] - r[fair, _TERM0 + 1::2]
        out[j]["terms"] = {name: (float(gaps[:, k].mean()) if fair.any()
                                  and np.isfinite(gaps[:, k]).all() else None)
                           for k, name in enumerate(TERMS)}
    return out


def plot(rows: np.ndarray, truth: np.ndarray, tracked: np.ndarray, path: Path) -> None:
    """Per probed joint over the frames (each frame's first pass): the truth's match and the
    best other candidate's, and the joint's 2D error."""
    from matplotlib.figure import Figure

    joints = sorted({int(x) for x in rows[:, 1]})
    fig = Figure(figsize=(12, 1.7 * len(joints) + 0.8), layout="constrained")
    axes = np.atleast_1d(fig.subplots(len(joints), 1, sharex=True))
    for ax, j in zip(axes, joints):
        r = _first_rows(rows, j)
        f = r[:, 0].astype(int)
        ax.plot(f, r[:, 6:8].max(1), color="tab:green", lw=1, label="match of the truth")
        ax.plot(f, r[:, 12], color="tab:gray", lw=1, label="match of the best other")
        ax.set_ylim(0, 1)
        ax.set_ylabel(f"{JOINTS[j]}\nmatch", fontsize=8)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7)
        twin = ax.twinx()
        err = np.linalg.norm(tracked[f, j] - truth[f, j], axis=-1)
        twin.plot(f, err, color="tab:red", lw=1, label="2D error of the run (px)")
        twin.set_ylim(0, max(40.0, float(np.nanmax(err)) * 1.05 if np.isfinite(err).any()
                             else 40.0))
        twin.set_ylabel("error px", fontsize=8, color="tab:red")
        twin.tick_params(labelsize=7)
        if ax is axes[0]:
            twin.legend(loc="upper right", fontsize=7)
    axes[0].legend(loc="upper left", fontsize=7)
    axes[-1].set_xlabel("frame")
    fig.suptitle("The truth offered: its match beside the best other candidate's, and the "
                 "joint's error", fontsize=10)
    fig.savefig(path, dpi=80)


def probe(seq: Path, out: Path, joints: list[str], config_path: str | None, seed: int,
          end: int | None, take: bool, force: bool = False) -> tuple[dict, np.ndarray]:
    """Track ``seq`` with the truth of ``joints`` offered (``force``: placed there); writes
    ``out`` and returns :func:`summarise`'s table keyed by joint name and the run's mean 2D
    error per joint ``(J,)`` over the frames tracked after the annotated one."""
    import torch

    from torchtrack.annotation import load_init
    from torchtrack.config import load_config
    from torchtrack.metrics import read_ground_truth
    from torchtrack.results import ResultsWriter
    from torchtrack.run import WorkScale
    from torchtrack.tracker import TruthProbe, build_tracker, focal_from_annotation
    from torchtrack.video import VideoReader

    unknown = [name for name in joints if name not in JOINTS]
    if unknown or not joints:
        raise UserError(f"--joints takes names of {', '.join(JOINTS)}; got {','.join(joints)}")
    if JOINTS[0] in joints:
        raise UserError(f"--joints: the {JOINTS[0]} is found by its own search, not from "
                        "candidates about a parent, and cannot be probed; name other joints")
    if not (seq / "video.mp4").exists() or not (seq / "INIT.json").exists():
        raise UserError(f"{seq} is not a sequence folder (video.mp4, INIT.json, gt/)")
    gt, _ = read_ground_truth(seq)
    config = load_config(config_path, seed=seed).replace(ensemble=1)
    torch.set_num_threads(1)
    reader = VideoReader(seq / "video.mp4")
    ann = load_init(seq / "INIT.json", reader.size)
    work = WorkScale.of(reader.size, config.work_width)
    last = int(gt.frames.max()) + 1
    truth = np.full((last, len(JOINTS), 2), np.nan)
    truth[gt.frames] = gt.joints2d
    stop = min(last, end) if end is not None else last
    if stop <= ann.frame + 1:
        raise UserError(f"nothing to probe: --end must be above {ann.frame + 1} (the annotated "
                        f"frame is {ann.frame}, the truth has {last} frames)")
    truth_work = work.to_work(truth)
    tracker = build_tracker(config)
    tracker.probe = TruthProbe(truth_work, frozenset(JOINTS.index(n) for n in joints), take,
                               force=force)
    focal, _ = focal_from_annotation(work.annotation(ann), work.size, config)
    tracked = np.full_like(truth, np.nan)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with ResultsWriter(out) as writer:
        state = model = None
        for f, frame in reader.frames(ann.frame, stop):
            if model is None:
                model, state = tracker.initialise(work.frame(frame), work.annotation(ann),
                                                  focal)
            else:
                state = tracker.step(model, state, work.frame(frame))
            j2, j3, angles, scores = tracker.outputs(model, state)
            j2 = work.to_video(j2)
            writer.write(f, j2, j3, angles, scores)
            tracked[f] = j2
            if f % 25 == 0:
                rate = (f - ann.frame + 1) / max(time.perf_counter() - t0, 1e-9)
                print(f"probe_truth.py: frame {f}/{stop} ({rate:.1f} fps)", file=sys.stderr)
    rows = np.array(tracker.probe.rows, dtype=np.float64).reshape(-1, len(COLUMNS))
    for col in (2, 4, 10):                          # parent, offer, best: video pixels
        rows[:, col:col + 2] = work.to_video(rows[:, col:col + 2])
    with open(out / "probe.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for row in rows:
            w.writerow([int(row[0]), JOINTS[int(row[1])]] + [f"{x:.4f}" for x in row[2:]])
    table = summarise(rows, truth, tracked)
    if len(rows):
        plot(rows, truth, tracked, out / "probe.png")
    after = slice(ann.frame + 1, stop)
    error = np.nanmean(np.linalg.norm(tracked[after] - truth[after], axis=-1), axis=0)
    return {JOINTS[j]: v for j, v in table.items()}, error


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="probe_truth.py", description=__doc__.splitlines()[0])
    p.add_argument("seq", help="a sequence folder: video.mp4, INIT.json, gt/")
    p.add_argument("out", help="folder for probe.csv, probe.png and the run's rows")
    p.add_argument("--joints", required=True, help="comma-separated joint names (r_wrist,...)")
    p.add_argument("--config", help="YAML settings (default: the defaults; one tracker)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--end", type=int, help="frame after the last one tracked")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--score-only", action="store_true",
                      help="score the truth but never choose it (the tracker's own track)")
    mode.add_argument("--force", action="store_true",
                      help="place the joints named on their truth (how the rest does then)")
    args = p.parse_args(argv)
    try:
        table, error = probe(Path(args.seq), Path(args.out),
                             [n for n in args.joints.split(",") if n], args.config, args.seed,
                             args.end, take=not args.score_only, force=args.force)
    except UserError as e:
        print(f"probe_truth.py: error: {e}", file=sys.stderr)
        return 2

    def f(x, fmt):
        return "-" if x is None else format(x, fmt)
    print(f"{'joint':<11} {'frames':>6} {'err':>6} {'err truth':>9} {'missed':>6} "
          f"{'match >=':>8} {'match gap':>9} {'total >=':>8} {'total gap':>9}"
          + "".join(f" {name:>7}" for name in PRIORS + ("other",)))
    for name, r in table.items():
        print(f"{name:<11} {r['frames']:>6} {r['err']:>6.1f} {r['err_truth']:>9.1f} "
              f"{r['missed']:>6.2f} {f(r['match_ge'], '.2f'):>8} {f(r['match_gap'], '+.3f'):>9} "
              f"{r['total_ge']:>8.2f} {r['total_gap']:>+9.3f}"
              + "".join(f" {r[name]:>+7.3f}" for name in PRIORS + ("other",)))
    print("\nthe match's terms, the truth's minus the best's, over the missed frames whose "
          "parent is on its truth")
    print(f"{'joint':<11} {'parent off':>10}" + "".join(f" {name:>10}" for name in TERMS))
    for name, r in table.items():
        print(f"{name:<11} {f(r['parent_off'], '.2f'):>10}"
              + "".join(f" {f(r['terms'][t], '+.3f'):>10}" for t in TERMS))
    print(f"\nthe run's mean 2D error per joint (px), {float(np.mean(error)):.2f} over all")
    for half in (JOINTS[:8], JOINTS[8:]):
        print("  ".join(f"{name} {error[JOINTS.index(name)]:.1f}" for name in half))
    return 0


if __name__ == "__main__":
    sys.exit(main())
