"""Draw a results folder's 3D skeleton from the front and turned 45 degrees.

    python tools/view3d.py OUTDIR [--frame N] [--out PATH]

Without --frame: the whole run as OUTDIR/view3d.mp4 (a PNG contact sheet, view3d.png, for runs
under 60 frames). With --frame N: that frame as a PNG (default OUTDIR/view3d_N.png).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from torchtrack import views  # noqa: E402
from torchtrack.errors import UserError  # noqa: E402
from torchtrack.export import fps_from  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Draw the recovered 3D skeleton (front and 45 deg).")
    ap.add_argument("outdir", help="results folder with joints3d.csv")
    ap.add_argument("--frame", type=int, default=None, help="draw only this frame number")
    ap.add_argument("--out", default=None, help="file to write")
    args = ap.parse_args(argv)
    outdir = Path(args.outdir)
    try:
        if args.frame is not None:
            path = views.still3d(outdir, args.frame,
                                 args.out or outdir / f"view3d_{args.frame}.png")
        else:
            path = views.view3d(outdir, args.out or outdir / "view3d.mp4",
                                fps_from(views._read_meta(outdir)))
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
