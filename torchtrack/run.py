"""Running the tracker over a video: the engine behind ``tools/track.py``.

Everything a user can get wrong is checked before anything is written. Results are streamed
to OUTDIR row by row (a crash or Ctrl-C keeps every frame already tracked), frames are read
one at a time (constant memory), and ``resume=True`` continues an interrupted run from its
last complete frame.
"""
from __future__ import annotations

import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from . import __version__
from .annotation import Annotation, load_init
from .config import TrackerConfig
from .errors import UserError
from .results import FILES, ResultsWriter, read_table
from .skeleton import SEGMENTS
from .video import CorruptFrame, VideoReader


@dataclass
class RunSummary:
    """What a run did: frames written, where and why it stopped, and its speed."""
    outdir: Path
    first_frame: int
    last_frame: int
    frames_tracked: int
    fps: float
    status: str
    message: str = ""
    warnings: list[str] = field(default_factory=list)


class Progress:
    """A one-line progress report on stderr: frame, total, frames per second, time left."""

    def __init__(self, total: int, enabled: bool = True, stream=None):
        self.total, self.enabled = max(total, 1), enabled
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.start = time.perf_counter()
        self.done = 0
        self._last = 0.0

    def update(self, frame: int) -> None:
        self.done += 1
        if not self.enabled:
            return
        now = time.perf_counter()
        final = self.done >= self.total
        if not final and now - self._last < (0.25 if self.tty else 5.0):
            return
        self._last = now
        fps = self.done / max(now - self.start, 1e-9)
        left = (self.total - self.done) / max(fps, 1e-9)
        width = 24
        fill = int(width * self.done / self.total)
        bar = "#" * fill + "-" * (width - fill)
        line = (f"tracking [{bar}] {self.done}/{self.total} frames (frame {frame}) "
                f"{fps:5.1f} fps, {left:4.0f} s left")
        self.stream.write(("\r" + line + ("\n" if final else "")) if self.tty else line + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled and self.tty and self.done < self.total:
            self.stream.write("\n")
            self.stream.flush()


def resolve_device(name: str) -> torch.device:
    try:
        device = torch.device(name)
    except RuntimeError:
        raise UserError(f"unknown device {name!r} (use cpu, cuda or cuda:N)") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise UserError("--device cuda was asked for, but PyTorch sees no CUDA GPU here")
    if device.type not in ("cpu", "cuda"):
        raise UserError(f"device {name!r} is not supported (use cpu or cuda)")
    return device


def _common_frames(outdir: Path) -> np.ndarray:
    """Frames present in all four results files of an earlier run (in order)."""
    common = None
    for name in FILES:
        frames, _ = read_table(outdir / name, name[:-4])
        common = frames if common is None else common[: min(len(common), len(frames))]
        if len(frames) and not np.array_equal(frames[: len(common)], common):
            raise UserError(f"cannot resume: {outdir / name} disagrees with the other results files")
    return common


def _truncate(outdir: Path, keep: int) -> None:
    """Cut every results file to its header and its first ``keep`` rows (a crash may have left
    one file a row ahead of the others)."""
    for name in FILES:
        path = outdir / name
        lines = path.read_text().splitlines(keepends=True)
        path.write_text("".join(lines[: 1 + keep]))


def _load_rows(outdir: Path, frames: np.ndarray) -> dict:
    """The last rows of an earlier run, as arrays (the tracker's state is rebuilt from them)."""
    out = {}
    for name, shape in (("joints2d", (16, 2)), ("joints3d", (16, 3)), ("angles", (15, 3)),
                        ("scores", (16,))):
        f, v = read_table(outdir / f"{name}.csv", name)
        out[name] = v[: len(frames)].reshape((len(frames),) + shape)
    return out


def track_video(video: str | os.PathLike, init: str | os.PathLike | Annotation,
                outdir: str | os.PathLike, config: TrackerConfig | None = None, *,
                start: int | None = None, end: int | None = None,
                focal_px: float | None = None, resume: bool = False,
                visuals: bool = True, progress: bool = True,
                log=None) -> RunSummary:
    """Track ``video`` from the annotation ``init`` and write OUTDIR (INTERFACE.md).

    Args:
        video: a video file OpenCV reads, or a folder of images.
        init: an INIT.json path, or an :class:`Annotation` already parsed.
        outdir: the results folder (created; its files are replaced unless ``resume``).
        config: tracker settings (default: :class:`TrackerConfig`).
        start: the first frame to track (default: the annotated frame).
        end: one past the last frame to track (default: the end of the video).
        focal_px: the focal length in pixels, overriding INIT.json.
        resume: continue an earlier, interrupted run in ``outdir``.
        visuals: write overlay.mp4, motion.bvh and the pictures at the end.
        progress: show a progress line on stderr.
        log: where messages go (default stderr).

    Returns:
        A :class:`RunSummary`. User errors raise :class:`UserError` before anything is written.
    """
    from .tracker import build_tracker, focal_from_annotation  # heavy: import on use

    log = log or sys.stderr
    config = config or TrackerConfig()
    device = resolve_device(config.device)
    reader = VideoReader(video)
    n = len(reader)
    ann = init if isinstance(init, Annotation) else load_init(init, reader.size)
    if not 0 <= ann.frame < n:
        raise UserError(f"INIT.json annotates frame {ann.frame}, but the video has {n} frames")
    start = ann.frame if start is None else int(start)
    end = n if end is None else int(end)
    if start < 0:
        raise UserError(f"--start must be 0 or more, got {start}")
    if start >= n:
        raise UserError(f"--start {start} is past the end of the video ({n} frames, 0-{n - 1})")
    if end <= start:
        raise UserError(f"--end {end} must be after --start {start}")
    if start < ann.frame:
        raise UserError(f"--start {start} is before the annotated frame {ann.frame}: tracking "
                        f"runs forward from the annotation")
    end = min(end, n)
    outdir = Path(outdir)
    if outdir.exists() and not outdir.is_dir():
        raise UserError(f"--out {outdir} exists and is not a folder")

    calib_frame = None
    if ann.calibration is not None:
        cf = int(ann.calibration["frame"])
        if not 0 <= cf < n:
            raise UserError(f"the calibration frame {cf} is outside the video ({n} frames)")
    focal, focal_source = focal_from_annotation(ann, reader.size, config, focal_px)

    first = reader.read(ann.frame)
    tracker = build_tracker(config)
    model, state = tracker.initialise(first, ann, focal, device=device)
    warnings = list(ann.warnings)
    if focal_source.startswith("assumed"):
        warnings.append(f"no focal_px or calibration given: {focal_source}")
    for w in warnings:
        print(f"warning: {w}", file=log)

    meta_path = outdir / "track.json"
    resumed_from = None
    if resume:
        if not meta_path.exists():
            raise UserError(f"cannot resume: {meta_path} does not exist (run without --resume)")
        old = json.loads(meta_path.read_text())
        if old.get("config") != config.to_dict():
            raise UserError("cannot resume: the configuration differs from the interrupted run's "
                            "(give the same --config and options)")
        if int(old.get("start", -1)) != start:
            raise UserError(f"cannot resume: the interrupted run started at frame {old.get('start')}, "
                            f"not {start}")
        done = _common_frames(outdir)
        _truncate(outdir, len(done))
        if len(done):
            if done[-1] + 1 >= end:
                print(f"nothing to resume: frames {start}-{done[-1]} are already tracked", file=log)
            rows = _load_rows(outdir, done)
            state = tracker.restore(model, state, rows)
            resumed_from = int(done[-1]) + 1
    outdir.mkdir(parents=True, exist_ok=True)

    meta = {
        "version": __version__,
        "video": str(video), "init": str(init) if not isinstance(init, Annotation) else None,
        "start": start, "end": end, "frame_count_video": n, "video_fps": reader.fps,
        "image_size": list(reader.size),
        "config": config.to_dict(),
        "device": str(device),
        "focal_px": float(focal), "focal_source": focal_source, "k": 1.0 / float(focal),
        "principal_px": [float(x) for x in ann.principal_px],
        "height_m": float(ann.height_m),
        "bone_lengths_m": {s: float(v) for s, v in zip(SEGMENTS, model.bone_lengths.tolist())},
        "root_scale_m_per_px": float(model.root_scale),
        "warnings": warnings,
        "status": "running",
    }

    def write_meta(**extra):
        meta.update(extra)
        tmp = meta_path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(meta, indent=2))
        tmp.replace(meta_path)

    write_meta()
    first_new = start if resumed_from is None else resumed_from
    prog = Progress(end - first_new, enabled=progress, stream=log)
    status, message = "complete", ""
    tracked = 0
    last = first_new - 1
    t0 = time.perf_counter()
    writer = ResultsWriter(outdir, resume=resumed_from is not None)
    try:
        if first_new == ann.frame:
            writer.write(ann.frame, *tracker.outputs(model, state))
            tracked, last = 1, ann.frame
            prog.update(ann.frame)
            first_new += 1
        # Frames between the annotation and --start are tracked but not written.
        for idx, frame in reader.frames(min(first_new, state.frame + 1), end):
            state = tracker.step(model, state, frame)
            if idx >= first_new:
                writer.write(idx, *tracker.outputs(model, state))
                tracked += 1
                last = idx
                prog.update(idx)
        if last + 1 < end:
            status = "stopped"
            message = f"the video ended early: tracked up to frame {last}, expected {end - 1}"
    except CorruptFrame as e:
        status = "stopped"
        message = f"frame {e.index} could not be decoded; tracked up to frame {last}"
    except KeyboardInterrupt:
        status = "interrupted"
        message = f"interrupted; frames up to {last} are written (continue with --resume)"
    finally:
        writer.close()
        prog.close()
        elapsed = time.perf_counter() - t0
        fps = tracked / elapsed if elapsed > 0 else 0.0
        write_meta(status=status, message=message, last_frame=last,
                   frames_tracked=int(last - start + 1), fps_achieved=round(fps, 2),
                   resumed_from=resumed_from)
    if message:
        print(f"warning: {message}" if status == "stopped" else message, file=log)
    if visuals and status != "interrupted":
        _write_visuals(outdir, video, config, log)
    summary = RunSummary(outdir, start, last, tracked, fps, status, message, warnings)
    if status == "interrupted":
        raise KeyboardInterrupt
    return summary


def _write_visuals(outdir: Path, video, config: TrackerConfig, log) -> None:
    """Overlay, BVH and pictures; a failure here never loses the tracked results."""
    try:
        from . import views
        if config.smooth > 1:
            pass
        if hasattr(views, "write_visuals"):
            views.write_visuals(outdir, video=video)
        else:
            views.write_overlay(video, outdir, outdir / "overlay.mp4")
    except UserError as e:
        print(f"warning: pictures not written: {e}", file=log)
    try:
        from . import export
        export.write_bvh(outdir)
    except (ImportError, AttributeError):
        pass
    except UserError as e:
        print(f"warning: motion.bvh not written: {e}", file=log)
