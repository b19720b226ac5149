"""Running the tracker over a video: the engine behind ``tools/track.py``.

A run has three phases:

1. **Checks.** Everything a user can get wrong (video, INIT.json, frame range, device, an
   earlier run to resume) is checked and the tracker is initialised before anything is
   written: a :class:`~torchtrack.errors.UserError` leaves no OUTDIR behind, or an existing
   one untouched.
2. **Tracking.** Frames are read one at a time (constant memory) and every frame's rows are
   appended to OUTDIR's CSV files and flushed as it goes, so a crash or Ctrl-C keeps every
   frame already tracked; ``resume=True`` continues from the last frame whose rows are
   complete in all four files. A video that ends early or has an undecodable frame keeps what
   was tracked; track.json's ``status`` says ``stopped`` and its ``message`` where.
3. **Finishing.** With ``config.smooth > 1`` the raw rows are kept as ``*_raw.csv`` and
   joints2d/joints3d/angles are rewritten as a centred moving average
   (:func:`moving_average`); then the pictures and motion.bvh are written. A failure while
   finishing is reported as a warning and never touches the results.

Convention: frame numbers as in :mod:`torchtrack.video` (from 0); ``end`` is one past the
last frame tracked.
"""
from __future__ import annotations

import csv
import json
import os
import shutil
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from . import __version__
from .annotation import Annotation, load_init, parse_init
from .config import TrackerConfig
from .errors import UserError
from .results import FILES, ResultsWriter, format_row, header, read_table
from .skeleton import SEGMENTS
from .video import CorruptFrame, VideoReader

SMOOTHED = ("joints2d", "joints3d", "angles")   # the files --smooth rewrites (not scores)
_SHAPES = {"joints2d": (16, 2), "joints3d": (16, 3), "angles": (15, 3), "scores": (16,)}


@dataclass
class RunSummary:
    """What a run did.

    Fields:
        outdir: the results folder.
        first_frame, last_frame: the first and last frame with rows on disk.
        frames_tracked: rows on disk (``last_frame - first_frame + 1``).
        fps: frames per second of this call's tracking (annotated frame excluded).
        status: ``complete``, ``stopped`` (the video ended early or a frame was unreadable)
            or ``interrupted`` (Ctrl-C; :func:`track_video` then raises KeyboardInterrupt).
        message: where and why a run stopped ("" when complete).
        warnings: the annotation's and the focal length's warnings.
    """
    outdir: Path
    first_frame: int
    last_frame: int
    frames_tracked: int
    fps: float
    status: str
    message: str = ""
    warnings: list[str] = field(default_factory=list)


class Progress:
    """A progress line on ``stream``: frames done, total, frames per second, time left.

    On a terminal the line is redrawn in place (``\\r``) four times a second; piped into a
    file or another program, a plain line is written every ``pipe_every_s`` seconds, so logs
    stay short. The last frame always gets its line.
    """

    def __init__(self, total: int, enabled: bool = True, stream=None, pipe_every_s: float = 5.0):
        self.total, self.enabled = max(total, 1), enabled
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.every = 0.25 if self.tty else pipe_every_s
        self.start = time.perf_counter()
        self.done = 0
        self._last = self.start    # the first line after ``every`` s: a rate needs frames
        self._width = 0

    def update(self, frame: int) -> None:
        self.done += 1
        if not self.enabled:
            return
        now = time.perf_counter()
        final = self.done >= self.total
        if not final and now - self._last < self.every:
            return
        self._last = now
        fps = self.done / max(now - self.start, 1e-9)
        left = (self.total - self.done) / max(fps, 1e-9)
        width = 24
        fill = int(width * min(self.done, self.total) / self.total)
        bar = "#" * fill + "-" * (width - fill)
        line = (f"tracking [{bar}] {self.done}/{self.total} frames (frame {frame}) "
                f"{fps:5.1f} fps, {left:4.0f} s left")
        if self.tty:
            self.stream.write("\r" + line.ljust(self._width) + ("\n" if final else ""))
            self._width = len(line)
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self) -> None:
        """End an unfinished line on a terminal (after an interruption or an early stop)."""
        if self.enabled and self.tty and 0 < self.done < self.total:
            self.stream.write("\n")
            self.stream.flush()


