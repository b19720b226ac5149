#!/usr/bin/env python
"""Frames per second of the whole tracker, and where each frame's time goes.

    python tools/bench_track.py [--seq SEQ] [--frames 30] [--repeat 2] [--device cuda]

Tracks a 640x480 synthetic sequence (rendered on the fly with :mod:`torchtrack.synth` from the
shipped CMU clip, or the sequence folder ``--seq``) with ``Tracker.step`` + ``outputs`` per
frame, as ``tools/track.py`` does, at the default settings and at 1024 candidates per joint,
and where those are an ensemble (the defaults: two members, stepped in worker processes),
both again with one tracker (``ensemble: 1``). Frames are decoded beforehand (decoding is not
the tracker's time; with ``work_width`` set, scaling each frame down is timed, as it is part
of what ``tools/track.py`` does); the first tracked frame is a warm-up and is not timed. Each
setting runs ``--repeat`` passes (2) and reports the fastest, with every pass's figure beside it:
on a shared machine one pass can run a third slower than the next. Then one more
pass of one tracker at the default settings runs under cProfile
and prints the milliseconds per frame of the tracker's own functions (cumulative, so nested
rows overlap) and of the operations that cost the most (self time). The profiler slows Python
down, so its figures are shares, not speeds; the fps figures come from the unprofiled passes.
cProfile sees only the main thread: work that scoring hands to a thread pool shows up as
``acquire`` of a lock (the main thread waiting for it).
On a GPU, ``outputs`` copies each frame's result to the host, so every timed frame is
complete. The last line reads ``fps <default> default, <f1024> at 1024 candidates``.
"""
from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from torchtrack.errors import UserError  # noqa: E402

PACKAGE = str(Path(__file__).resolve().parents[1] / "torchtrack")


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="bench_track.py", description=__doc__.splitlines()[0])
    p.add_argument("--seq", help="a sequence folder (video.mp4, INIT.json) instead of rendering")
    p.add_argument("--frames", type=int, default=30, help="timed frames per setting (30)")
    p.add_argument("--device", default="cpu", help="cpu (default), cuda or cuda:N")
    p.add_argument("--config", help="YAML settings instead of the defaults")
    p.add_argument("--threads", type=int,
                   help="CPU threads scoring candidates (default 1; 0: one per core, up to 4)")
    p.add_argument("--repeat", type=int, default=2,
                   help="passes per setting, the fastest reported (2: a shared machine's "
                        "neighbours slow single passes by up to a third)")
    p.add_argument("--no-profile", action="store_true", help="skip the cProfile pass")
    p.add_argument("--top", type=int, default=14, help="rows of each profile table (14)")
    return p.parse_args(argv)


def load_sequence(seq: Path | None, frames: int, workdir: Path):
    """``(frames_bgr list, Annotation, image size)``: ``frames + 1`` frames from the annotation."""
    from torchtrack.annotation import load_init
    from torchtrack.synth import DEMO_BVH, SynthOptions, render_sequence
    from torchtrack.video import VideoReader

    if seq is None:
        seq = workdir / "seq"
        length = max(frames + 1, 16)
        print(f"rendering {length} frames, 640x480 ...", file=sys.stderr)
        render_sequence(DEMO_BVH, seq, SynthOptions(size=(640, 480), length=length,
                                                    rest_frames=5, blend_frames=10,
                                                    keep_depth_motion=False), progress=False)
    reader = VideoReader(seq / "video.mp4")
    ann = load_init(seq / "INIT.json", reader.size)
    clip = [img for _, img in reader.frames(ann.frame, ann.frame + frames + 1)]
    if len(clip) < 3:
        raise UserError(f"{seq} has too few frames after the annotated one")
    return clip, ann, reader.size


def track_pass(config, clip, ann, size, device, profile: cProfile.Profile | None = None):
    """Track ``clip`` once; returns the frames per second over frames 2.. ."""
    from torchtrack.run import WorkScale
    from torchtrack.tracker import build_tracker, focal_from_annotation

    work = WorkScale.of(size, config.work_width)         # frames scaled as track.py does
    focal, _ = focal_from_annotation(work.annotation(ann), work.size, config)
    tracker = build_tracker(config)
    model, state = tracker.initialise(work.frame(clip[0]), work.annotation(ann), focal,
                                      device=device)
    state = tracker.step(model, state, work.frame(clip[1]))     # warm-up, not timed
    tracker.outputs(model, state)
    if profile is not None:
        profile.enable()
    t0 = time.perf_counter()
    for frame in clip[2:]:
        state = tracker.step(model, state, work.frame(frame))    # the scaling is timed too
        tracker.outputs(model, state)                             # a host copy: a sync on GPU
    elapsed = time.perf_counter() - t0
    if profile is not None:
        profile.disable()
    if hasattr(tracker, "close"):
        tracker.close()                                           # an ensemble's workers
    n = len(clip) - 2
    return n / elapsed


