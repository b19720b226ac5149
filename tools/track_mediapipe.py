#!/usr/bin/env python
"""A learned pose estimator as a baseline: MediaPipe Pose on every frame, as a results folder.

    python tools/track_mediapipe.py VIDEO --init INIT.json --out OUTDIR [--sides first|continuity]
                                    [--start N] [--end N]

Needs the autoinit extra (``bash tools/setup.sh --test`` installs it). INIT.json gives the
annotated frame, where MediaPipe starts, and the subject's sides there; MediaPipe finds the
person itself. Writes joints2d.csv, joints3d.csv (MediaPipe's world landmarks), scores.csv (its
visibility), angles.csv empty, and track.json (torchtrack.mediapipe_baseline says more).
Exit status 2 on a user error.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from torchtrack.errors import UserError  # noqa: E402
from torchtrack.mediapipe_baseline import SIDES, track_video_mediapipe  # noqa: E402


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("video", help="video file or folder of images")
    p.add_argument("--init", required=True, help="INIT.json, the first-frame annotation")
    p.add_argument("--out", required=True, help="results folder to write")
    p.add_argument("--sides", default="first", choices=SIDES,
                   help="keep the first frame's left/right labelling (first, the default) or "
                        "take each frame's nearer the last one's (continuity)")
    p.add_argument("--start", type=int, help="first frame to write (default: the annotated one)")
    p.add_argument("--end", type=int, help="frame after the last one to track")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        run = track_video_mediapipe(args.video, args.init, args.out, start=args.start,
                                    end=args.end, sides=args.sides, progress=not args.quiet)
    except UserError as e:
        print(f"track_mediapipe: {e}", file=sys.stderr)
        return 2
    print(f"track_mediapipe: frames {run.first_frame}..{run.last_frame} ({run.frames_tracked}) "
          f"-> {run.outdir}, {run.fps:.1f} fps")
    return 0


if __name__ == "__main__":
    sys.exit(main())
