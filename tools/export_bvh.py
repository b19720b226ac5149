"""Write motion.bvh for a results folder.

    python tools/export_bvh.py OUTDIR [--units cm|m] [--fps FPS] [--origin floor|camera]
                               [--out FILE]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from torchtrack.errors import UserError  # noqa: E402
from torchtrack.export import write_bvh  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Export a results folder's 3D joints as BVH "
                                             "(Y-up, the subject facing +Z).")
    ap.add_argument("outdir", help="results folder with joints3d.csv (and track.json)")
    ap.add_argument("--units", choices=("cm", "m"), default="cm", help="length unit (default cm)")
    ap.add_argument("--fps", type=float, default=None,
                    help="frame rate (default: the video's, from track.json, else 30)")
    ap.add_argument("--origin", choices=("floor", "camera"), default="floor",
                    help="floor: floor at y=0 under the first pelvis (default); camera: camera "
                         "centre at the origin")
    ap.add_argument("--out", default=None, help="file to write (default OUTDIR/motion.bvh)")
    args = ap.parse_args(argv)
    try:
        path = write_bvh(args.outdir, args.out, units=args.units, fps=args.fps,
                         origin=args.origin)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