def resolve_device(name: str) -> torch.device:
    """``torch.device`` of a ``--device`` value, or a UserError (unknown, or no CUDA here)."""
    try:
        device = torch.device(name)
    except RuntimeError:
        raise UserError(f"unknown device {name!r} (use cpu, cuda or cuda:N)") from None
    if device.type not in ("cpu", "cuda"):
        raise UserError(f"device {name!r} is not supported (use cpu, cuda or cuda:N)")
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise UserError(f"--device {name} was asked for, but PyTorch sees no CUDA GPU here "
                            f"(use --device cpu)")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise UserError(f"--device {name}: there are only {torch.cuda.device_count()} "
                            f"CUDA GPUs (cuda:0 to cuda:{torch.cuda.device_count() - 1})")
    return device


# ----------------------------------------------------------------------------- smoothing

def moving_average(values: np.ndarray, window: int, period: float | None = None) -> np.ndarray:
    """Centred moving average of ``values (F, C)`` over ``window`` frames, per column.

    An odd window averages ``window // 2`` frames either side with equal weights; an even one
    is the centred "2 x N" average (``window // 2`` either side, the two outermost weighted
    1/2), so both are symmetric and never shift the motion in time. Near the ends the window
    shrinks symmetrically, so the first and last rows are kept as they are (the first is the
    annotation). NaN (a lost value) stays NaN and is left out of its neighbours' averages.
    With ``period`` (360 for angles in degrees) values are averaged as angles: offsets from
    the centre value are wrapped into ``[-period/2, period/2)`` first, and so is the result.

    Returns:
        ``(F, C)`` float64; ``window <= 1`` returns a copy.
    """
    x = np.asarray(values, dtype=np.float64)
    if x.ndim != 2:
        raise ValueError(f"values must have shape (F, C), got {x.shape}")
    out = x.copy()
    half = int(window) // 2
    if window <= 1 or len(x) < 3:
        return out
    taps = np.ones(2 * half + 1)
    if window % 2 == 0:
        taps[0] = taps[-1] = 0.5

    def wrap(a):
        return (a + period / 2) % period - period / 2

    last = len(x) - 1
    for i in range(1, last):
        r = min(half, i, last - i)
        w = taps[half - r: half + r + 1, None]                               # (2r+1, 1)
        win = x[i - r: i + r + 1]                                            # (2r+1, C)
        centre = x[i]
        if period is not None:
            win = wrap(win - centre)
        ok = np.isfinite(win)
        mean = (w * np.where(ok, win, 0.0)).sum(0) / np.maximum((w * ok).sum(0), 1e-12)
        mean = wrap(centre + mean) if period is not None else mean
        out[i] = np.where(np.isfinite(centre), mean, np.nan)
    return out


def smooth_results(outdir: str | os.PathLike, window: int) -> None:
    """Rewrite joints2d/joints3d/angles.csv of ``outdir`` smoothed over ``window`` frames,
    keeping the rows as tracked in ``*_raw.csv`` (each file replaced atomically: at every
    moment both the raw rows and a complete ``<kind>.csv`` are on disk)."""
    outdir = Path(outdir)
    for kind in SMOOTHED:
        path, raw = outdir / f"{kind}.csv", outdir / f"{kind}_raw.csv"
        frames, values = read_table(path, kind)
        _atomic_copy(path, raw)
        smooth = moving_average(values, window, period=360.0 if kind == "angles" else None)
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(header(kind))
            w.writerows(format_row(fr, row) for fr, row in zip(frames, smooth))
        tmp.replace(path)


def _atomic_copy(src: Path, dst: Path) -> None:
    tmp = dst.with_name(dst.name + ".tmp")
    shutil.copyfile(src, tmp)
    tmp.replace(dst)


# ----------------------------------------------------------------------------- resuming

