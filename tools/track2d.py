#!/usr/bin/env python
"""The paper's 2D baseline: deformable image patches tracked by Condensation, no 3D model.

    python tools/track2d.py VIDEO --init INIT.json --out OUTDIR [--particles 200] [--seed 0]
                            [--start N] [--end N]

Writes a results folder (INTERFACE.md): joints2d.csv, scores.csv (patch matches), joints3d.csv
and angles.csv left empty, and track.json. Exit status 2 on a user error.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

from torchtrack.baseline2d import Baseline2DConfig, track_video  # noqa: E402
from torchtrack.errors import UserError  # noqa: E402


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("video", help="video file or folder of images")
    p.add_argument("--init", required=True, help="INIT.json, the first-frame annotation")
    p.add_argument("--out", required=True, help="results folder to write")
    p.add_argument("--particles", type=int, default=200, help="particles per joint (200)")
    p.add_argument("--seed", type=int, default=0, help="random seed (0)")
    p.add_argument("--start", type=int, help="first frame to write (default: the annotated one)")
    p.add_argument("--end", type=int, help="frame after the last one to track")
    p.add_argument("--device", default="cpu", help="torch device (cpu)")
    p.add_argument("--threads", type=int, default=1,
                   help="CPU threads for torch (1: the batches are small, and more threads "
                        "only contend on a busy machine)")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        if args.threads < 1:
            raise UserError("--threads must be at least 1")
        torch.set_num_threads(args.threads)
        config = replace(Baseline2DConfig(), particles=args.particles)
        run = track_video(args.video, args.init, args.out, config=config, seed=args.seed,
                          start=args.start, end=args.end, device=args.device)
    except UserError as e:
        print(f"track2d: {e}", file=sys.stderr)
        return 2
    print(f"track2d: frames {run.first_frame}..{run.last_frame} ({run.frames_tracked}) "
          f"-> {run.outdir}, {run.fps:.1f} fps")
    return 0


if __name__ == "__main__":
    sys.exit(main())
