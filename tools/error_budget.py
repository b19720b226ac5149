#!/usr/bin/env python
"""Where a tracker's 2D error lies, over runs: the frames turned away, the sides, the limbs.

    python tools/error_budget.py SUITE RUNS [--seeds 0 1 2] [--end 200] [--out PNG]

SUITE is a suite folder (SEQ folders with gt/, as ``tools/make_suite.py`` writes). RUNS is a
folder of results folders, one per sequence (``tools/run_suite.py``'s OUT/3d), or a folder of
``seedN`` folders of them (one setting's folder of ``tools/compare_configs.py --out``), of
which ``--seeds`` picks (default: all). Per sequence, averaged over its runs, it prints

- the mean 2D error, and what the frames turned further than ``--frontal-deg`` from frontal
  (the truth's shoulder line, as ``tools/yaw_error.py``) add to it, with the share of those
  frames and the mean over the frontal ones;
- the mean with each frame's left and right free (taken as labelled or exchanged, whichever
  lies nearer the truth), and with each pair of limbs' sides free on its own (the arms, the
  legs): how much of the error is joints found on the wrong side, not joints not found;
- what the torso's joints (pelvis, spine, neck, head), the arms' and the legs' add to the mean
  (the three sum to it, as the turned and frontal frames' shares do).

With ``--out`` it plots each sequence's error per frame (the mean over its runs) beside the same
with the sides free, the turned frames shaded. One seed's run is one draw: a change's effect on
these shares is measured over several seeds. Exit status 2 on a user error.
"""
from __future__ import annotations

import argparse
import re
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from torchtrack.errors import UserError  # noqa: E402
from torchtrack.metrics import (align_to_frames, joint_errors, nearer_sides,  # noqa: E402
                                read_ground_truth, read_prediction)
from torchtrack.skeleton import JOINTS, SIDE_SWAP  # noqa: E402
from yaw_error import need_folders, stacked_axes, torso_yaw_deg  # noqa: E402

GROUPS = {
    "torso": [j for j, n in enumerate(JOINTS) if not n.startswith(("r_", "l_"))],
    "arms": [j for j, n in enumerate(JOINTS) if n.endswith(("shoulder", "elbow", "wrist"))],
    "legs": [j for j, n in enumerate(JOINTS) if n.endswith(("hip", "knee", "ankle"))],
}
COLUMNS = ("mean", "turned_share", "turned_adds", "frontal", "sides_free", "pairs_free",
           "torso", "arms", "legs")


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="error_budget.py", description=__doc__.splitlines()[0])
    p.add_argument("suite", help="suite folder (SEQ/gt/ per sequence)")
    p.add_argument("runs", help="RUNS/SEQ results folders, or RUNS/seedN/SEQ")
    p.add_argument("--seeds", type=int, nargs="+", help="the seedN folders to read (default: all)")
    p.add_argument("--end", type=int, help="score frames before this one only")
    p.add_argument("--frontal-deg", type=float, default=30.0,
                   help="|yaw| below this counts as frontal (default 30)")
    p.add_argument("--out", help="write the plot here (PNG)")
    return p.parse_args(argv)


def run_folders(runs: Path, seeds: list[int] | None) -> list[Path]:
    """The folders holding one results folder per sequence: RUNS itself, or its seedN."""
    found = {int(m.group(1)): p for p in runs.iterdir()
             if p.is_dir() and (m := re.fullmatch(r"seed(\d+)", p.name))}
    if not found:
        if seeds:
            raise UserError(f"{runs} holds no seedN folders, and --seeds was given")
        return [runs]
    missing = sorted(set(seeds or ()) - set(found))
    if missing:
        raise UserError(f"{runs} has no seed{missing[0]} folder")
    return [found[s] for s in sorted(seeds or found)]


def pair_swap(group: list[int]) -> list[int]:
    """The joint order with the sides of ``group``'s joints exchanged, the rest kept."""
    order = list(range(len(JOINTS)))
    for j in group:
        order[j] = SIDE_SWAP[j]
    return order


def budget(gt2: np.ndarray, pred2: np.ndarray, turned: np.ndarray
           ) -> tuple[dict[str, float], np.ndarray, np.ndarray]:
    """One run: ``gt2, pred2 (F, J, 2)`` (NaN where missing), ``turned (F,)`` bool ->
    (:data:`COLUMNS` as a dict, the error per frame ``(F,)``, the same with the sides free)."""
    err = joint_errors(gt2, pred2)                                       # (F, J)
    count = max(int(np.isfinite(err).sum()), 1)

    def mean_of(e):
        return float(np.nansum(e) / max(int(np.isfinite(e).sum()), 1))

    free = np.where(nearer_sides(pred2, gt2)[:, None, None], pred2[:, list(SIDE_SWAP)], pred2)
    pairs = pred2.copy()
    for name in ("arms", "legs"):
        group = GROUPS[name]
        swapped = pred2[:, pair_swap(group)]
        as_is = np.nansum(joint_errors(gt2[:, group], pred2[:, group]), 1)
        other = np.nansum(joint_errors(gt2[:, group], swapped[:, group]), 1)
        pairs[:, group] = np.where((other < as_is)[:, None, None], swapped[:, group],
                                   pred2[:, group])
    free_err = joint_errors(gt2, free)
    with warnings.catch_warnings():                                       # a lost frame: all NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        per_frame, per_frame_free = np.nanmean(err, 1), np.nanmean(free_err, 1)
    row = {"mean": mean_of(err), "turned_share": float(turned.mean()),
           "turned_adds": float(np.nansum(err[turned]) / count),
           "frontal": mean_of(err[~turned]) if (~turned).any() else float("nan"),
           "sides_free": mean_of(free_err), "pairs_free": mean_of(joint_errors(gt2, pairs))}
    row.update({name: float(np.nansum(err[:, group]) / count) for name, group in GROUPS.items()})
    return row, per_frame, per_frame_free