@dataclass(frozen=True)
class _Written:
    """The complete rows an earlier run left in OUTDIR.

    Fields:
        frames: ``(F,)`` the frames whose rows are complete in all four files.
        lines: per kind, the header line and the ``F`` row lines as they are on disk.
        rows: per kind, ``(F, ...)`` arrays (:meth:`Tracker.restore`'s ``rows``).
    """
    frames: np.ndarray
    lines: dict
    rows: dict


def _read_written(outdir: Path, start: int) -> _Written:
    """Read an earlier run's rows for resuming, without changing anything on disk.

    The raw rows (``*_raw.csv``, left by ``--smooth``) are the source where they exist. A row
    cut short by a crash (no line end) and rows that another file lacks are dropped.
    """
    lines, frames = {}, {}
    for name in FILES:
        kind = name[:-4]
        path = outdir / f"{kind}_raw.csv"
        path = path if path.exists() else outdir / name
        if not path.exists():
            raise UserError(f"cannot resume: {outdir / name} is missing (run without --resume)")
        with open(path, newline="") as f:
            text = f.read().splitlines(keepends=True)
        done = [ln for ln in text if ln.endswith("\n")]
        parsed = list(csv.reader(done))
        if not parsed or parsed[0] != header(kind):
            raise UserError(f"cannot resume: {path} does not start with the {kind} header")
        width = len(header(kind))
        good = 0
        for cells in parsed[1:]:
            if len(cells) != width:
                break
            good += 1
        lines[kind] = done[: 1 + good]
        frames[kind] = np.array([int(c[0]) for c in parsed[1: 1 + good]], dtype=np.int64)
    count = min(len(f) for f in frames.values())
    common = frames["joints2d"][:count]
    for kind, f in frames.items():
        if not np.array_equal(f[:count], common):
            raise UserError(f"cannot resume: {kind}.csv in {outdir} lists other frames than "
                            f"joints2d.csv (run without --resume)")
    if not np.array_equal(common, np.arange(start, start + count)):
        raise UserError(f"cannot resume: the rows in {outdir} are not the frames {start}, "
                        f"{start + 1}, ... one after another (run without --resume)")
    rows = {}
    for kind, text in lines.items():
        lines[kind] = text[: 1 + count]
        body = list(csv.reader(lines[kind][1:]))
        values = np.array([[float(c) if c else np.nan for c in r[1:]] for r in body],
                          dtype=np.float64)
        rows[kind] = values.reshape((count,) + _SHAPES[kind])
    return _Written(common, lines, rows)


def _rewrite_written(outdir: Path, written: _Written) -> None:
    """Put the rows to continue from back into the four CSV files (raw ones, unsmoothed)."""
    for kind, text in written.lines.items():
        path = outdir / f"{kind}.csv"
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text("".join(text), newline="")
        tmp.replace(path)
        (outdir / f"{kind}_raw.csv").unlink(missing_ok=True)


def _read_meta(path: Path) -> dict:
    if not path.exists():
        raise UserError(f"cannot resume: {path} does not exist (run without --resume)")
    try:
        meta = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise UserError(f"cannot resume: {path} cannot be read ({e}); run without --resume") \
            from None
    if not isinstance(meta, dict):
        raise UserError(f"cannot resume: {path} is not a track.json (run without --resume)")
    return meta


# ----------------------------------------------------------------------------- the run

