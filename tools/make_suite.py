#!/usr/bin/env python
"""Render the fixed synthetic test suite: python tools/make_suite.py OUTDIR [--seed N]

Seven sequences of 150-250 frames at 640x480, 30 fps, from easy to hard (table SUITE below),
each a sequence folder (docs/CONTRACTS.md), and OUTDIR/suite.json listing them with their
properties. The motions and the clutter photograph come from the development data
(``--data``, default ``../shared/data`` beside the repository: its mocap/ and photos/
folders), which the package does not ship. Takes a few minutes on one CPU core.
Exit status 0 on success, 2 on a user error (one line on stderr).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from torchtrack.errors import UserError  # noqa: E402

# name, difficulty, BVH (under data/mocap), description, SynthOptions overrides.
SUITE = (
    ("wave_plain", 1, "bandai/dataset-2_wave-right-hand_normal_001.bvh",
     "slow waving of the right hand, standing, plain wall",
     dict(background="plain", noise_sigma=1.0, keep_depth_motion=False)),
    ("walk", 2, "bandai/dataset-1_walk_normal_001.bvh",
     "walking across the view from one side to the other, 6 m away, cluttered room",
     dict(yaw_deg=90.0, depth_m=6.0, center="path", length=150, keep_depth_motion=False)),
    ("kick", 3, "bandai/dataset-1_kick_normal_001.bvh",
     "front kicks in place, cluttered room",
     dict(length=250, keep_depth_motion=False)),
    ("walk_turn", 3, "bandai/dataset-2_walk-turn-left_normal_001.bvh",
     "walking towards the camera then turning left across the view (motion in depth)",
     dict(speed=0.7, depth_m=5.5, center="path")),
    ("jump", 4, "cmu/01_01_jumps.bvh",
     "forward jumps towards the camera, 6.5 m to 3 m (strong motion in depth)",
     dict(length=250)),
    ("dance", 4, "cmu/05_02_dance.bvh",
     "dancing: pirouettes, arabesques, arms raised; slow lighting drift",
     dict(length=250, depth_m=3.6, light_drift=0.5)),
    ("clutter", 5, "bandai/dataset-1_kick_normal_001.bvh",
     "kicks over a photograph of a baseball game, lighting drift and sensor noise",
     dict(start=100, length=200, background="photo:coco/000000196141.jpg", light_drift=0.8,
          noise_sigma=4.0, keep_depth_motion=False)),
)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="make_suite.py", description=__doc__.splitlines()[0])
    p.add_argument("outdir", help="suite folder to write")
    p.add_argument("--seed", type=int, default=0,
                   help="base seed: clothing, backgrounds and noise of every sequence (0)")
    p.add_argument("--data", default=str(ROOT.parent / "shared" / "data"),
                   help="folder holding mocap/ and photos/ (default: ../shared/data)")
    p.add_argument("--only", nargs="+", metavar="NAME", help="render only these sequences")
    p.add_argument("--size", default="640x480", help="WxH pixels (640x480)")
    p.add_argument("--contact-sheet", metavar="PNG",
                   help="also write a grid of 320x240 thumbnails of the suite's frames")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    return p.parse_args(argv)


def contact_sheet(suite: Path, names: list[str], path: Path, cols: int = 4,
                  thumb: tuple[int, int] = (320, 240)) -> None:
    """Up to 12 labelled thumbnails, ``cols`` to a row: the first sequence's rest pose, then one
    frame from the middle of every sequence, and a second from the hardest ones (listed last)
    while there is room."""
    import cv2
    import numpy as np

    from torchtrack.video import VideoReader

    fractions = {n: [0.55] for n in names}
    if names:
        fractions[names[0]] = [0.0, 0.55]
    spare = 12 - sum(len(v) for v in fractions.values())
    for n in reversed(names[1:]):
        if spare <= 0:
            break
        fractions[n], spare = [0.35, 0.8], spare - 1
    tiles = []
    for name in names:
        reader = VideoReader(suite / name / "video.mp4")
        for frac in fractions[name][:max(0, 12 - len(tiles))]:
            i = min(int(frac * len(reader)), len(reader) - 1)
            img = cv2.resize(reader.read(i), thumb, interpolation=cv2.INTER_AREA)
            label = f"{name.replace('_', ' ')}  frame {i}"
            (tw, th), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)
            cv2.rectangle(img, (0, 0), (tw + 10, th + 10), (0, 0, 0), -1)
            cv2.putText(img, label, (5, th + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                        (255, 255, 255), 1, cv2.LINE_AA)
            tiles.append(img)
    while len(tiles) % cols:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.concatenate(tiles[r:r + cols], 1) for r in range(0, len(tiles), cols)]
    sheet = np.concatenate(rows, 0)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:  # a 256-colour palette keeps the file small (Pillow comes with matplotlib)
        from PIL import Image
        Image.fromarray(sheet[..., ::-1]).quantize(256, dither=Image.Dither.NONE).save(
            path, optimize=True)
    except ImportError:
        cv2.imwrite(str(path), sheet, [cv2.IMWRITE_PNG_COMPRESSION, 9])


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        from torchtrack.synth import SynthOptions, render_sequence

        data = Path(args.data)
        if not (data / "mocap").is_dir():
            raise UserError(f"no mocap/ folder in {data}: give --data DIR (the development data "
                            f"with mocap/ and photos/)")
        try:
            w, h = (int(x) for x in args.size.lower().split("x"))
        except ValueError:
            raise UserError(f"--size must be WxH, e.g. 640x480, got {args.size!r}") from None
        names = [s[0] for s in SUITE]
        unknown = [n for n in (args.only or []) if n not in names]
        if unknown:
            raise UserError(f"unknown sequence {unknown[0]!r}: the suite has {', '.join(names)}")
        out = Path(args.outdir)
        out.mkdir(parents=True, exist_ok=True)
        listing, t0 = [], time.perf_counter()
        for k, (name, difficulty, bvh, text, over) in enumerate(SUITE):
            if args.only and name not in args.only:
                continue
            over = dict(over)
            bg = over.get("background", "procedural")
            if bg.startswith("photo:"):
                photo = data / "photos" / bg[len("photo:"):]
                if not photo.is_file():
                    raise UserError(f"the clutter photograph {photo} is missing")
                over["background"] = str(photo)
            bvh_path = data / "mocap" / bvh
            if not bvh_path.is_file():
                raise UserError(f"{bvh_path} is missing (give --data DIR)")
            opts = SynthOptions(seed=args.seed * 100 + k, size=(w, h), **over)
            meta = render_sequence(bvh_path, out / name, opts, progress=not args.quiet)
            listing.append({
                "name": name, "difficulty": difficulty, "description": text,
                "source_bvh": bvh, "frames": meta["frames"], "fps": meta["fps"],
                "size": meta["size"], "depth_motion": meta["depth_motion"],
                "pelvis_depth_m": meta["pelvis_depth_m"],
                "background": "photo" if bg.startswith("photo:") else bg,
                "light_drift": opts.light_drift, "noise_sigma": opts.noise_sigma,
                "seed": opts.seed, "render_s_per_frame": meta["render_s_per_frame"],
            })
        suite = {"suite": "torchtrack synthetic suite", "seed": args.seed,
                 "sequences": listing}
        if args.only and (out / "suite.json").exists():  # keep the other sequences listed
            old = json.loads((out / "suite.json").read_text()).get("sequences", [])
            done = {s["name"] for s in listing}
            merged = [s for s in old if s["name"] not in done] + listing
            suite["sequences"] = sorted(merged, key=lambda s: names.index(s["name"])
                                        if s["name"] in names else len(names))
        (out / "suite.json").write_text(json.dumps(suite, indent=1) + "\n")
        if args.contact_sheet:
            contact_sheet(out, [s["name"] for s in suite["sequences"]], Path(args.contact_sheet))
    except UserError as e:
        print(f"make_suite.py: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("make_suite.py: interrupted", file=sys.stderr)
        return 130
    if not args.quiet:
        print(f"wrote {len(listing)} sequences to {out} in {time.perf_counter() - t0:.0f} s",
              file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
