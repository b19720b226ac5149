#!/usr/bin/env python
"""How well a run chose between the two depth roots of eq. 3, against ground truth.

    python tools/depth_signs.py GT RESULTS

For each segment: the share of frames whose child-minus-parent depth has the sign of the
ground truth's (counted only where the true bone leans at least 10% of its length towards
or away from the camera), and how often the tracked sign flips from one frame to the next.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from torchtrack.errors import UserError  # noqa: E402
from torchtrack.results import read_results  # noqa: E402
from torchtrack.skeleton import PARENTS, SEGMENTS  # noqa: E402


def depth_signs(gt_dir: Path, res_dir: Path) -> dict:
    gt = read_results(gt_dir / "gt" if (gt_dir / "gt").is_dir() else gt_dir)
    res = read_results(res_dir)
    if gt.joints3d is None or res.joints3d is None:
        raise UserError("both folders need joints3d.csv")
    common, gi, ri = np.intersect1d(gt.frames, res.frames, return_indices=True)
    g, r = gt.joints3d[gi], res.joints3d[ri]
    parents = np.array(PARENTS[1:])
    dz_g = g[:, 1:, 2] - g[:, parents, 2]                        # (F, S)
    dz_r = r[:, 1:, 2] - r[:, parents, 2]
    length = np.linalg.norm(g[0, 1:] - g[0, parents], axis=-1)  # (S,)
    leaning = np.abs(dz_g) > 0.1 * length
    agree = (np.sign(dz_g) == np.sign(dz_r)) & leaning
    flips = (np.sign(dz_r[1:]) != np.sign(dz_r[:-1])) & (np.abs(dz_r[1:]) > 0.05 * length)
    out = {}
    for s, name in enumerate(SEGMENTS):
        n = int(leaning[:, s].sum())
        out[name] = {"leaning_frames": n,
                     "sign_right": float(agree[:, s].sum() / n) if n else None,
                     "flips": int(flips[:, s].sum())}
    n_all = int(leaning.sum())
    out["all"] = {"leaning_frames": n_all,
                  "sign_right": float(agree.sum() / n_all) if n_all else None,
                  "flips": int(flips.sum()), "frames": int(len(common))}
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="depth_signs.py", description=__doc__.splitlines()[0])
    p.add_argument("gt")
    p.add_argument("results")
    args = p.parse_args(argv)
    try:
        table = depth_signs(Path(args.gt), Path(args.results))
    except UserError as e:
        print(f"depth_signs.py: error: {e}", file=sys.stderr)
        return 2
    print(f"{'segment':<11} {'leaning':>8} {'sign ok':>8} {'flips':>6}")
    for name, row in table.items():
        ok = "-" if row["sign_right"] is None else f"{row['sign_right']:.2f}"
        print(f"{name:<11} {row['leaning_frames']:>8} {ok:>8} {row['flips']:>6}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