@dataclass(frozen=True)
class WorkScale:
    """How frames are scaled for tracking (``work_width``) and pixels mapped between the
    video and the tracker: ``u_work = (u + 0.5) sx - 0.5``, the same for v with ``sy``
    (pixel centres at integers, INTERFACE.md). ``(1, 1)`` leaves everything as it is."""
    sx: float = 1.0
    sy: float = 1.0
    size: tuple[int, int] = (0, 0)     # the working frame size (W, H)

    @staticmethod
    def of(video_size: tuple[int, int], work_width: int) -> "WorkScale":
        """Frames wider than ``work_width`` (0: none) scaled down to it, the aspect kept."""
        w, h = video_size
        if not 0 < work_width < w:
            return WorkScale(1.0, 1.0, (w, h))
        size = (int(work_width), max(1, round(h * work_width / w)))
        return WorkScale(size[0] / w, size[1] / h, size)

    @property
    def active(self) -> bool:
        return (self.sx, self.sy) != (1.0, 1.0)

    def to_work(self, uv: np.ndarray) -> np.ndarray:
        """``(..., 2)`` video pixels -> working pixels."""
        return (np.asarray(uv, dtype=np.float64) + 0.5) * (self.sx, self.sy) - 0.5

    def to_video(self, uv: np.ndarray) -> np.ndarray:
        """``(..., 2)`` working pixels -> video pixels."""
        return (np.asarray(uv, dtype=np.float64) + 0.5) / (self.sx, self.sy) - 0.5

    def frame(self, frame: np.ndarray) -> np.ndarray:
        """A video frame at the working size (area-averaged)."""
        if not self.active:
            return frame
        import cv2
        return cv2.resize(frame, self.size, interpolation=cv2.INTER_AREA)

    def annotation(self, ann: Annotation) -> Annotation:
        """``ann`` in working pixels (its joints, widths, focal length, principal point and
        calibration frame)."""
        if not self.active:
            return ann
        cal = None if ann.calibration is None else {
            **ann.calibration, "joints": self.to_work(ann.calibration["joints"])}
        return replace(ann, joints_uv=self.to_work(ann.joints_uv),
                       widths_px=np.asarray(ann.widths_px) * self.sx,
                       focal_px=None if ann.focal_px is None else ann.focal_px * self.sx,
                       principal_px=self.to_work(ann.principal_px), calibration=cal)


def _read_frame(reader: VideoReader, index: int):
    """One frame, for the checks: an undecodable one is the user's error there."""
    try:
        return reader.read(index)
    except CorruptFrame as e:
        raise UserError(f"the first frame cannot be used: {e}") from None


def _annotation(init, reader: VideoReader, outdir: Path, auto_frame: int,
                auto_init: bool, resume: bool) -> tuple[Annotation, dict | None, str | None]:
    """The first-frame annotation: parsed INIT.json, or detected (``auto_init``).

    Returns:
        ``(annotation, detected, source)``: ``detected`` is the INIT.json dict to write into
        OUTDIR (auto-init), ``source`` the file the annotation came from.
    """
    if isinstance(init, Annotation):
        return init, None, None
    if not auto_init:
        if init is None:
            raise UserError("give INIT.json (the first frame's joints) or use auto-init")
        return load_init(init, reader.size), None, str(init)
    saved = outdir / "INIT.json"
    if resume and saved.exists():           # the detection the interrupted run used
        return load_init(saved, reader.size), None, str(saved)
    from .autoinit import detect_init

    detected = detect_init(_read_frame(reader, auto_frame), frame=auto_frame)
    try:
        ann = parse_init(detected, reader.size)
    except UserError as e:
        raise UserError(f"auto-init found a pose that cannot start tracking: {e}") from None
    return ann, detected, str(saved)


