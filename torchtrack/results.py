"""The results folder of INTERFACE.md: CSV headers, a streaming writer and a reader.

Every tool that writes or reads ``joints2d.csv``, ``joints3d.csv``, ``angles.csv`` or
``scores.csv`` goes through this module, so the headers exist in one place.

Convention: one row per frame, the frame number first; a value that was lost is an empty
cell (read back as NaN); angles are degrees, 3D joints camera metres, 2D joints pixels.
"""
from __future__ import annotations

import csv
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import numpy as np

from .errors import UserError
from .skeleton import JOINTS, SEGMENTS

FILES = ("joints2d.csv", "joints3d.csv", "angles.csv", "scores.csv")


def header(kind: str) -> list[str]:
    """Column names of one results file (``kind`` is the file name without ``.csv``)."""
    if kind == "joints2d":
        cols = [f"{j}_{a}" for j in JOINTS for a in "uv"]
    elif kind == "joints3d":
        cols = [f"{j}_{a}" for j in JOINTS for a in "xyz"]
    elif kind == "angles":
        cols = [f"{s}_{a}" for s in SEGMENTS for a in "zyx"]
    elif kind == "scores":
        cols = list(JOINTS)
    else:
        raise ValueError(f"unknown results file kind {kind!r}")
    return ["frame"] + cols


def _cell(x: float) -> str:
    return "" if not np.isfinite(x) else f"{x:.6g}"


def format_row(frame: int, values: Iterable[float]) -> list[str]:
    return [str(int(frame))] + [_cell(float(v)) for v in values]


class ResultsWriter:
    """Appends rows to the four CSV files as frames are tracked, flushing every row.

    A crash or Ctrl-C keeps every frame already written. With ``resume=True`` the files are
    opened for appending (their headers are checked, not rewritten).
    """

    def __init__(self, outdir: str | os.PathLike, resume: bool = False):
        self.outdir = Path(outdir)
        self.outdir.mkdir(parents=True, exist_ok=True)
        self._files = {}
        self._writers = {}
        for name in FILES:
            kind = name[:-4]
            path = self.outdir / name
            exists = resume and path.exists() and path.stat().st_size > 0
            if exists:
                with open(path, newline="") as f:
                    first = next(csv.reader(f), None)
                if first != header(kind):
                    raise UserError(f"cannot resume: {path} has an unexpected header")
            f = open(path, "a" if exists else "w", newline="")
            w = csv.writer(f)
            if not exists:
                w.writerow(header(kind))
            self._files[kind], self._writers[kind] = f, w

    def write(self, frame: int, joints2d: np.ndarray, joints3d: np.ndarray,
              angles_deg: np.ndarray, scores: np.ndarray) -> None:
        """Write one frame: ``joints2d (16, 2)``, ``joints3d (16, 3)``, ``angles_deg (15, 3)``
        in (z, y, x) order, ``scores (16,)``; NaN marks a lost value."""
        for kind, arr in (("joints2d", joints2d), ("joints3d", joints3d),
                          ("angles", angles_deg), ("scores", scores)):
            self._writers[kind].writerow(format_row(frame, np.asarray(arr, dtype=float).ravel()))
            self._files[kind].flush()

    def close(self) -> None:
        for f in self._files.values():
            f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


@dataclass(frozen=True)
class Results:
    """A results folder read back.

    Fields:
        frames: ``(F,)`` int frame numbers.
        joints2d: ``(F, 16, 2)`` pixels.
        joints3d: ``(F, 16, 3)`` camera metres, or None when the file is absent.
        angles_deg: ``(F, 15, 3)`` (z, y, x) degrees, or None.
        scores: ``(F, 16)`` in [0, 1], or None.
    """
    frames: np.ndarray
    joints2d: np.ndarray
    joints3d: np.ndarray | None
    angles_deg: np.ndarray | None
    scores: np.ndarray | None


def read_table(path: str | os.PathLike, kind: str) -> tuple[np.ndarray, np.ndarray]:
    """Read one results CSV; returns ``frames (F,)`` and ``values (F, C)`` (NaN for empty)."""
    path = Path(path)
    if not path.exists():
        raise UserError(f"{path} does not exist")
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows or rows[0] != header(kind):
        raise UserError(f"{path} does not start with the {kind} header of INTERFACE.md")
    body = [r for r in rows[1:] if r]
    width = len(header(kind))
    for i, r in enumerate(body):
        if len(r) != width:
            raise UserError(f"{path} line {i + 2} has {len(r)} cells, expected {width}")
    frames = np.array([int(r[0]) for r in body], dtype=np.int64)
    values = np.array([[float(c) if c != "" else np.nan for c in r[1:]] for r in body],
                      dtype=np.float64).reshape(len(body), width - 1)
    return frames, values


def read_results(outdir: str | os.PathLike) -> Results:
    """Read a results folder; only ``joints2d.csv`` is required."""
    outdir = Path(outdir)
    frames, j2 = read_table(outdir / "joints2d.csv", "joints2d")
    out = {}
    for kind, shape in (("joints3d", (16, 3)), ("angles", (15, 3)), ("scores", (16,))):
        path = outdir / f"{kind}.csv"
        if path.exists():
            f2, v = read_table(path, kind)
            if not np.array_equal(f2, frames):
                raise UserError(f"{path} covers other frames than joints2d.csv")
            out[kind] = v.reshape((len(frames),) + shape)
        else:
            out[kind] = None
    return Results(frames, j2.reshape(len(frames), 16, 2), out["joints3d"], out["angles"],
                   out["scores"])
