#!/usr/bin/env python
"""Score a results folder against a sequence's ground truth.

    python tools/evaluate.py GT RESULTS [--out JSON] [--plot PNG] [--start N] [--end N]

GT is a SEQ folder (docs/CONTRACTS.md) or its gt/ folder; RESULTS a results folder
(INTERFACE.md). Prints a summary, optionally writes the scores as JSON and plots the 2D error
per joint over time. Exit status 2 on a user error.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from torchtrack.errors import UserError  # noqa: E402
from torchtrack.metrics import (  # noqa: E402
    evaluate, plot_errors, read_ground_truth, read_prediction)


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("gt", help="SEQ folder or its gt/ folder")
    p.add_argument("results", help="results folder (joints2d.csv, optionally joints3d.csv)")
    p.add_argument("--out", help="write the scores here as JSON")
    p.add_argument("--plot", help="write the 2D error per joint over time here (PNG)")
    p.add_argument("--start", type=int, help="first frame to score (default: all)")
    p.add_argument("--end", type=int, help="frame after the last one to score")
    p.add_argument("--tracked-only", action="store_true",
                   help="score only the frames from the first to the last one RESULTS holds")
    p.add_argument("--free-sides", action="store_true",
                   help="score each frame with left and right as labelled or exchanged, "
                        "whichever is nearer the truth (a diagnostic)")
    p.add_argument("--pck-px", type=float, default=10.0, help="PCK threshold (default 10 px)")
    p.add_argument("--lost-px", type=float, default=20.0,
                   help="a frame whose mean error exceeds this is lost (default 20 px)")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        gt, _ = read_ground_truth(args.gt)
        pred = read_prediction(args.results)
        start, end = args.start, args.end
        if args.tracked_only and len(pred.frames):
            start = max(start or 0, int(pred.frames.min()))
            end = min(end, int(pred.frames.max()) + 1) if end is not None \
                else int(pred.frames.max()) + 1
        ev = evaluate(gt, pred, start=start, end=end, pck_px=args.pck_px, lost_px=args.lost_px,
                      free_sides=args.free_sides)
        print(ev.summary())
        if args.out:
            out = Path(args.out)
            out.parent.mkdir(parents=True, exist_ok=True)
            d = {"gt": str(args.gt), "results": str(args.results), **ev.to_dict()}
            out.write_text(json.dumps(d, indent=2, allow_nan=False) + "\n")
        if args.plot:
            Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
            plot_errors({Path(args.results).name or "prediction": ev}, args.plot,
                        title=f"2D error per joint: {args.results} vs {args.gt}")
    except UserError as e:
        print(f"evaluate: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
