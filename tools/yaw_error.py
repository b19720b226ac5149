#!/usr/bin/env python
"""How a run's 2D error follows the subject turning away from the camera.

    python tools/yaw_error.py SUITE RUNS [--out PNG] [--frontal-deg 30]

SUITE is a suite folder (SEQ folders with gt/, as ``tools/make_suite.py`` writes), RUNS a folder
with one results folder per sequence (``tools/run_suite.py``'s OUT/3d, for instance). For every
sequence both hold, prints the mean 2D error over the frames whose ground-truth shoulder line
is within ``--frontal-deg`` of frontal and over the others, and with ``--out`` plots the error
per frame beside the torso's yaw (the angle of the shoulder line about the vertical axis):
the cardboard is cut from a frontal first frame, so the error shows where it stops fitting.
Exit status 2 on a user error.
"""
from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from torchtrack.errors import UserError  # noqa: E402
from torchtrack.metrics import (align_to_frames, joint_errors, read_ground_truth,  # noqa: E402
                                read_prediction)
from torchtrack.skeleton import JOINT_INDEX  # noqa: E402


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="yaw_error.py", description=__doc__.splitlines()[0])
    p.add_argument("suite", help="suite folder (SEQ/gt/ per sequence)")
    p.add_argument("runs", help="folder of results folders, one per sequence (RUNS/SEQ)")
    p.add_argument("--out", help="write the plot here (PNG)")
    p.add_argument("--frontal-deg", type=float, default=30.0,
                   help="|yaw| below this counts as frontal (default 30)")
    return p.parse_args(argv)


def torso_yaw_deg(joints3d: np.ndarray) -> np.ndarray:
    """``(F, J, 3)`` camera-space joints -> ``(F,)`` the shoulder line's yaw, degrees
    (0: facing the camera; +-90: in profile)."""
    d = joints3d[:, JOINT_INDEX["l_shoulder"]] - joints3d[:, JOINT_INDEX["r_shoulder"]]
    return np.degrees(np.arctan2(d[:, 2], d[:, 0]))


def sequence_rows(suite: Path, runs: Path) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """``(name, yaw (F,), mean 2D error per frame (F,))`` for every sequence in both folders."""
    rows = []
    for seq in sorted(p for p in suite.iterdir() if (p / "gt").is_dir()):
        if not (runs / seq.name / "joints2d.csv").exists():
            continue
        gt, _ = read_ground_truth(seq)
        pred = read_prediction(runs / seq.name)
        if gt.joints3d is None:
            raise UserError(f"{seq}/gt has no joints3d.csv: the yaw needs 3D ground truth")
        uv = align_to_frames(gt.frames, pred.frames, pred.joints2d)        # (F, J, 2), NaN gaps
        with warnings.catch_warnings():                     # a lost frame: all NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            err = np.nanmean(joint_errors(gt.joints2d, uv), axis=1)
        rows.append((seq.name, torso_yaw_deg(gt.joints3d), err))
    if not rows:
        raise UserError(f"no sequence of {suite} has results in {runs} (RUNS/SEQ/joints2d.csv)")
    return rows


def stacked_axes(count: int):
    """A figure of ``count`` plots one above the other, 12 inches wide: ``(fig, axes)``."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 1.6 * count + 0.8), layout="constrained")
    return fig, np.atleast_1d(fig.subplots(count, 1))


def need_folders(*folders: Path) -> None:
    """A :class:`UserError` naming the first of ``folders`` that is not a folder."""
    for folder in folders:
        if not folder.is_dir():
            raise UserError(f"folder not found: {folder}")


def plot(rows, path: Path, frontal_deg: float) -> None:
    fig, axes = stacked_axes(len(rows))
    twins = []
    for ax, (name, yaw, err) in zip(axes, rows):
        ax.plot(err, color="tab:red", lw=1, label="mean 2D error (px)")
        ax.set_ylim(0, max(80.0, float(np.nanmax(err)) * 1.05 if np.isfinite(err).any() else 80))
        ax.set_ylabel(f"{name}\nerror px", fontsize=8)
        ax.grid(alpha=0.3)
        twin = ax.twinx()
        twins.append(twin)
        twin.plot(np.abs(yaw), color="tab:blue", lw=1, label="|torso yaw| (deg), ground truth")
        twin.axhline(frontal_deg, color="tab:blue", ls=":", lw=0.8)
        twin.set_ylim(0, 180)
        twin.set_ylabel("|yaw| deg", fontsize=8, color="tab:blue")
        ax.tick_params(labelsize=7)
        twin.tick_params(labelsize=7)
    axes[0].legend(loc="upper left", fontsize=7)
    twins[0].legend(loc="upper right", fontsize=7)
    axes[-1].set_xlabel("frame")
    fig.suptitle("2D error beside the subject's turn away from the frontal first frame "
                 f"(dotted: {frontal_deg:g} degrees)", fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        suite, runs = Path(args.suite), Path(args.runs)
        need_folders(suite, runs)
        rows = sequence_rows(suite, runs)
        print(f"{'sequence':12s} {'frontal':>8s} {'error px':>9s} {'turned':>8s} {'error px':>9s}")
        for name, yaw, err in rows:
            front = (np.abs(yaw) < args.frontal_deg)[1:]              # frame 0 is the annotation
            e = err[1:]

            def mean(mask):
                return f"{np.nanmean(e[mask]):9.1f}" if mask.any() else f"{'-':>9s}"
            print(f"{name:12s} {front.mean():8.0%} {mean(front)} {1 - front.mean():8.0%} "
                  f"{mean(~front)}")
        if args.out:
            plot(rows, Path(args.out), args.frontal_deg)
    except UserError as e:
        print(f"yaw_error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
