"""Scoring a results folder against ground truth: 2D pixel error, PCK, lost frames, MPJPE,
PA-MPJPE and acceleration error, overall and per joint.

Convention:

* Frames are matched by frame number. Every ground-truth frame in the evaluated range counts;
  a frame the prediction lacks, and a NaN (empty) cell, is a *missing* prediction.
* 2D error is the Euclidean distance in pixels per (frame, joint). Its mean, median and 95th
  percentile are taken over the predicted (finite) values only; missing ones are reported as
  ``missing`` and count as failures in PCK and as lost frames, so that dropping a hard frame
  never improves a score.
* A frame is *lost* when its mean 2D error over the joints exceeds ``lost_px`` (20 px) or any
  of its joints is missing.
* 3D metrics (millimetres; results files hold metres) need ``joints3d`` in both. MPJPE is taken
  after subtracting each skeleton's pelvis (the pelvis, then 0, is in the mean, as in the
  Human3.6M protocol); PA-MPJPE after the per-frame similarity
  (scale, rotation, translation) that best maps the prediction onto the truth (Umeyama 1991,
  reflections excluded), over frames whose 16 predicted joints are all finite.
* Acceleration error is ``|a_pred - a_gt|`` with ``a[t] = x[t+1] - 2 x[t] + x[t-1]`` over three
  consecutive frames all present: px/frame^2 on the image joints, mm/frame^2 on the
  pelvis-aligned 3D joints.
* With ``free_sides``, each frame of the prediction is first taken as labelled or with left and
  right exchanged, whichever lies nearer the truth in 2D (its 3D joints exchanged alike): how
  well the joints are found whatever sides they are given (a diagnostic, not the score).
* Statistics over an empty set are NaN, written to JSON as ``null``.
"""
from __future__ import annotations

import json
import math
import os
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .errors import UserError
from .results import Results, read_results
from .skeleton import JOINTS, SIDE_SWAP

PCK_PX = 10.0
LOST_PX = 20.0
M_TO_MM = 1000.0


# ----------------------------------------------------------------------------- pure functions

def align_to_frames(frames: np.ndarray, pred_frames: np.ndarray,
                    values: np.ndarray | None) -> np.ndarray | None:
    """Reorder ``values (Fp, ...)`` given at ``pred_frames (Fp,)`` onto ``frames (F,)``.

    Returns ``(F, ...)`` with NaN where the prediction has no row for a frame.
    """
    if values is None:
        return None
    out = np.full((len(frames),) + values.shape[1:], np.nan)
    order = np.argsort(pred_frames, kind="stable")
    sorted_frames = pred_frames[order]
    pos = np.searchsorted(sorted_frames, frames)
    pos_c = np.minimum(pos, max(len(sorted_frames) - 1, 0))
    hit = (pos < len(sorted_frames)) & (sorted_frames[pos_c] == frames) if len(sorted_frames) \
        else np.zeros(len(frames), bool)
    out[hit] = values[order[pos_c[hit]]]
    return out


