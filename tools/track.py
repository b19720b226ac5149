#!/usr/bin/env python
"""Track a video: python tools/track.py VIDEO --init INIT.json --out OUTDIR [options]

Writes OUTDIR as INTERFACE.md specifies (joints2d.csv, joints3d.csv, angles.csv, scores.csv,
track.json, motion.bvh, overlay.mp4 and pictures). Exit status 0 on success, 2 on a user
error (one line on stderr), 130 when interrupted (what was tracked stays on disk).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from torchtrack.errors import UserError  # noqa: E402


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="track.py",
        description="Markerless 3D human motion tracking from one video (torchtrack).")
    p.add_argument("video", help="a video file OpenCV reads, or a folder of images (sorted by name)")
    p.add_argument("--init", help="INIT.json: the 16 joints marked on the first frame "
                                  "(see INTERFACE.md); or use --auto-init")
    p.add_argument("--out", required=True, help="results folder to write")
    p.add_argument("--config", help="YAML settings file (see configs/default.yaml)")
    p.add_argument("--candidates", type=int, help="2D candidates per joint and frame")
    p.add_argument("--device", help="cpu (default), cuda or cuda:N")
    p.add_argument("--start", type=int, help="first frame to track (default: the annotated frame)")
    p.add_argument("--end", type=int, help="stop before this frame (default: the end of the video)")
    p.add_argument("--focal-px", type=float, help="focal length in pixels (overrides INIT.json)")
    p.add_argument("--smooth", type=int, help="smooth the output over this many frames (0: off)")
    p.add_argument("--seed", type=int, help="random seed of the candidate sampling")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted run in --out from its last written frame")
    p.add_argument("--auto-init", action="store_true",
                   help="find the first frame's joints with a pose detector (needs the autoinit "
                        "extra); the INIT.json used is written into --out")
    p.add_argument("--no-visuals", action="store_true",
                   help="skip overlay.mp4, motion.bvh and the pictures")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        from torchtrack.config import load_config
        from torchtrack.run import track_video

        if args.init is None and not args.auto_init:
            raise UserError("give --init INIT.json (the first frame's joints) or --auto-init")
        if args.init is not None and args.auto_init:
            raise UserError("give either --init or --auto-init, not both")
        cfg = load_config(args.config, candidates=args.candidates, device=args.device,
                          smooth=args.smooth, seed=args.seed)
        init = args.init
        if args.auto_init:
            from torchtrack.autoinit import auto_init_for_video
            init = auto_init_for_video(args.video, Path(args.out), frame=args.start or 0)
        elif not Path(init).exists():
            raise UserError(f"INIT.json not found: {init}")
        summary = track_video(args.video, init, args.out, cfg, start=args.start, end=args.end,
                              focal_px=args.focal_px, resume=args.resume,
                              visuals=not args.no_visuals, progress=not args.quiet)
    except UserError as e:
        print(f"track.py: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    if not args.quiet:
        print(f"tracked frames {summary.first_frame}-{summary.last_frame} "
              f"({summary.fps:.1f} fps) into {summary.outdir}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