def sequence_budgets(suite: Path, folders: list[Path], end: int | None, frontal_deg: float):
    """``[(name, runs, {column: mean over runs}, per-frame error, sides free, turned)]``."""
    out = []
    for seq in sorted(p for p in suite.iterdir() if (p / "gt").is_dir()):
        runs = [f / seq.name for f in folders if (f / seq.name / "joints2d.csv").exists()]
        if not runs:
            continue
        gt, _ = read_ground_truth(seq)
        if gt.joints3d is None:
            raise UserError(f"{seq}/gt has no joints3d.csv: the turn needs 3D ground truth")
        keep = slice(None) if end is None else gt.frames < end
        frames, gt2 = gt.frames[keep], gt.joints2d[keep]
        turned = np.abs(torso_yaw_deg(gt.joints3d[keep])) >= frontal_deg
        rows, curves, free = [], [], []
        for run in runs:
            pred = read_prediction(run)
            row, curve, curve_free = budget(gt2, align_to_frames(frames, pred.frames,
                                                                 pred.joints2d), turned)
            rows.append(row)
            curves.append(curve)
            free.append(curve_free)
        mean = {c: float(np.mean([r[c] for r in rows])) for c in COLUMNS}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            out.append((seq.name, len(runs), mean, np.nanmean(curves, 0), np.nanmean(free, 0),
                        turned))
    if not out:
        raise UserError(f"no sequence of {suite} has results in {folders[0]} "
                        "(SEQ/joints2d.csv)")
    return out


def print_table(rows) -> None:
    print(f"{'sequence':12s} {'runs':>4s} {'mean px':>8s} {'turned':>7s} {'adds px':>8s} "
          f"{'frontal':>8s} {'sides free':>10s} {'pairs free':>10s} {'torso':>6s} {'arms':>6s} "
          f"{'legs':>6s}")
    for name, n, m, *_ in rows:
        print(f"{name:12s} {n:4d} {m['mean']:8.2f} {m['turned_share']:7.0%} "
              f"{m['turned_adds']:8.2f} {m['frontal']:8.2f} {m['sides_free']:10.2f} "
              f"{m['pairs_free']:10.2f} {m['torso']:6.2f} {m['arms']:6.2f} {m['legs']:6.2f}")
    if len(rows) > 1:
        avg = {c: np.mean([m[c] for _, _, m, *_ in rows]) for c in COLUMNS}
        print(f"{'mean':12s} {'':4s} {avg['mean']:8.2f} {avg['turned_share']:7.0%} "
              f"{avg['turned_adds']:8.2f} {'':8s} {avg['sides_free']:10.2f} "
              f"{avg['pairs_free']:10.2f} {avg['torso']:6.2f} {avg['arms']:6.2f} "
              f"{avg['legs']:6.2f}")


def plot(rows, path: Path, frontal_deg: float) -> None:
    fig, axes = stacked_axes(len(rows))
    for ax, (name, n, _, curve, free, turned) in zip(axes, rows):
        edges = np.flatnonzero(np.diff(np.r_[0, turned.astype(int), 0]))
        for a, b in zip(edges[::2], edges[1::2]):
            ax.axvspan(a - 0.5, b - 0.5, color="tab:blue", alpha=0.12, lw=0)
        ax.plot(curve, color="tab:red", lw=1, label="mean 2D error (px)")
        ax.plot(free, color="0.4", lw=0.8, ls="--", label="the same, each frame's sides free")
        ax.set_ylabel(f"{name}\n({n} runs) px", fontsize=8)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7)
    axes[0].legend(loc="upper left", fontsize=7)
    axes[-1].set_xlabel("frame")
    fig.suptitle(f"2D error per frame, mean over runs (shaded: turned {frontal_deg:g} degrees "
                 "or more from frontal)", fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        suite, runs = Path(args.suite), Path(args.runs)
        need_folders(suite, runs)
        rows = sequence_budgets(suite, run_folders(runs, args.seeds), args.end,
                                args.frontal_deg)
        print_table(rows)
        if args.out:
            plot(rows, Path(args.out), args.frontal_deg)
    except UserError as e:
        print(f"error_budget: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