def _members(config, device) -> str:
    """``"one tracker"`` or ``"ensemble of K in W worker processes"`` (as build_tracker)."""
    from torchtrack.tracker import build_tracker

    if config.ensemble == 1:
        return "one tracker"
    workers = build_tracker(config).workers if device.type == "cpu" else 1
    where = f"{workers} worker processes" if workers > 1 else "this process"
    return f"ensemble of {config.ensemble} in {where}"


def print_profile(profile: cProfile.Profile, frames: int, top: int) -> None:
    """The tracker's functions by cumulative time, then all functions by self time."""
    stats = pstats.Stats(profile).stats           # (file, line, name) -> (cc, nc, tt, ct, callers)
    total = sum(tt for _, _, tt, _, _ in stats.values())

    def name(key):
        file, line, func = key
        if file.startswith(PACKAGE):
            return f"torchtrack/{Path(file).relative_to(PACKAGE)}:{func}"
        return func if file == "~" else f"{Path(file).name}:{func}"

    def table(title, rows, col):
        print(f"\n{title} (ms per frame, profiled; {1e3 * total / frames:.0f} ms in all)")
        for key, v in rows[:top]:
            calls = v[1] / frames
            print(f"  {1e3 * v[col] / frames:8.2f}  {100 * v[col] / total:5.1f}%  "
                  f"{calls:7.1f} calls  {name(key)}")

    own = sorted(((k, v) for k, v in stats.items() if k[0].startswith(PACKAGE)),
                 key=lambda kv: -kv[1][3])
    table("torchtrack functions, cumulative", own, 3)
    table("all functions, self time", sorted(stats.items(), key=lambda kv: -kv[1][2]), 2)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        import torch

        from torchtrack.config import load_config
        from torchtrack.run import resolve_device

        if args.frames < 2:
            raise UserError(f"--frames must be at least 2, got {args.frames}")
        if args.repeat < 1:
            raise UserError(f"--repeat must be at least 1, got {args.repeat}")
        base = load_config(args.config, device=args.device, threads=args.threads)
        device = resolve_device(base.device)
        with tempfile.TemporaryDirectory() as tmp:
            clip, ann, size = load_sequence(Path(args.seq) if args.seq else None,
                                            args.frames, Path(tmp))
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
        from torchtrack.run import WorkScale
        work = WorkScale.of(size, base.work_width)
        print(f"{len(clip) - 2} timed frames {size[0]}x{size[1]}"
              + (f" (tracked at {work.size[0]}x{work.size[1]}, work_width)" if work.active else "")
              + f" on {device}"
              + (f", {base.threads or min(4, os.cpu_count() or 1)} scoring threads"
                 if device.type == "cpu" else
                 f" ({torch.cuda.get_device_name(device)})")
              + f"; load average {load:.1f} on {os.cpu_count()} cores")
        results = {}
        single = base.replace(ensemble=1)
        passes = [("default", base), ("1024", base.replace(candidates=1024))]
        if base.ensemble > 1:
            passes += [("one", single), ("one 1024", single.replace(candidates=1024))]
        for label, config in passes:
            runs = [track_pass(config, clip, ann, size, device) for _ in range(args.repeat)]
            fps = max(runs)
            results[label] = fps
            each = f"; passes {', '.join(f'{r:.2f}' for r in runs)}" if len(runs) > 1 else ""
            print(f"{config.candidates:5d} candidates, {config.root_candidates} root candidates,"
                  f" beam {config.beam}, {_members(config, device)}: {fps:6.2f} fps "
                  f"({1e3 / fps:.1f} ms per frame{each})")
        if not args.no_profile:
            # One tracker: an ensemble's members are that tracker, in worker processes that
            # cProfile does not see.
            profile = cProfile.Profile()
            track_pass(single, clip, ann, size, device, profile)
            print(f"\nprofiled: one tracker ({single.candidates} candidates)")
            print_profile(profile, len(clip) - 2, args.top)
    except UserError as e:
        print(f"bench_track.py: error: {e}", file=sys.stderr)
        return 2
    print(f"fps {results['default']:.2f} default, {results['1024']:.2f} at 1024 candidates")
    return 0


if __name__ == "__main__":
    sys.exit(main())
