#!/usr/bin/env python
"""Track a video: python tools/track.py VIDEO --init INIT.json --out OUTDIR [options]

Writes OUTDIR as INTERFACE.md specifies (joints2d.csv, joints3d.csv, angles.csv, scores.csv,
track.json, motion.bvh, overlay.mp4 and pictures), each frame's rows as soon as it is tracked.

Exit status:
  0    success; also when the video ended early or a frame could not be decoded: the frames
       before it are kept, a warning line says where it stopped, track.json's status is
       "stopped"
  2    a user error (bad video, INIT.json, option or configuration): one line on stderr,
       nothing written
  130  interrupted (Ctrl-C): the frames tracked so far are kept; --resume continues
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from torchtrack.errors import UserError  # noqa: E402


class _Parser(argparse.ArgumentParser):
    """argparse whose errors are a UserError (one line, status 2), not usage + exit."""

    def error(self, message: str):
        raise UserError(f"{message} (see {self.prog} --help)")


def parse_args(argv=None) -> argparse.Namespace:
    p = _Parser(prog="track.py", formatter_class=argparse.RawDescriptionHelpFormatter,
                description="Markerless 3D human motion tracking from one video (torchtrack).",
                epilog=__doc__[__doc__.index("Exit status:"):])
    p.add_argument("video",
                   help="a video file OpenCV reads, or a folder of images (sorted by name)")
    p.add_argument("--init", help="INIT.json: the 16 joints marked on the first frame "
                                  "(see INTERFACE.md); or use --auto-init")
    p.add_argument("--out", required=True, help="results folder to write")
    p.add_argument("--config", help="YAML settings file (see configs/default.yaml)")
    p.add_argument("--candidates", type=int, help="2D candidates per joint and frame")
    p.add_argument("--device", help="cpu (default), cuda or cuda:N")
    p.add_argument("--start", type=int, help="first frame to write (default: the annotated "
                                              "frame; frames before it are tracked, not written)")
    p.add_argument("--end", type=int, help="stop before this frame (default: the end of the video)")
    p.add_argument("--focal-px", type=float, help="focal length in pixels (overrides INIT.json)")
    p.add_argument("--work-width", type=int, metavar="W",
                   help="track frames wider than W pixels scaled down to W wide (faster on HD "
                        "video; the results stay in the video's pixels; 0: the video's size; "
                        "default 960, from the config)")
    p.add_argument("--smooth", type=int, metavar="N",
                   help="smooth the output with a centred moving average over N frames "
                        "(joints2d, joints3d and angles; scores are kept). It is applied at the "
                        "end: the rows as tracked are written as the run goes and kept as "
                        "joints2d_raw.csv, joints3d_raw.csv and angles_raw.csv. Lost values "
                        "stay empty, the first and last frames are kept. 0 or 1: off (default 5, "
                        "from the config)")
    p.add_argument("--seed", type=int, help="random seed of the candidate sampling")
    p.add_argument("--ensemble", type=int, metavar="K",
                   help="run K trackers (seeds seed, seed+1, ...) and write, joint by joint, "
                        "their results' mean weighted by how well each matches there: more "
                        "accurate; on the CPU the members run side by side in --workers "
                        "processes (default 2, from the config; 1: one tracker)")
    p.add_argument("--workers", type=int, metavar="W",
                   help="worker processes the ensemble's members are stepped in (default 0, "
                        "from the config: one per CPU core, up to K; 1: all in this process, "
                        "one after another)")
    p.add_argument("--threads", type=int,
                   help="CPU threads scoring candidates (default 1; 0: one per core, up to 4; "
                        "torch's own threads are set to 1, which is faster on small batches)")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted run in --out from its last complete frame "
                        "(same options; --end may be later)")
    p.add_argument("--auto-init", action="store_true",
                   help="find the joints of the first frame (--start, default 0) with a pose "
                        "detector (needs the autoinit extra); the INIT.json used is written "
                        "into --out")
    p.add_argument("--no-visuals", action="store_true",
                   help="skip overlay.mp4, motion.bvh and the pictures")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    return p.parse_args(argv)


def main(argv=None) -> int:
    try:
        args = parse_args(argv)
        if args.init is None and not args.auto_init:
            raise UserError("give --init INIT.json (the first frame's joints) or --auto-init")
        if args.init is not None and args.auto_init:
            raise UserError("give either --init or --auto-init, not both")
        if args.threads is not None and args.threads < 1:
            raise UserError(f"--threads must be 1 or more, got {args.threads}")
        from torchtrack.config import load_config
        from torchtrack.run import track_video

        cfg = load_config(args.config, candidates=args.candidates, device=args.device,
                          smooth=args.smooth, seed=args.seed, threads=args.threads,
                          ensemble=args.ensemble, workers=args.workers,
                          work_width=args.work_width)
        summary = track_video(args.video, args.init, args.out, cfg, start=args.start,
                              end=args.end, focal_px=args.focal_px, resume=args.resume,
                              auto_init=args.auto_init, visuals=not args.no_visuals,
                              progress=not args.quiet)
    except UserError as e:
        print(f"track.py: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    if not args.quiet:
        print(f"tracked frames {summary.first_frame}-{summary.last_frame} "
              f"({summary.fps:.1f} fps) into {summary.outdir}", file=sys.stderr)
    return 0


def one_line_warnings() -> None:
    """Python warnings as this command's other warnings: one ``warning: ...`` line on stderr
    (a fallback the tracker takes, such as its ensemble's workers not starting)."""
    import warnings

    def show(message, category, filename, lineno, file=None, line=None):
        print(f"warning: {message}", file=sys.stderr if file is None else file)

    warnings.showwarning = show


if __name__ == "__main__":
    one_line_warnings()
    sys.exit(main())
