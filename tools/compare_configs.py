#!/usr/bin/env python
"""Compare tracker settings over several seeds, so that a change is judged above the noise.

    python tools/compare_configs.py SUITE --configs base.yaml new.yaml [--seeds 0 1 2]
        [--only wave_plain,kick] [--end 90] [--jobs 2] [--out DIR]

Runs ``tools/track.py`` for every (setting, seed, sequence), scores each run against the
ground truth, and prints per sequence the mean 2D error over seeds with its spread, then
the mean over sequences and, for every setting after the first, the paired difference to
the first (negative: better) with the number of sequences where it is better, then per
sequence and over all the paired difference's standard error over seeds and the number of
runs (sequence and seed) where it is better. A config ``-`` stands for the defaults. Runs
already in ``--out`` are reused (delete them to rerun).

Why: one run's mean error varies by one to several pixels with the seed alone on these
clips, as much as most changes to the tracker are worth. A difference within about two
standard errors is noise: on the suite's walk, 24 seeds of one change went -0.39 px over
seeds 0-11 and +0.01 over seeds 12-23. And the defaults were chosen by what won on seeds 0-2:
there they score better than on other seeds (8.70 px against 8.96 on seeds 3-5 and 9.19 on
6-8, six clips, 200 frames; clutter 12.7 against 13.8, docs/RESULTS.md, twenty-eighth
session), so that a change judged on seeds 0-2 alone looks worse than it is: measure it on
fresh seeds too.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from torchtrack.errors import UserError  # noqa: E402
from torchtrack.metrics import evaluate, read_ground_truth, read_prediction  # noqa: E402


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="compare_configs.py", description=__doc__.splitlines()[0])
    p.add_argument("suite", help="suite folder (SEQ folders with video.mp4, INIT.json, gt/)")
    p.add_argument("--configs", nargs="+", required=True,
                   help="YAML settings files to compare ('-' = the defaults); the first is the "
                        "reference")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--only", help="comma-separated sequence names (default: all)")
    p.add_argument("--end", type=int, help="track frames before this one only")
    p.add_argument("--jobs", type=int, default=2, help="runs at once (one thread each)")
    p.add_argument("--out", default="runs/compare", help="where the runs go")
    return p.parse_args(argv)


def sequences(suite: Path, only: str | None) -> list[str]:
    names = sorted(p.name for p in suite.iterdir() if (p / "INIT.json").exists())
    if only:
        wanted = [n.strip() for n in only.split(",") if n.strip()]
        missing = [n for n in wanted if n not in names]
        if missing:
            raise UserError(f"no sequence {missing[0]!r} in {suite} (it has {', '.join(names)})")
        names = wanted
    if not names:
        raise UserError(f"{suite} holds no sequence folders (SEQ/INIT.json)")
    return names


def run_one(suite: Path, seq: str, config: str, seed: int, end: int | None, out: Path) -> float:
    """Track one sequence (unless done already) and return its mean 2D error in pixels."""
    if not (out / "joints2d.csv").exists() or json.loads(
            (out / "track.json").read_text()).get("status") != "complete":
        cmd = [sys.executable, str(ROOT / "tools" / "track.py"), str(suite / seq / "video.mp4"),
               "--init", str(suite / seq / "INIT.json"), "--out", str(out), "--seed", str(seed),
               "--no-visuals", "--quiet", "--threads", "1"]
        if config != "-":
            cmd += ["--config", config]
        if end is not None:
            cmd += ["--end", str(end)]
        env = dict(os.environ, OMP_NUM_THREADS="1")
        done = subprocess.run(cmd, env=env, capture_output=True, text=True)
        if done.returncode != 0:
            raise UserError(f"track.py failed on {seq} ({config}, seed {seed}): "
                            f"{done.stderr.strip().splitlines()[-1] if done.stderr else ''}")
    gt, _ = read_ground_truth(suite / seq)
    return evaluate(gt, read_prediction(out), start=1, end=end).err2d_mean_px


def paired(ref: np.ndarray, new: np.ndarray) -> tuple[float, float, int, int]:
    """The paired difference of two ``(sequences, seeds)`` tables of mean errors: ``(mean,
    standard error, runs where new is lower, runs)``. The standard error is that of the mean
    over seeds of each seed's difference averaged over the sequences (seeds are the independent
    draws; nan with one seed)."""
    diff = np.asarray(new, float) - np.asarray(ref, float)
    per_seed = diff.mean(0)
    se = (float(per_seed.std(ddof=1) / np.sqrt(per_seed.size)) if per_seed.size > 1
          else float("nan"))
    return float(diff.mean()), se, int((diff < 0).sum()), int(diff.size)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        suite = Path(args.suite)
        if not suite.is_dir():
            raise UserError(f"suite folder not found: {suite}")
        for c in args.configs:
            if c != "-" and not Path(c).exists():
                raise UserError(f"config file not found: {c}")
        names = sequences(suite, args.only)
        out = Path(args.out)
        jobs = [(c, s, n) for c in args.configs for s in args.seeds for n in names]

        def work(job):
            c, s, n = job
            tag = "defaults" if c == "-" else Path(c).stem
            return job, run_one(suite, n, c, s, args.end, out / tag / f"seed{s}" / n)

        with ThreadPoolExecutor(max(1, args.jobs)) as pool:
            errors = dict(pool.map(work, jobs))
    except UserError as e:
        print(f"compare_configs.py: error: {e}", file=sys.stderr)
        return 2
    table = {c: np.array([[errors[(c, s, n)] for s in args.seeds] for n in names])
             for c in args.configs}                                     # (sequences, seeds)
    width = max(len(n) for n in names + ["mean"])
    head = "".join(f"  {('defaults' if c == '-' else Path(c).stem)[:18]:>18}" for c in args.configs)
    print(f"mean 2D error px over seeds {args.seeds} (mean +- std)")
    print(f"{'sequence':<{width}}{head}")
    for i, n in enumerate(names):
        cells = "".join(f"  {table[c][i].mean():>9.2f} +- {table[c][i].std():>4.1f}"
                        for c in args.configs)
        print(f"{n:<{width}}{cells}")
    print(f"{'mean':<{width}}" + "".join(f"  {table[c].mean():>9.2f}         "
                                          for c in args.configs))
    ref = table[args.configs[0]].mean(1)
    for c in args.configs[1:]:
        diff = table[c].mean(1) - ref
        print(f"{Path(c).stem}: {diff.mean():+.2f} px against {args.configs[0]} on average, "
              f"better on {int((diff < 0).sum())} of {len(names)} sequences")
    if len(args.seeds) > 1:
        print("paired difference to the first, mean +- standard error over seeds "
              "(runs better / runs)")
        for c in args.configs[1:]:
            cells = []
            for i, n in enumerate(names + ["all"]):
                rows = slice(None) if n == "all" else slice(i, i + 1)
                m, se, better, runs = paired(table[args.configs[0]][rows], table[c][rows])
                cells.append(f"{n} {m:+.2f} +- {se:.2f} ({better}/{runs})")
            print(f"  {Path(c).stem}: " + ", ".join(cells))
    return 0


if __name__ == "__main__":
    sys.exit(main())