def nearer_sides(pred: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Whether exchanging left and right (``SIDE_SWAP``) brings ``pred (..., J, D)`` nearer
    ``ref`` (same shape): the mean distance over the joints finite in both, per leading index.
    Returns a bool array of the leading shape (False where nothing compares)."""
    def mean_distance(p):
        d = np.linalg.norm(p - ref, axis=-1)
        ok = np.isfinite(d)
        return np.where(ok, d, 0.0).sum(-1) / np.maximum(ok.sum(-1), 1), ok.any(-1)
    as_is, ok = mean_distance(pred)
    swapped, _ = mean_distance(pred[..., list(SIDE_SWAP), :])
    return ok & (swapped < as_is)


def joint_errors(gt: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """Euclidean distance per joint: ``gt, pred (F, J, D)`` -> ``(F, J)``, NaN where either is."""
    return np.sqrt(((pred - gt) ** 2).sum(-1))


def umeyama_align(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Per-frame similarity alignment of ``src (F, J, 3)`` onto ``dst (F, J, 3)``.

    Finds ``c, R, t`` minimising ``sum_j |dst_j - (c R src_j + t)|^2`` with ``R`` a proper
    rotation (det +1: a reflection is replaced by the best rotation, Umeyama 1991 eq. 39-43).
    Returns the aligned ``src``, ``(F, J, 3)``. Frames must be finite.
    """
    mu_s = src.mean(1, keepdims=True)                              # (F, 1, 3)
    mu_d = dst.mean(1, keepdims=True)
    xs, xd = src - mu_s, dst - mu_d                                # (F, J, 3)
    var_s = (xs ** 2).sum((1, 2)) / src.shape[1]                   # (F,)
    cov = np.einsum("fji,fjk->fik", xd, xs) / src.shape[1]         # (F, 3, 3) dst x src^T
    u, d, vt = np.linalg.svd(cov)
    sign = np.sign(np.linalg.det(u) * np.linalg.det(vt))
    sign[sign == 0] = 1.0
    e = np.ones_like(d)
    e[:, -1] = sign
    rot = np.einsum("fij,fj,fjk->fik", u, e, vt)                   # (F, 3, 3)
    scale = (d * e).sum(-1) / np.where(var_s > 0, var_s, 1.0)      # (F,)
    aligned = scale[:, None, None] * np.einsum("fik,fjk->fji", rot, xs)
    return aligned + mu_d


def second_difference(x: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """``x[t+1] - 2 x[t] + x[t-1]`` for ``x (F, J, D)``; ``(F-2, J, D)``, NaN unless the three
    frame numbers are consecutive."""
    if len(x) < 3:
        return np.empty((0,) + x.shape[1:])
    acc = x[2:] - 2 * x[1:-1] + x[:-2]
    consecutive = (frames[2:] - frames[1:-1] == 1) & (frames[1:-1] - frames[:-2] == 1)
    acc[~consecutive] = np.nan
    return acc


def _stats(x: np.ndarray, axis=None) -> dict[str, np.ndarray]:
    """NaN-ignoring mean / median / p95 along ``axis``, NaN for an empty slice."""
    valid = np.isfinite(x)
    n = valid.sum(axis)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(valid, x, 0.0).sum(axis) / n
    filled = np.where(valid, x, np.nan)
    with warnings.catch_warnings():  # an all-NaN slice gives NaN, which is what we want
        warnings.simplefilter("ignore", RuntimeWarning)
        median = np.nanmedian(filled, axis)
        p95 = np.nanpercentile(filled, 95, axis)
    return {"mean": mean, "median": median, "p95": p95}


def _nanmean(x: np.ndarray, axis=None) -> np.ndarray:
    valid = np.isfinite(x)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(valid, x, 0.0).sum(axis) / valid.sum(axis)


# ----------------------------------------------------------------------------- the result

@dataclass
class JointScores:
    """One joint's scores (same meanings as :class:`Evaluation`'s)."""
    err2d_mean_px: float
    err2d_median_px: float
    err2d_p95_px: float
    pck: float
    missing: float
    accel2d_px: float
    mpjpe_mm: float | None = None
    pa_mpjpe_mm: float | None = None
    accel3d_mm: float | None = None


@dataclass
class Evaluation:
    """Scores of one prediction against ground truth.

    Fields (scalars; 3D ones are None without predicted ``joints3d``):
        frames: ground-truth frames evaluated; first_frame, last_frame their range.
        err2d_mean_px, err2d_median_px, err2d_p95_px: 2D error over predicted joints.
        pck: share of (frame, joint) pairs within ``pck_px`` (missing ones fail).
        lost: share of frames whose mean 2D error exceeds ``lost_px`` or with a missing joint.
        missing: share of (frame, joint) pairs with no finite prediction.
        accel2d_px: mean 2D acceleration error, px/frame^2.
        mpjpe_mm, pa_mpjpe_mm, accel3d_mm: 3D scores in millimetres (per frame^2 for accel).
        per_joint: joint name -> :class:`JointScores`.
        err2d: ``(F, J)`` pixel error per frame and joint (NaN where missing); frame_numbers
            ``(F,)``. These two are left out of :meth:`to_dict`.
    """
    frames: int
    first_frame: int
    last_frame: int
    pck_px: float
    lost_px: float
    err2d_mean_px: float
    err2d_median_px: float
    err2d_p95_px: float
    pck: float
    lost: float
    missing: float
    accel2d_px: float
    mpjpe_mm: float | None
    pa_mpjpe_mm: float | None
    accel3d_mm: float | None
    per_joint: dict[str, JointScores]
    err2d: np.ndarray = field(repr=False)
    frame_numbers: np.ndarray = field(repr=False)

    def to_dict(self) -> dict:
        """JSON-ready: plain floats, NaN as None, without the per-frame arrays."""
        d = asdict(self)
        d.pop("err2d")
        d.pop("frame_numbers")
        return _json_clean(d)

    def summary(self) -> str:
        """A few lines for a terminal."""
        def f(x, unit=""):
            return "-" if x is None or not math.isfinite(x) else f"{x:.1f}{unit}"
        lines = [
            f"frames {self.frames} ({self.first_frame}..{self.last_frame})",
            f"2D error px: mean {f(self.err2d_mean_px)}  median {f(self.err2d_median_px)}  "
            f"p95 {f(self.err2d_p95_px)}   PCK@{self.pck_px:g} {self.pck:.3f}   "
            f"lost(>{self.lost_px:g}px) {100 * self.lost:.1f}%   missing {100 * self.missing:.1f}%",
            f"accel error: 2D {f(self.accel2d_px, ' px/f^2')}",
        ]
        if self.mpjpe_mm is not None:
            lines[-1] += f"  3D {f(self.accel3d_mm, ' mm/f^2')}"
            lines.append(f"MPJPE {f(self.mpjpe_mm, ' mm')}   PA-MPJPE {f(self.pa_mpjpe_mm, ' mm')}")
        width = max(len(j) for j in JOINTS)
        lines.append(f"{'joint':<{width}}  mean  med   p95   PCK" +
                     ("   MPJPE PA-MPJPE" if self.mpjpe_mm is not None else ""))
        for name, s in self.per_joint.items():
            row = (f"{name:<{width}} {f(s.err2d_mean_px):>5} {f(s.err2d_median_px):>5} "
                   f"{f(s.err2d_p95_px):>5} {s.pck:5.2f}")
            if s.mpjpe_mm is not None:
                row += f" {f(s.mpjpe_mm):>7} {f(s.pa_mpjpe_mm):>8}"
            lines.append(row)
        return "\n".join(lines)


def _json_clean(x):
    if isinstance(x, dict):
        return {k: _json_clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_clean(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


# ----------------------------------------------------------------------------- evaluation

def evaluate(gt: Results, pred: Results, *, start: int | None = None, end: int | None = None,
             pck_px: float = PCK_PX, lost_px: float = LOST_PX,
             free_sides: bool = False) -> Evaluation:
    """Score ``pred`` against ``gt`` on the ground-truth frames ``start <= frame < end``.

    Args:
        gt: ground truth (``joints3d`` needed for the 3D scores).
        pred: the tracker's results; 3D scores only when its ``joints3d`` has any value.
        start, end: frame range (None: all ground-truth frames).
        pck_px: PCK threshold in pixels; lost_px: a frame's mean error above which it is lost.
        free_sides: score each frame with the sides nearer the truth (the module docstring).
    """
    keep = np.ones(len(gt.frames), bool)
    if start is not None:
        keep &= gt.frames >= start
    if end is not None:
        keep &= gt.frames < end
    frames = gt.frames[keep]
    if len(frames) == 0:
        raise UserError(f"no ground-truth frames in the range {start}..{end}")
    gt2 = gt.joints2d[keep]                                               # (F, J, 2)
    pr2 = align_to_frames(frames, pred.frames, pred.joints2d)
    pr3 = align_to_frames(frames, pred.frames, pred.joints3d)
    if free_sides:
        swap = nearer_sides(pr2, gt2)
        pr2 = np.where(swap[:, None, None], pr2[:, list(SIDE_SWAP)], pr2)
        if pr3 is not None:
            pr3 = np.where(swap[:, None, None], pr3[:, list(SIDE_SWAP)], pr3)
    err = joint_errors(gt2, pr2)                                          # (F, J)
    gt_ok = np.isfinite(gt2).all(-1)                                      # (F, J)
    missing = gt_ok & ~np.isfinite(err)
    err = np.where(gt_ok, err, np.nan)

    def share(mask, axis=None):
        with np.errstate(invalid="ignore", divide="ignore"):
            return mask.sum(axis) / gt_ok.sum(axis)

    hit = gt_ok & (np.nan_to_num(err, nan=np.inf) <= pck_px)
    frame_err = np.where(missing, np.inf, np.where(gt_ok, err, 0.0)).sum(1) / \
        np.maximum(gt_ok.sum(1), 1)                                       # (F,)
    lost = (frame_err > lost_px) | missing.any(1)

    acc2 = joint_errors(second_difference(gt2, frames), second_difference(pr2, frames))
    s_all, s_joint = _stats(err), _stats(err, 0)
    acc2_joint = _nanmean(acc2, 0)
    pck_joint, missing_joint = share(hit, 0), share(missing, 0)

    mpjpe = pa = acc3 = None
    mpjpe_j = pa_j = acc3_j = [None] * len(JOINTS)
    has3d = (pr3 is not None and gt.joints3d is not None and np.isfinite(pr3).any()
             and np.isfinite(gt.joints3d).any())  # a 2D tracker writes joints3d all empty
    if has3d:
        gt3 = gt.joints3d[keep] * M_TO_MM
        pr3 = pr3 * M_TO_MM
        gt_rel = gt3 - gt3[:, :1]
        pr_rel = pr3 - pr3[:, :1]
        e3 = joint_errors(gt_rel, pr_rel)                                 # (F, J)
        full = np.isfinite(pr3).all((1, 2)) & np.isfinite(gt3).all((1, 2))
        e_pa = np.full(e3.shape, np.nan)
        if full.any():
            e_pa[full] = joint_errors(gt3[full], umeyama_align(pr3[full], gt3[full]))
        a3 = joint_errors(second_difference(gt_rel, frames), second_difference(pr_rel, frames))
        mpjpe, pa, acc3 = _nanmean(e3), _nanmean(e_pa), _nanmean(a3)
        mpjpe_j, pa_j, acc3_j = _nanmean(e3, 0), _nanmean(e_pa, 0), _nanmean(a3, 0)

    per_joint = {
        name: JointScores(
            err2d_mean_px=float(s_joint["mean"][j]), err2d_median_px=float(s_joint["median"][j]),
            err2d_p95_px=float(s_joint["p95"][j]), pck=float(pck_joint[j]),
            missing=float(missing_joint[j]), accel2d_px=float(acc2_joint[j]),
            mpjpe_mm=None if mpjpe_j[j] is None else float(mpjpe_j[j]),
            pa_mpjpe_mm=None if pa_j[j] is None else float(pa_j[j]),
            accel3d_mm=None if acc3_j[j] is None else float(acc3_j[j]))
        for j, name in enumerate(JOINTS)}
    return Evaluation(
        frames=int(len(frames)), first_frame=int(frames.min()), last_frame=int(frames.max()),
        pck_px=float(pck_px), lost_px=float(lost_px),
        err2d_mean_px=float(s_all["mean"]), err2d_median_px=float(s_all["median"]),
        err2d_p95_px=float(s_all["p95"]), pck=float(share(hit)), lost=float(lost.mean()),
        missing=float(share(missing)), accel2d_px=float(_nanmean(acc2)),
        mpjpe_mm=None if mpjpe is None else float(mpjpe),
        pa_mpjpe_mm=None if pa is None else float(pa),
        accel3d_mm=None if acc3 is None else float(acc3),
        per_joint=per_joint, err2d=err, frame_numbers=frames)


# ----------------------------------------------------------------------------- files and plots

def read_ground_truth(path: str | os.PathLike) -> tuple[Results, dict]:
    """Read the ground truth of a sequence: ``path`` is a SEQ folder (CONTRACTS.md) or its
    ``gt/`` folder. Returns the results and ``gt/meta.json`` (empty when absent)."""
    path = Path(path)
    if not path.is_dir():
        raise UserError(f"ground truth folder not found: {path}")
    gt_dir = path / "gt" if (path / "gt" / "joints2d.csv").exists() else path
    if not (gt_dir / "joints2d.csv").exists():
        raise UserError(f"{path} holds no ground truth (expected {path}/gt/joints2d.csv "
                        f"or {path}/joints2d.csv)")
    meta_path = gt_dir / "meta.json"
    meta = {}
    if meta_path.exists():
        try:
            meta = json.loads(meta_path.read_text())
        except json.JSONDecodeError as e:
            raise UserError(f"{meta_path} is not valid JSON: {e}") from None
    return read_results(gt_dir), meta


def read_prediction(path: str | os.PathLike) -> Results:
    """Read a tracker's results folder, with a message that names it when it is not one."""
    path = Path(path)
    if not path.is_dir():
        raise UserError(f"results folder not found: {path}")
    if not (path / "joints2d.csv").exists():
        raise UserError(f"{path} is not a results folder (it has no joints2d.csv)")
    return read_results(path)


# Panels of the error plot: limbs grouped as the paper's figure 11 plots them, by joint.
PLOT_GROUPS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("torso and head", ("pelvis", "spine", "neck", "head")),
    ("right arm", ("r_shoulder", "r_elbow", "r_wrist")),
    ("left arm", ("l_shoulder", "l_elbow", "l_wrist")),
    ("right leg", ("r_hip", "r_knee", "r_ankle")),
    ("left leg", ("l_hip", "l_knee", "l_ankle")),
)


def plot_errors(evals: dict[str, Evaluation], path: str | os.PathLike, title: str = "") -> None:
    """Plot the 2D error (px) against the frame number, one small panel per joint (a row
    per limb), one line per evaluation in ``evals`` (label -> :class:`Evaluation`);
    missing predictions are marked at the top of the panel. Writes a PNG."""
    import matplotlib
    from matplotlib.figure import Figure  # no pyplot: no global backend or figure state

    fig = Figure(figsize=(12, 10), layout="constrained")
    axes = fig.subplots(len(PLOT_GROUPS), 4, sharex=True)
    first = next(iter(evals.values()))
    top = max(40.0, max(float(np.nanpercentile(e.err2d, 99)) if np.isfinite(e.err2d).any()
                        else 0.0 for e in evals.values()) * 1.1)
    colours = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]
    panels = []
    for row, (group, names) in enumerate(PLOT_GROUPS):
        for col in range(4):
            if col < len(names):
                panels.append((axes[row, col], names[col]))
            else:
                axes[row, col].set_visible(False)
        axes[row, 0].set_ylabel(f"{group}\nerror (px)", fontsize=8)
    for ax, name in panels:
        j = JOINTS.index(name)
        for c, (label, ev) in enumerate(evals.items()):
            e = ev.err2d[:, j]
            ax.plot(ev.frame_numbers, e, lw=0.9, color=colours[c % len(colours)], label=label)
            gone = ~np.isfinite(e)
            if gone.any():
                ax.plot(ev.frame_numbers[gone], np.full(gone.sum(), top * 0.97), "|",
                        color=colours[c % len(colours)], ms=4)
        ax.axhline(first.lost_px, color="0.5", lw=0.7, ls="--")
        ax.set_ylim(0, top)
        ax.set_title(name, fontsize=9)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for ax, _ in panels[-3:] + [panels[3]]:
        ax.set_xlabel("frame", fontsize=8)
        ax.tick_params(labelbottom=True)
    if len(evals) > 1:
        axes[0, 0].legend(fontsize=7, loc="upper left")
    fig.suptitle(title or "2D joint error per frame (dashed: the lost threshold)", fontsize=11)
    fig.savefig(path, dpi=90)
