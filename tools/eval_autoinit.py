"""Per-joint pixel error of the auto-initialiser (torchtrack.autoinit) against annotations.

    python tools/eval_autoinit.py [--photos DIR] [--suite DIR ...]

* Photos (default ``../shared/data/photos``): COCO-17 and MPII-16 keypoints. Only joints the
  conventions share are compared: shoulders, elbows, wrists, hips, knees, ankles; MPII also
  pelvis (ours: hip midpoint), thorax (ours: ``neck``, the neck base) and head top (``head``).
  Unlabelled keypoints are skipped. A COCO photo may show several people: the detection is
  matched to the annotated person it is nearest to (median error over shared joints).
* A suite (``tools/make_suite.py``: ``SEQ/video.mp4`` + ``SEQ/INIT.json``): all 16 joints of
  each sequence's first annotated frame.

Prints one table per source: per joint the count, median, mean and max error in pixels, and
the median as a percentage of the person's height in the image (annotated keypoints' extent).
Exit status 2 with a one-line message on a user error (e.g. MediaPipe not installed).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from torchtrack.errors import UserError  # noqa: E402
from torchtrack.skeleton import JOINT_INDEX, JOINTS  # noqa: E402

COCO_NAMES = {"right_shoulder": "r_shoulder", "right_elbow": "r_elbow", "right_wrist": "r_wrist",
              "left_shoulder": "l_shoulder", "left_elbow": "l_elbow", "left_wrist": "l_wrist",
              "right_hip": "r_hip", "right_knee": "r_knee", "right_ankle": "r_ankle",
              "left_hip": "l_hip", "left_knee": "l_knee", "left_ankle": "l_ankle"}
# MPII-16 order -> our joint (None: no counterpart; upper neck lies between our neck and head).
MPII_JOINTS = ("r_ankle", "r_knee", "r_hip", "l_hip", "l_knee", "l_ankle", "pelvis", "neck",
               None, "head", "r_wrist", "r_elbow", "r_shoulder", "l_shoulder", "l_elbow",
               "l_wrist")


class SwappedJoints(np.ndarray):
    """(16, 2) detected joints that remember whether their sides were swapped."""

    def __new__(cls, joints: np.ndarray, swapped: bool):
        obj = np.asarray(joints).view(cls)
        obj.swapped = swapped
        return obj

    def __array_finalize__(self, obj):
        self.swapped = getattr(obj, "swapped", False)


def _tag(name: str, pred) -> str:
    return name + (" [left/right swapped to face the camera]"
                   if getattr(pred, "swapped", False) else "")


def _person_height(points: np.ndarray) -> float:
    return float(np.ptp(points[:, 1])) if len(points) > 1 else float("nan")


def _errors(pred: np.ndarray, gt: dict[str, np.ndarray]) -> dict[str, float]:
    return {n: float(np.linalg.norm(pred[JOINT_INDEX[n]] - p)) for n, p in gt.items()}


def eval_coco(folder: Path, detect) -> list[tuple[str, dict[str, float], float]]:
    data = json.loads((folder / "test_coco.json").read_text())
    names = data["categories"][0]["keypoints"]
    rows = []
    for image in data["images"]:
        people = []
        for ann in data["annotations"]:
            if ann["image_id"] != image["id"] or ann.get("num_keypoints", 0) == 0:
                continue
            kp = np.asarray(ann["keypoints"], dtype=np.float64).reshape(-1, 3)
            gt = {COCO_NAMES[nm]: kp[i, :2] for i, nm in enumerate(names)
                  if nm in COCO_NAMES and kp[i, 2] > 0}
            if gt:
                people.append((gt, _person_height(kp[kp[:, 2] > 0, :2])))
        pred = detect(folder / image["file_name"])
        if pred is None or not people:
            rows.append((image["file_name"], {}, float("nan")))
            continue
        gt, height = min(people, key=lambda p: np.median(list(_errors(pred, p[0]).values())))
        rows.append((_tag(image["file_name"], pred), _errors(pred, gt), height))
    return rows


def eval_mpii(folder: Path, detect) -> list[tuple[str, dict[str, float], float]]:
    rows = []
    for ann in json.loads((folder / "test_mpii.json").read_text()):
        joints = np.asarray(ann["joints"], dtype=np.float64)
        vis = np.asarray(ann["joints_vis"])
        gt = {n: joints[i] for i, n in enumerate(MPII_JOINTS) if n is not None and vis[i] > 0}
        pred = detect(folder / ann["image"])
        if pred is None:
            rows.append((ann["image"], {}, float("nan")))
            continue
        rows.append((_tag(ann["image"], pred), _errors(pred, gt),
                     _person_height(joints[vis > 0])))
    return rows


def eval_suite(suite: Path, detect_frame) -> list[tuple[str, dict[str, float], float]]:
    from torchtrack.video import VideoReader

    rows = []
    for seq in sorted(p for p in suite.iterdir() if (p / "INIT.json").is_file()):
        init = json.loads((seq / "INIT.json").read_text())
        video = seq / "video.mp4" if (seq / "video.mp4").exists() else seq / "video"
        frame = VideoReader(video).read(int(init.get("frame", 0)))
        gt = {n: np.asarray(init["joints"][n], dtype=np.float64) for n in JOINTS}
        pred = detect_frame(frame)
        height = _person_height(np.stack(list(gt.values())))
        rows.append((_tag(seq.name, pred), _errors(pred, gt) if pred is not None else {}, height))
    return rows


def print_table(title: str, rows: list[tuple[str, dict[str, float], float]]) -> None:
    found = [r for r in rows if r[1]]
    print(f"\n{title}: {len(found)} of {len(rows)} images with a detection")
    for name, errs, height in rows:
        if not errs:
            print(f"  {name}: no person detected")
        else:
            print(f"  {name}: median {np.median(list(errs.values())):.1f} px "
                  f"(person {height:.0f} px tall)")
    print(f"  {'joint':<11} {'n':>3} {'median':>8} {'mean':>8} {'max':>8} {'median/height':>14}")
    every = []
    for joint in JOINTS:
        errs = [r[1][joint] for r in found if joint in r[1]]
        rel = [r[1][joint] / r[2] for r in found if joint in r[1] and r[2] > 0]
        if not errs:
            continue
        every += errs
        print(f"  {joint:<11} {len(errs):>3} {np.median(errs):>8.1f} {np.mean(errs):>8.1f} "
              f"{np.max(errs):>8.1f} {100 * np.median(rel):>13.1f}%")
    if every:
        print(f"  {'all':<11} {len(every):>3} {np.median(every):>8.1f} {np.mean(every):>8.1f} "
              f"{np.max(every):>8.1f}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--photos", type=Path, default=ROOT.parent / "shared" / "data" / "photos")
    parser.add_argument("--suite", type=Path, action="append", default=[],
                        help="a suite folder (SEQ/video.mp4 + SEQ/INIT.json); repeatable")
    args = parser.parse_args(argv)
    try:
        import cv2

        from torchtrack import autoinit

        if not autoinit.available():
            raise UserError(autoinit.INSTALL_HINT)

        def detect_frame(frame):
            try:  # what detect_init returns, before its rest-pose check and clipping
                joints, _, swapped = autoinit.detect_joints(frame)
            except UserError:
                return None
            return SwappedJoints(joints, swapped)

        def detect(path: Path):
            frame = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if frame is None:
                raise UserError(f"cannot read the image {path}")
            return detect_frame(frame)

        if (args.photos / "coco").is_dir():
            print_table("COCO photos", eval_coco(args.photos / "coco", detect))
        if (args.photos / "mpii").is_dir():
            print_table("MPII photos", eval_mpii(args.photos / "mpii", detect))
        for suite in args.suite:
            if not suite.is_dir():
                raise UserError(f"suite folder not found: {suite}")
            print_table(f"suite {suite}", eval_suite(suite, detect_frame))
    except UserError as exc:
        print(f"eval_autoinit: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
