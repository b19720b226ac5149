"""Reading and writing video: a file OpenCV reads, or a folder of images sorted by name.

Frames are streamed one at a time (constant memory on long videos) as ``(H, W, 3)`` uint8
BGR arrays, OpenCV's layout; frame numbers start at 0.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from .errors import UserError

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm"}


class CorruptFrame(Exception):
    """A frame in the middle of a video could not be decoded."""

    def __init__(self, index: int, reason: str):
        super().__init__(f"frame {index}: {reason}")
        self.index = index


class VideoReader:
    """Streams the frames of a video file or an image folder.

    Raises :class:`UserError` at construction for a missing, unreadable or empty input.
    ``len()`` is the frame count (for files, as the container reports it: a video may end
    earlier, which iteration reports by stopping).
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if not self.path.exists():
            raise UserError(f"video not found: {self.path}")
        self._images: list[Path] | None = None
        if self.path.is_dir():
            self._images = sorted(p for p in self.path.iterdir()
                                  if p.suffix.lower() in IMAGE_SUFFIXES)
            if not self._images:
                raise UserError(f"the folder {self.path} holds no images "
                                f"({', '.join(sorted(IMAGE_SUFFIXES))})")
            first = cv2.imread(str(self._images[0]), cv2.IMREAD_COLOR)
            if first is None:
                raise UserError(f"cannot read the image {self._images[0]}")
            self.height, self.width = first.shape[:2]
            self.fps = 30.0
            self._count = len(self._images)
        else:
            cap = cv2.VideoCapture(str(self.path))
            ok, first = cap.read() if cap.isOpened() else (False, None)
            if not cap.isOpened():
                raise UserError(f"cannot open {self.path} as a video (not a video file, "
                                f"or a codec OpenCV lacks)")
            if not ok or first is None:
                cap.release()
                raise UserError(f"{self.path} holds no frames (empty or unreadable video)")
            self.height, self.width = first.shape[:2]
            fps = cap.get(cv2.CAP_PROP_FPS)
            self.fps = float(fps) if fps and np.isfinite(fps) and fps > 0 else 30.0
            count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
            self._count = max(count, 1)
            cap.release()

    def __len__(self) -> int:
        return self._count

    @property
    def size(self) -> tuple[int, int]:
        """``(W, H)`` in pixels."""
        return self.width, self.height

    def frames(self, start: int = 0, end: int | None = None) -> Iterator[tuple[int, np.ndarray]]:
        """Yield ``(index, frame)`` for ``start <= index < end`` (``end=None``: to the end).

        A frame that cannot be decoded raises :class:`CorruptFrame`; the end of the video
        simply ends the iteration.
        """
        end = self._count if end is None else min(end, self._count)
        if self._images is not None:
            for i in range(start, end):
                img = cv2.imread(str(self._images[i]), cv2.IMREAD_COLOR)
                if img is None:
                    raise CorruptFrame(i, f"cannot read {self._images[i].name}")
                if img.shape[:2] != (self.height, self.width):
                    raise CorruptFrame(i, f"{self._images[i].name} is {img.shape[1]}x"
                                          f"{img.shape[0]}, not {self.width}x{self.height}")
                yield i, img
            return
        cap = cv2.VideoCapture(str(self.path))
        try:
            i = 0
            if start > 0:
                cap.set(cv2.CAP_PROP_POS_FRAMES, start)
                if int(cap.get(cv2.CAP_PROP_POS_FRAMES)) != start:
                    # Some containers cannot seek: decode and drop.
                    cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                    while i < start and cap.grab():
                        i += 1
                i = start
            while i < end:
                ok, img = cap.read()
                if not ok or img is None:
                    return
                yield i, img
                i += 1
        finally:
            cap.release()

    def read(self, index: int) -> np.ndarray:
        """One frame by number."""
        if not 0 <= index < self._count:
            raise UserError(f"frame {index} is outside the video (it has {self._count} frames)")
        for _, img in self.frames(index, index + 1):
            return img
        raise UserError(f"frame {index} could not be read from {self.path}")


class VideoWriter:
    """Writes ``(H, W, 3)`` uint8 BGR frames to an .mp4 (``mp4v``) or a folder of PNGs."""

    def __init__(self, path: str | os.PathLike, fps: float, size: tuple[int, int]):
        self.path = Path(path)
        self.size = size
        self._folder = self.path.suffix == ""
        self._n = 0
        if self._folder:
            self.path.mkdir(parents=True, exist_ok=True)
            self._cap = None
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._cap = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"),
                                        float(fps), size)
            if not self._cap.isOpened():
                raise UserError(f"cannot write the video {self.path}")

    def write(self, frame: np.ndarray) -> None:
        if (frame.shape[1], frame.shape[0]) != self.size:
            raise ValueError(f"frame is {frame.shape[1]}x{frame.shape[0]}, writer expects "
                             f"{self.size[0]}x{self.size[1]}")
        if self._folder:
            cv2.imwrite(str(self.path / f"{self._n:06d}.png"), frame)
        else:
            self._cap.write(frame)
        self._n += 1

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
