#!/usr/bin/env python
"""The demo: render a clip from the motion the package ships, track it, score it.

    python tools/demo.py [--out demo_out] [--frames 120]

1. renders the CMU 01_01 jumps clip (``torchtrack/data/cmu_01_01_jumps.bvh``) on a procedural
   room into ``OUT/clip`` (video.mp4, INIT.json, the ground truth in gt/), the pelvis held at
   one depth, as the paper assumes;
2. tracks it with the default settings into ``OUT/track``: joints2d/joints3d/angles/scores.csv,
   track.json, motion.bvh, overlay.mp4 (the tracked skeleton drawn on the video: the subject's
   right side red, left blue), view3d and the angle and score plots;
3. scores the track against the ground truth (``OUT/track/evaluation.json``) and prints a
   summary and where to look.

Everything it reads ships with the package. Exit status 0, 2 on a user error, 130 when
interrupted (``--resume``-able: run ``tools/track.py OUT/clip/video.mp4 --init
OUT/clip/INIT.json --out OUT/track --resume``).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from torchtrack.errors import UserError  # noqa: E402


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="demo.py", description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="\n".join(__doc__.splitlines()[2:]))
    p.add_argument("--out", default="demo_out", help="folder to write (default ./demo_out)")
    p.add_argument("--frames", type=int, default=120, help="frames to render and track (120)")
    p.add_argument("--size", default="640x480", help="WxH pixels of the clip (640x480)")
    p.add_argument("--config", help="tracker settings, YAML (default: configs/default.yaml's)")
    p.add_argument("--candidates", type=int, help="2D candidates per joint and frame")
    p.add_argument("--device", help="cpu (default), cuda or cuda:N")
    p.add_argument("--keep-depth-motion", action="store_true",
                   help="keep the clip's motion towards and away from the camera (harder)")
    p.add_argument("--rerender", action="store_true",
                   help="render the clip again even when OUT/clip already holds it")
    return p.parse_args(argv)


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise UserError(f"--size must be WxH, e.g. 640x480, got {text!r}") from None
    return w, h


def _rendered(clip: Path, opts) -> bool:
    """Whether ``clip`` already holds the sequence ``opts`` describe."""
    try:
        meta = json.loads((clip / "gt" / "meta.json").read_text())
    except (OSError, ValueError):
        return False
    old = meta.get("options", {})
    return ((clip / "video.mp4").exists() and old.get("length") == opts.length
            and old.get("size") == list(opts.size)
            and old.get("keep_depth_motion") == opts.keep_depth_motion)


LOOK = (("overlay.mp4", "the video with the tracked skeleton (right side red, left blue)"),
        ("view3d.mp4", "the 3D skeleton from two viewpoints"),
        ("view3d.png", "the 3D skeleton from two viewpoints"),
        ("motion.bvh", "the motion, for Blender or any BVH viewer"),
        ("angles.png", "each segment's Euler angles over time"),
        ("evaluation.json", "the scores against the ground truth, per joint"))


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        from torchtrack.config import load_config
        from torchtrack.metrics import evaluate, read_ground_truth, read_prediction
        from torchtrack.run import track_video
        from torchtrack.synth import DEMO_BVH, SynthOptions, render_sequence

        if args.frames < 16:
            raise UserError(f"--frames must be at least 16, got {args.frames}")
        cfg = load_config(args.config, candidates=args.candidates, device=args.device)
        out = Path(args.out)
        clip, track = out / "clip", out / "track"
        opts = SynthOptions(size=_size(args.size), length=args.frames,
                            keep_depth_motion=args.keep_depth_motion)
        print(f"1/3 rendering {args.frames} frames of {DEMO_BVH.name} into {clip}",
              file=sys.stderr)
        if not args.rerender and _rendered(clip, opts):
            print("    (already there; --rerender to render it again)", file=sys.stderr)
        else:
            render_sequence(DEMO_BVH, clip, opts, progress=True)
        print(f"2/3 tracking into {track}", file=sys.stderr)
        t0 = time.perf_counter()
        summary = track_video(clip / "video.mp4", clip / "INIT.json", track, cfg)
        elapsed = time.perf_counter() - t0
        print("3/3 scoring against the ground truth", file=sys.stderr)
        gt, _ = read_ground_truth(clip)
        ev = evaluate(gt, read_prediction(track))
        (track / "evaluation.json").write_text(json.dumps(ev.to_dict(), indent=2) + "\n")
    except UserError as e:
        print(f"demo.py: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("demo.py: interrupted", file=sys.stderr)
        return 130

    three_d = (f", MPJPE {ev.mpjpe_mm:.0f} mm, PA-MPJPE {ev.pa_mpjpe_mm:.0f} mm"
              if ev.mpjpe_mm is not None else "")
    print(f"\ntracked frames {summary.first_frame}-{summary.last_frame} in {elapsed:.0f} s "
          f"({summary.fps:.1f} frames/s, {cfg.candidates} candidates per joint, {cfg.device})")
    print(f"2D error {ev.err2d_mean_px:.1f} px mean, {ev.err2d_p95_px:.1f} px 95th percentile; "
          f"{100 * ev.lost:.0f}% of frames lost{three_d}")
    if summary.message:
        print(summary.message)
    print("\nwhere to look:")
    for name, what in LOOK:
        if (track / name).exists():
            print(f"  {track / name}  {what}")
    print(f"  {track}/*.csv  the numbers (INTERFACE.md); the ground truth is in {clip / 'gt'}")
    print(f"  python tools/report.py {track} --gt {clip}  writes an HTML report")
    return 0


if __name__ == "__main__":
    sys.exit(main())
