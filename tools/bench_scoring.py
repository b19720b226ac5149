"""Candidates scored per second: the batched path against a per-candidate OpenCV loop.

One segment (about 512 template pixels), one 640x480 frame, N candidate poses. The batched
path is everything a candidate costs in the tracker's hot loop (:func:`score_poses`: deform,
project, gather, histogram, Bhattacharyya, agreement, coverage); the per-frame work (bin map,
frame maps) is done once and not counted. The loop is written the way a user would with
OpenCV: project with numpy, ``cv2.remap``, ``cv2.calcHist``, ``cv2.compareHist``.

    python tools/bench_scoring.py [--threads T] [--intra-op] [--p-eval P_EVAL ...] [--repeats R]

By default the batched path runs its tiles on a pool of T Python threads with
``torch.set_num_threads(1)`` (steady on a shared machine); ``--intra-op`` uses torch's own
T intra-op threads instead.

The last line reads ``N=4096 P=512: <batched> candidates/s batched, <loop> loop, ratio <r>``.
Figures measured on a shared machine are noisy; take the best of several repeats.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from torchtrack.cardboard import (build_cardboard, prepare_frame, random_subset,  # noqa: E402
                                  score_poses)
from torchtrack.histogram import quantize_colors  # noqa: E402
from torchtrack.skeleton import JOINT_INDEX, S, euler_to_matrix  # noqa: E402

H, W = 480, 640
F_PX = 600.0
C_PX = ((W - 1) / 2, (H - 1) / 2)
SCALE = 0.005                      # metres per pixel: the subject at z = 3 m
JOINTS = {"pelvis": (320, 260), "spine": (320, 180), "neck": (320, 130), "head": (320, 70),
          "r_shoulder": (280, 130), "r_elbow": (280, 200), "r_wrist": (280, 260),
          "l_shoulder": (360, 130), "l_elbow": (360, 200), "l_wrist": (360, 260),
          "r_hip": (300, 260), "r_knee": (300, 360), "r_ankle": (300, 450),
          "l_hip": (340, 260), "l_knee": (340, 360), "l_ankle": (340, 450)}


def make_scene(seed: int = 0):
    rng = np.random.default_rng(seed)
    coarse = rng.integers(0, 256, (H // 16, W // 16, 3), dtype=np.uint8)
    frame = cv2.resize(coarse, (W, H), interpolation=cv2.INTER_LINEAR)
    frame = np.clip(frame + rng.integers(-15, 16, frame.shape), 0, 255).astype(np.uint8)
    joints = torch.tensor([JOINTS[n] for n in JOINT_INDEX], dtype=torch.float32)
    widths = torch.full((S,), 40.0)
    card = build_cardboard(torch.from_numpy(frame), joints, widths, SCALE, n_pixels=512)
    return frame, joints, card


def make_candidates(n: int, origin_uv: torch.Tensor, generator: torch.Generator):
    angles = (torch.rand(n, 3, generator=generator) - 0.5) * 0.8
    rot = euler_to_matrix(angles).contiguous()
    z = SCALE * F_PX
    origin = torch.tensor([SCALE * (origin_uv[0] - C_PX[0]), SCALE * (origin_uv[1] - C_PX[1]), z])
    origin = origin + (torch.rand(n, 3, generator=generator) - 0.5) * torch.tensor([0.1, 0.1, 0.2])
    return rot, origin


def time_best(fn, repeats: int, clock=time.perf_counter, sync=lambda: None) -> float:
    fn()
    sync()
    best = float("inf")
    for _ in range(repeats):
        t0 = clock()
        fn()
        sync()
        best = min(best, clock() - t0)
    return best


def opencv_loop(frame, local, ref_hist_cv, rot, origin):
    """Per candidate: numpy projection, cv2.remap, cv2.calcHist, cv2.compareHist."""
    out = np.empty(len(rot))
    for n in range(len(rot)):
        cam = local @ rot[n].T + origin[n]
        map_x = (F_PX * cam[:, 0] / cam[:, 2] + C_PX[0]).astype(np.float32)[None]
        map_y = (F_PX * cam[:, 1] / cam[:, 2] + C_PX[1]).astype(np.float32)[None]
        patch = cv2.remap(frame, map_x, map_y, cv2.INTER_LINEAR)
        hist = cv2.calcHist([patch], [0, 1, 2], None, [8, 8, 4], [0, 256, 0, 256, 0, 256])
        cv2.normalize(hist, hist, 1.0, 0.0, cv2.NORM_L1)
        out[n] = cv2.compareHist(hist, ref_hist_cv, cv2.HISTCMP_BHATTACHARYYA)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--intra-op", action="store_true",
                    help="torch intra-op threads instead of a pool of tile workers")
    ap.add_argument("--p-eval", type=int, nargs="*", default=[256, 128],
                    help="also time N=4096 on fixed random subsets of this many pixels")
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--loop-n", type=int, default=512, help="candidates timed in the loop")
    ap.add_argument("--device", default="cpu", help="device of the batched path (cpu, cuda)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads if args.intra_op else 1)
    pool = None if args.intra_op or args.threads < 2 else ThreadPoolExecutor(args.threads)
    frame, joints, card = make_scene()
    seg = JOINT_INDEX["spine"] - 1
    tpl = card.segment(seg)
    p_total = int((tpl.weight > 0).sum())
    device = torch.device(args.device)
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    maps = prepare_frame(quantize_colors(torch.from_numpy(frame).to(device)))
    tpl_dev = card.segment(seg)
    tpl_dev = type(tpl_dev)(*(t.to(device) for t in vars(tpl_dev).values()))
    gen = torch.Generator().manual_seed(1)

    local_np = card.local[seg][card.weight[seg] > 0].double().numpy()
    patch0 = frame[card.uv_px[seg, :p_total, 1].long().numpy(), card.uv_px[seg, :p_total, 0]
                   .long().numpy()][None]
    ref_cv = cv2.calcHist([patch0], [0, 1, 2], None, [8, 8, 4], [0, 256, 0, 256, 0, 256])
    cv2.normalize(ref_cv, ref_cv, 1.0, 0.0, cv2.NORM_L1)
    rot_l, org_l = make_candidates(args.loop_n, joints[0], gen)
    t_loop = time_best(lambda: opencv_loop(frame, local_np, ref_cv, rot_l.double().numpy(),
                                           org_l.double().numpy()), max(3, args.repeats // 3))
    loop_rate = args.loop_n / t_loop

    workers = f"{args.threads} tile workers x 1 thread" if pool else f"{args.threads} threads"
    print(f"torch {torch.__version__}, {args.device}, {workers}, "
          f"frame {W}x{H}, "
          f"segment spine, P={p_total} template pixels; OpenCV loop {loop_rate:,.0f} "
          f"candidates/s (best of {max(3, args.repeats // 3)} x {args.loop_n})")
    print("  (wall: best wall-clock time; cpu: best process CPU time, the figure least "
          "disturbed by other jobs on a shared machine)")

    def measure(n, template):
        rot, org = make_candidates(n, joints[0], gen)
        rot, org = rot.to(device), org.to(device)
        with torch.inference_mode():
            fn = lambda: score_poses(maps, template, rot, org, F_PX, C_PX,  # noqa: E731
                                     executor=pool)
            wall = time_best(fn, args.repeats, sync=sync)
            cpu = time_best(fn, args.repeats, time.process_time, sync)
        print(f"N={n:5d} P_eval={template.num_pixels:4d}: {wall * 1e3:7.2f} ms wall, "
              f"{n / wall:11,.0f} candidates/s ({n / wall / loop_rate:5.1f}x the loop); "
              f"cpu {cpu * 1e3:7.2f} ms")
        return n / wall

    for p_eval in args.p_eval:
        measure(4096, random_subset(tpl_dev, p_eval, torch.Generator(device).manual_seed(0)))
    for n in (256, 1024, 4096):
        last = measure(n, tpl_dev)
    print(f"N=4096 P={p_total}: {last:.0f} candidates/s batched, {loop_rate:.0f} loop, "
          f"ratio {last / loop_rate:.1f}")


if __name__ == "__main__":
    main()
