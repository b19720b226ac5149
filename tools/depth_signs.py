#!/usr/bin/env python
"""How well a run chose between the two depth roots of eq. 3, against ground truth.

    python tools/depth_signs.py GT RESULTS [--lean 0.1] [--flat 0.05]

For each segment, over the frames where the true bone leans at least ``--lean`` of its length
towards or away from the camera (child minus parent depth):

* ``flat``: the share the run drew in the image plane (its bone leaning less than ``--flat``
  of the length). The written pose reads a bone's foreshortening a little nearer 1
  (``foreshortening_bias``), so a bone that shows nearly its whole length is drawn flat, and
  neither depth root was chosen;
* ``sign ok``: of the others, the share whose lean has the truth's sign (the root chosen
  right);
* ``all ok``: the share of all the leaning frames whose sign is right (flat ones count as
  wrong; the figure this tool printed up to the twenty-second session as "sign ok");

and ``flips``, how often the run's sign changes from one frame to the next where it leans
more than ``--flat``. The rows ``limbs`` (upper arms, forearms, thighs, shins) and ``all``
pool the segments. A lean of 0.1 is a bone showing 99.5% of its length: hardly visible. 0.3
(95%) or 0.5 (87%) pick the bones whose foreshortening an image shows.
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
from torchtrack.tracker import CHAINS  # noqa: E402

# The upper arms, forearms, thighs and shins: each limb chain's segments below its first joint.
LIMBS = tuple(sorted(SEGMENTS.index(name) for chain in CHAINS for name in chain[1:]))


def _share(hits: np.ndarray, of: np.ndarray) -> float | None:
    n = int(of.sum())
    return float((hits & of).sum() / n) if n else None


def depth_signs(gt_dir: Path, res_dir: Path, lean: float = 0.1, flat: float = 0.05) -> dict:
    """Per segment (and ``limbs``, ``all``): ``leaning_frames``, ``flat``, ``sign_right``
    (of the frames the run drew leaning), ``all_right`` and ``flips``; shares None where no
    frame counts. ``all`` also gives ``frames``, the frames both folders have."""
    if not 0 < lean < 1 or not 0 <= flat < 1:
        raise UserError(f"--lean must be in (0, 1) and --flat in [0, 1), got {lean} and {flat}")
    gt = read_results(gt_dir / "gt" if (gt_dir / "gt").is_dir() else gt_dir)
    res = read_results(res_dir)
    if gt.joints3d is None or res.joints3d is None:
        raise UserError("both folders need joints3d.csv")
    common, gi, ri = np.intersect1d(gt.frames, res.frames, return_indices=True)
    g, r = gt.joints3d[gi], res.joints3d[ri]
    parents = np.array(PARENTS[1:])
    dz_g = g[:, 1:, 2] - g[:, parents, 2]                        # (F, S)
    dz_r = r[:, 1:, 2] - r[:, parents, 2]
    length = np.nanmedian(np.linalg.norm(g[:, 1:] - g[:, parents], axis=-1), 0)   # (S,)
    leaning = (np.abs(dz_g) > lean * length) & np.isfinite(dz_r)   # lost frames do not count
    drawn = np.abs(dz_r) > flat * length                          # NaN (lost): False
    right = np.sign(dz_g) == np.sign(dz_r)
    flips = (np.sign(dz_r[1:]) != np.sign(dz_r[:-1])) & drawn[1:] & drawn[:-1]

    def row(cols):
        lean_c, drawn_c, right_c = leaning[:, cols], drawn[:, cols], right[:, cols]
        return {"leaning_frames": int(lean_c.sum()),
                "flat": _share(~drawn_c, lean_c),
                "sign_right": _share(right_c, lean_c & drawn_c),
                "all_right": _share(right_c & drawn_c, lean_c),
                "flips": int(flips[:, cols].sum())}
    out = {name: row([s]) for s, name in enumerate(SEGMENTS)}
    out["limbs"] = row(list(LIMBS))
    out["all"] = dict(row(slice(None)), frames=int(len(common)))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="depth_signs.py", description=__doc__.splitlines()[0])
    p.add_argument("gt", help="ground truth: a SEQ folder (with gt/) or a results folder")
    p.add_argument("results", help="the run's results folder")
    p.add_argument("--lean", type=float, default=0.1,
                   help="true lean (share of the bone's length) from which a frame counts")
    p.add_argument("--flat", type=float, default=0.05,
                   help="the run's lean below which its bone is drawn flat")
    args = p.parse_args(argv)
    try:
        table = depth_signs(Path(args.gt), Path(args.results), args.lean, args.flat)
    except UserError as e:
        print(f"depth_signs.py: error: {e}", file=sys.stderr)
        return 2

    def f(x):
        return "-" if x is None else f"{x:.2f}"
    print(f"{'segment':<11} {'leaning':>8} {'flat':>6} {'sign ok':>8} {'all ok':>7} {'flips':>6}")
    for name, row in table.items():
        print(f"{name:<11} {row['leaning_frames']:>8} {f(row['flat']):>6} "
              f"{f(row['sign_right']):>8} {f(row['all_right']):>7} {row['flips']:>6}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
