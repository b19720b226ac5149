#!/usr/bin/env python
"""Render a synthetic test sequence from a BVH motion: python tools/synth.py [BVH] --out SEQ

Writes SEQ/video.mp4, SEQ/INIT.json (the exact joints of frame 0), SEQ/gt/ (joints2d.csv,
joints3d.csv, angles.csv, scores.csv) and SEQ/gt/meta.json (docs/CONTRACTS.md). Without BVH it
renders the motion shipped with the package (CMU 01_01, forward jumps) on a procedural room.
Exit status 0 on success, 2 on a user error (one line on stderr).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from torchtrack.errors import UserError  # noqa: E402


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="synth.py", description=__doc__.splitlines()[0])
    p.add_argument("bvh", nargs="?", help="motion capture file (default: the shipped CMU clip)")
    p.add_argument("--out", required=True, help="sequence folder to write")
    p.add_argument("--seed", type=int, default=0, help="clothing, textures, background, noise")
    p.add_argument("--height", type=float, default=1.70, help="body height, metres (1.70)")
    p.add_argument("--depth", type=float,
                   help="pelvis depth of the rest pose, metres (default: the body fills about "
                        "70%% of the frame height where it comes nearest)")
    p.add_argument("--remove-depth-motion", action="store_true",
                   help="hold the pelvis at one depth (the paper's assumption)")
    p.add_argument("--yaw", type=float, default=0.0,
                   help="turn the motion about the vertical, degrees (0: its first frame faces "
                        "the camera)")
    p.add_argument("--center", choices=("start", "path"), default="start",
                   help="aim the camera at the start position or the middle of the path")
    p.add_argument("--background", default="procedural",
                   help="'procedural' (a cluttered room), 'plain', or a photograph's path")
    for m in ("shirt", "sleeve", "skin", "trousers", "shoes", "hair"):
        p.add_argument(f"--{m}", metavar="COLOUR", help=f"{m} colour, #rrggbb or r,g,b")
    p.add_argument("--noise", type=float, default=2.0, help="sensor noise, grey levels (2)")
    p.add_argument("--light-drift", type=float, default=0.0,
                   help="lighting change over the sequence, 0 (none) to 1 (strong)")
    p.add_argument("--start", type=int, help="first BVH frame (default: 0, 1 after a T-pose)")
    p.add_argument("--length", type=int, help="output frames in all (default: the whole clip)")
    p.add_argument("--fps", type=float, default=30.0, help="output frame rate (30)")
    p.add_argument("--speed", type=float, default=1.0, help="playback speed of the clip (1)")
    p.add_argument("--size", default="640x480", help="WxH pixels (640x480)")
    p.add_argument("--focal-px", type=float, help="focal length, pixels (default: 60 deg FOV)")
    p.add_argument("--fov", type=float, default=60.0, help="horizontal field of view, degrees")
    p.add_argument("--rest-frames", type=int, default=15, help="frames of rest pose first (15)")
    p.add_argument("--blend-frames", type=int, default=20,
                   help="frames over which the rest pose blends into the motion (20)")
    p.add_argument("--rig", help="rig of the BVH (default: detected): cmu31, "
                                 "character_creator, bandai22")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    return p.parse_args(argv)


def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise UserError(f"--size must be WxH, e.g. 640x480, got {text!r}") from None
    return w, h


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        from torchtrack.synth import DEMO_BVH, SynthOptions, parse_color, render_sequence

        colors = {m: parse_color(getattr(args, m)) for m in
                  ("shirt", "sleeve", "skin", "trousers", "shoes", "hair")
                  if getattr(args, m) is not None}
        if args.background not in ("procedural", "plain") and not Path(args.background).is_file():
            raise UserError(f"background photograph not found: {args.background} "
                            f"(or use 'procedural' or 'plain')")
        opts = SynthOptions(
            seed=args.seed, height_m=args.height, size=parse_size(args.size),
            focal_px=args.focal_px, fov_deg=args.fov, depth_m=args.depth,
            keep_depth_motion=not args.remove_depth_motion, yaw_deg=args.yaw,
            center=args.center, fps=args.fps, speed=args.speed, start=args.start,
            length=args.length, rest_frames=args.rest_frames, blend_frames=args.blend_frames,
            background=args.background, colors=colors or None, noise_sigma=args.noise,
            light_drift=args.light_drift, rig=args.rig)
        meta = render_sequence(args.bvh or DEMO_BVH, args.out, opts, progress=not args.quiet)
    except UserError as e:
        print(f"synth.py: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("synth.py: interrupted", file=sys.stderr)
        return 130
    if not args.quiet:
        print(f"wrote {args.out}: {meta['frames']} frames, {meta['render_s_per_frame']:.3f} s "
              f"per frame, depth motion {'yes' if meta['depth_motion'] else 'no'}",
              file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