def track_video(video: str | os.PathLike, init: str | os.PathLike | Annotation | None,
                outdir: str | os.PathLike, config: TrackerConfig | None = None, *,
                start: int | None = None, end: int | None = None,
                focal_px: float | None = None, resume: bool = False, auto_init: bool = False,
                visuals: bool = True, progress: bool = True, log=None) -> RunSummary:
    """Track ``video`` from the annotation ``init`` and write OUTDIR (INTERFACE.md).

    Args:
        video: a video file OpenCV reads, or a folder of images.
        init: an INIT.json path or an :class:`Annotation`; None with ``auto_init``.
        outdir: the results folder (created; its results are replaced unless ``resume``).
        config: tracker settings (default: :class:`TrackerConfig`); ``config.smooth > 1``
            smooths the output at the end (raw rows kept as ``*_raw.csv``).
        start: the first frame to write (default: the annotated frame; frames between the
            annotation and ``start`` are tracked, not written).
        end: one past the last frame to track (default: the end of the video).
        focal_px: the focal length in pixels, overriding INIT.json.
        resume: continue an earlier, interrupted run in ``outdir`` from its last frame whose
            rows are complete (same configuration and ``start``; ``end`` may differ).
        auto_init: detect the first frame's joints (frame ``start``, default 0) with
            :mod:`torchtrack.autoinit`; the INIT.json used is written into OUTDIR.
        visuals: write overlay.mp4, motion.bvh and the pictures at the end.
        progress: show a progress line on ``log``.
        log: where messages go (default stderr).

    Returns:
        A :class:`RunSummary`. User errors raise :class:`UserError` before anything is
        written; Ctrl-C raises KeyboardInterrupt after the rows so far are safe on disk.
    """
    from .tracker import build_tracker, focal_from_annotation  # heavy: import on use

    log = log or sys.stderr
    config = config or TrackerConfig()
    outdir = Path(outdir)

    # 1. Checks: nothing is written until all of them pass.
    device = resolve_device(config.device)
    if outdir.exists() and not outdir.is_dir():
        raise UserError(f"--out {outdir} exists and is not a folder")
    reader = VideoReader(video)
    n = len(reader)
    if start is not None and int(start) < 0:
        raise UserError(f"--start must be 0 or more, got {start}")
    if start is not None and int(start) >= n:
        raise UserError(f"--start {start} is past the end of the video ({n} frames, 0-{n - 1})")
    ann, detected, init_source = _annotation(init, reader, outdir,
                                             0 if start is None else int(start), auto_init,
                                             resume)
    if not 0 <= ann.frame < n:
        raise UserError(f"INIT.json annotates frame {ann.frame}, but the video has {n} frames "
                        f"(0-{n - 1})")
    start = ann.frame if start is None else int(start)
    end = n if end is None else int(end)
    if start < ann.frame:
        raise UserError(f"--start {start} is before the annotated frame {ann.frame}: tracking "
                        f"runs forward from the annotation")
    if end <= start:
        raise UserError(f"--end {end} must be after --start {start}")
    end = min(end, n)
    if ann.calibration is not None and not 0 <= int(ann.calibration["frame"]) < n:
        raise UserError(f"the calibration frame {ann.calibration['frame']} is outside the "
                        f"video ({n} frames)")
    # The tracker sees frames at the working size; what is written is in the video's pixels.
    work = WorkScale.of(reader.size, config.work_width)
    work_ann = work.annotation(ann)
    focal, focal_source = focal_from_annotation(
        work_ann, work.size, config, None if focal_px is None else focal_px * work.sx)

    meta_path = outdir / "track.json"
    written = None
    if resume:
        old = _read_meta(meta_path)
        if old.get("config") != config.to_dict():
            raise UserError("cannot resume: the configuration differs from the interrupted "
                            "run's (give the same --config and options)")
        if old.get("start") != start:
            raise UserError(f"cannot resume: the interrupted run started at frame "
                            f"{old.get('start')}, not {start}")
        written = _read_written(outdir, start)

    tracker = build_tracker(config)
    model, state = tracker.initialise(work.frame(_read_frame(reader, ann.frame)), work_ann,
                                      focal, device=device)
    resumed_from = None
    if written is not None and len(written.frames):
        rows = {**written.rows, "joints2d": work.to_work(written.rows["joints2d"])}
        state = tracker.restore(model, state, rows)
        # restore() counts the rows from the annotated frame; they begin at ``start``.
        state = replace(state, frame=int(written.frames[-1]))
        resumed_from = int(written.frames[-1]) + 1

    warnings = list(ann.warnings)
    if focal_source.startswith("assumed"):
        warnings.append(f"no focal_px or calibration given: {focal_source}")
    for w in warnings:
        print(f"warning: {w}", file=log)
    if resumed_from is not None and resumed_from >= end:
        print(f"nothing to resume: frames {start}-{resumed_from - 1} are already tracked",
              file=log)

    # 2. Tracking, every row on disk as soon as it is known.
    outdir.mkdir(parents=True, exist_ok=True)
    if written is not None:
        _rewrite_written(outdir, written)
    else:
        for kind in SMOOTHED:                 # a stale earlier run's raw rows
            (outdir / f"{kind}_raw.csv").unlink(missing_ok=True)
    if detected is not None:
        (outdir / "INIT.json").write_text(json.dumps(detected, indent=2) + "\n")
    meta = {
        "version": __version__,
        "video": str(video), "init": init_source, "auto_init": bool(auto_init),
        "start": start, "end": end, "frame_count_video": n, "video_fps": reader.fps,
        "image_size": list(reader.size), "work_size": list(work.size),
        "config": config.to_dict(),
        "device": str(device),
        "processes": int(getattr(tracker, "processes", 1)),
        "focal_px": float(focal) / work.sx, "focal_source": focal_source,
        "k": work.sx / float(focal),
        "principal_px": [float(x) for x in ann.principal_px],
        "height_m": float(ann.height_m),
        "bone_lengths_m": {s: float(v) for s, v in zip(SEGMENTS, model.bone_lengths.tolist())},
        "root_scale_m_per_px": float(model.root_scale) * work.sx,
        "warnings": warnings,
        "status": "running",
        "smoothed": 0,
    }
    if resume:
        meta["fps_achieved"] = old.get("fps_achieved")

    def write_meta(**extra):
        meta.update(extra)
        tmp = meta_path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(meta, indent=2) + "\n")
        tmp.replace(meta_path)

    write_meta()
    first_new = start if resumed_from is None else resumed_from
    first_step = state.frame + 1          # frames before first_new are tracked, not written
    write_first = first_new == ann.frame
    prog = Progress(max(end - first_step, 0) + write_first, enabled=progress, stream=log)
    status, message = "failed", "stopped by an error (see the traceback)"
    steps, last = 0, first_new - 1
    t0 = time.perf_counter()
    writer = ResultsWriter(outdir, resume=written is not None)

    def row():
        joints2d, *rest = tracker.outputs(model, state)
        return (work.to_video(joints2d) if work.active else joints2d, *rest)
    try:
        if write_first:
            writer.write(ann.frame, *row())
            last = ann.frame
            prog.update(ann.frame)
        for idx, frame in reader.frames(first_step, end):
            state = tracker.step(model, state, work.frame(frame))
            steps += 1
            if idx >= first_new:
                writer.write(idx, *row())
                last = idx
            prog.update(idx)
        status, message = "complete", ""
        if last + 1 < end:
            status = "stopped"
            message = (f"the video ended early, at frame {last + 1} of the {end} expected: "
                       f"frames {start}-{last} are written")
    except (CorruptFrame, UserError) as e:
        status = "stopped"
        what = f"frame {e.index} could not be decoded" if isinstance(e, CorruptFrame) else str(e)
        message = f"{what}; stopped there: frames {start}-{last} are written"
    except KeyboardInterrupt:
        status = "interrupted"
        message = f"interrupted: frames {start}-{last} are written (continue with --resume)"
    finally:
        writer.close()
        prog.close()
        elapsed = time.perf_counter() - t0
        fps = steps / elapsed if steps and elapsed > 0 else 0.0
        write_meta(status=status, message=message, last_frame=last,
                   frames_tracked=int(last - start + 1), resumed_from=resumed_from,
                   restarts={k: dict(v) for k, v in tracker.restarts.items()},
                   **({"fps_achieved": round(fps, 2)} if steps else {}))
    if message:
        print(f"warning: {message}" if status == "stopped" else message, file=log)
    summary = RunSummary(outdir, start, last, int(last - start + 1), fps, status, message,
                         warnings)
    if status == "interrupted":
        raise KeyboardInterrupt

    # 3. Finishing: smoothing, pictures, BVH. The rows as tracked are safe by now.
    if config.smooth > 1 and last >= start:
        smooth_results(outdir, config.smooth)
        write_meta(smoothed=config.smooth)
    if visuals and last >= start:
        _write_visuals(outdir, video, log)
    return summary


def _write_visuals(outdir: Path, video, log) -> None:
    """overlay.mp4 and the other pictures, then motion.bvh. Each is optional output: any
    failure becomes one warning line, and the results files are only read."""
    from .export import write_bvh
    from .views import write_visuals

    for what, make in (("pictures", lambda: write_visuals(outdir, video=video)),
                       ("motion.bvh", lambda: write_bvh(outdir))):
        try:
            make()
        except Exception as e:      # noqa: BLE001 -- optional output must not fail the run
            detail = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            print(f"warning: {what} not written: {detail}", file=log)
