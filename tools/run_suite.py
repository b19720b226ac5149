#!/usr/bin/env python
"""Run a tracker on every sequence of a suite, score each, and print one table.

    python tools/run_suite.py SUITE_DIR --tracker {3d,2d,mediapipe,both,all} [--out DIR]
                              [--only NAMES] [--2d-args "..."] [--3d-args "..."]
                              [--mediapipe-args "..."] [--threads N] [extra tracker args]

SUITE_DIR holds one SEQ folder per sequence (docs/CONTRACTS.md) and suite.json listing them.
3d runs ``tools/track.py SEQ/video.mp4 --init SEQ/INIT.json --out OUT``, 2d runs
``tools/track2d.py`` the same way, mediapipe ``tools/track_mediapipe.py`` (a learned pose
estimator, the autoinit extra); ``--tracker`` also takes a comma-separated list, ``both`` is
3d,2d and ``all`` all three. Arguments this tool does not know are passed to every tracker
(e.g. ``--end 60``); ``--2d-args``/``--3d-args``/``--mediapipe-args`` go to one only.

Each run's results, its scores (eval.json) and its error plot (error.png) land in
OUT/<tracker>/<sequence>/; the table is printed and written as OUT/table.md and OUT/table.json.
``--free-sides`` scores each frame with its left and right as labelled or exchanged, whichever
is nearer the truth (eval_free_sides.json, error_free_sides.png): how well the joints are found
whatever sides they are given, a diagnostic for trackers that confuse the sides (its tables
are OUT/table_free_sides.md and .json).
Frames are scored from the one after the annotated frame (or --start) to --end (or the end of
the sequence); frames a tracker did not write count as lost. Exit
status 2 on a user error; a sequence whose tracker fails is reported in the table and the
others still run.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

TOOLS = Path(__file__).resolve().parent
sys.path.insert(0, str(TOOLS.parent))

from torchtrack.errors import UserError  # noqa: E402
from torchtrack.metrics import (  # noqa: E402
    evaluate, plot_errors, read_ground_truth, read_prediction)

TRACKERS = {"3d": TOOLS / "track.py", "2d": TOOLS / "track2d.py",
            "mediapipe": TOOLS / "track_mediapipe.py"}
GROUPS = {"both": ("3d", "2d"), "all": ("3d", "2d", "mediapipe")}
# (key in the scores, column title, format); lost is a share, shown in per cent.
COLUMNS = (
    ("err2d_mean_px", "mean px", "{:.1f}"),
    ("err2d_median_px", "med px", "{:.1f}"),
    ("err2d_p95_px", "p95 px", "{:.1f}"),
    ("pck", "PCK@10", "{:.2f}"),
    ("lost", "lost %", "{:.0%}"),
    ("mpjpe_mm", "MPJPE", "{:.0f}"),
    ("pa_mpjpe_mm", "PA-MPJPE", "{:.0f}"),
    ("fps", "fps", "{:.1f}"),
)


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("suite", help="suite folder (SEQ folders and suite.json)")
    p.add_argument("--tracker", required=True,
                   help="3d, 2d, mediapipe, both (3d,2d), all, or a comma-separated list")
    p.add_argument("--out", help="where runs and the table go (default: runs/<suite name>)")
    p.add_argument("--only", help="comma-separated sequence names to run (default: all)")
    p.add_argument("--2d-args", dest="args2d", default="", help="arguments for track2d.py only")
    p.add_argument("--3d-args", dest="args3d", default="", help="arguments for track.py only")
    p.add_argument("--mediapipe-args", dest="args_mp", default="",
                   help="arguments for track_mediapipe.py only")
    p.add_argument("--start", type=int, help="first frame to track (passed to the trackers)")
    p.add_argument("--end", type=int, help="frame to stop before (passed to the trackers)")
    p.add_argument("--threads", type=int, default=1,
                   help="CPU threads per tracker run (OMP_NUM_THREADS; default 1: on a busy "
                        "machine more threads contend and can run 20x slower)")
    p.add_argument("--no-plots", action="store_true", help="skip the error plots (faster)")
    p.add_argument("--free-sides", action="store_true",
                   help="score each frame with left and right as labelled or exchanged, "
                        "whichever is nearer the truth (a diagnostic: the joints found, "
                        "whatever their sides)")
    p.add_argument("--eval-only", action="store_true",
                   help="score the results already in OUT instead of running the trackers")
    return p.parse_known_args(argv)


def tracker_list(spec: str) -> list[str]:
    """``--tracker``'s value as tracker names: one, a group (both, all) or a comma list."""
    names: list[str] = []
    for part in (p.strip() for p in spec.split(",")):
        for name in GROUPS.get(part, (part,)):
            if name not in TRACKERS:
                raise UserError(f"--tracker {part!r} is not one of "
                                f"{', '.join([*TRACKERS, *GROUPS])}")
            if name not in names:
                names.append(name)
    return names


def list_sequences(suite: Path) -> list[str]:
    """Sequence names, from suite.json (a list, or {"sequences": [...]}, entries names or
    {"name": ...}), else every sub-folder with gt/joints2d.csv."""
    if not suite.is_dir():
        raise UserError(f"suite folder not found: {suite}")
    listing = suite / "suite.json"
    names: list[str] = []
    if listing.exists():
        try:
            data = json.loads(listing.read_text())
        except json.JSONDecodeError as e:
            raise UserError(f"{listing} is not valid JSON: {e}") from None
        entries = data.get("sequences", []) if isinstance(data, dict) else data
        for e in entries:
            name = e if isinstance(e, str) else e.get("name") if isinstance(e, dict) else None
            if not name:
                raise UserError(f"{listing}: cannot read a sequence name from {e!r}")
            names.append(Path(name).name)
    else:
        names = sorted(p.name for p in suite.iterdir() if (p / "gt" / "joints2d.csv").exists())
    if not names:
        raise UserError(f"{suite} lists no sequences (no suite.json, no SEQ/gt/ folders)")
    return names


def video_of(seq: Path) -> Path:
    for cand in (seq / "video.mp4", seq / "frames"):
        if cand.exists():
            return cand
    raise UserError(f"{seq} has no video.mp4")


def run_tracker(kind: str, seq: Path, out: Path, extra: list[str], threads: int = 1) -> dict:
    """Run one tracker on one sequence; returns {"status", "message", "wall_s"}."""
    cmd = [sys.executable, str(TRACKERS[kind]), str(video_of(seq)), "--init",
           str(seq / "INIT.json"), "--out", str(out)]
    if kind == "2d":
        cmd += ["--threads", str(threads)]
    cmd += extra
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
        return {"status": "failed", "message": lines[-1] if lines else f"exit {proc.returncode}",
                "wall_s": wall}
    return {"status": "ok", "message": "", "wall_s": wall}


def score(seq: Path, out: Path, run: dict, label: str, start: int | None = None,
          end: int | None = None, plot: bool = True, free_sides: bool = False
          ) -> tuple[dict, object]:
    """Score a results folder on the frames the tracker was asked for: from the one after the
    annotated frame (or ``start``) to ``end`` (or the last ground-truth frame); frames it did
    not write count as lost. Returns the row cell dict and the Evaluation (or None)."""
    gt, _ = read_ground_truth(seq)
    try:
        pred = read_prediction(out)
    except UserError as e:
        return {**run, "status": "failed", "message": str(e)}, None
    init = json.loads((seq / "INIT.json").read_text()) if (seq / "INIT.json").exists() else {}
    first = max(int(init.get("frame", 0)) + 1, start if start is not None else 0)
    stop = int(gt.frames.max()) + 1 if end is None else end
    if stop <= first:
        return {**run, "status": "failed", "message": "no frames to score"}, None
    ev = evaluate(gt, pred, start=first, end=stop, free_sides=free_sides)
    d = ev.to_dict()
    fps = None
    track_json = out / "track.json"
    if track_json.exists():
        try:
            fps = json.loads(track_json.read_text()).get("fps_achieved")
        except json.JSONDecodeError:
            pass
    if fps is None and run.get("wall_s"):
        fps = len(pred.frames) / run["wall_s"]  # includes start-up: a lower bound
    d["fps"] = fps
    tag = "_free_sides" if free_sides else ""   # beside the plain scores, not over them
    (out / f"eval{tag}.json").write_text(json.dumps(d, indent=2, allow_nan=False) + "\n")
    if plot:
        plot_errors({label: ev}, out / f"error{tag}.png",
                    title=f"{seq.name}: {label} 2D error per joint"
                          + (", sides free" if free_sides else ""))
    cell = {k: d.get(k) for k, _, _ in COLUMNS}
    cell.update(status=run.get("status", "ok"), message=run.get("message", ""),
                frames=d["frames"], missing=d["missing"])
    if run.get("status", "ok") == "ok" and d["missing"] > 0:
        cell["message"] = f"{100 * d['missing']:.0f}% of joints missing (counted as lost)"
    return cell, ev


def fmt(value, spec: str) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return spec.format(value)


def make_table(rows: list[dict], trackers: list[str]) -> list[list[str]]:
    """Header and body cells: sequence, depth motion, then each column per tracker."""
    head = ["sequence", "depth"]
    for key, title, _ in COLUMNS:
        head += [f"{title} {t}" if len(trackers) > 1 else title for t in trackers]
    body = []
    for r in rows:
        line = [r["sequence"], {True: "yes", False: "no"}.get(r.get("depth_motion"), "")]
        for key, _, spec in COLUMNS:
            for t in trackers:
                c = r.get(t) or {}
                line.append(fmt(c.get(key), spec) if c.get("status") == "ok" else
                            ("FAIL" if key == COLUMNS[0][0] else ""))
        body.append(line)
    return [head] + body


def mean_row(rows: list[dict], trackers: list[str]) -> dict:
    """The mean of each column over the sequences where every tracker succeeded (so that
    trackers are compared on the same sequences)."""
    common = [r for r in rows if all((r.get(t) or {}).get("status") == "ok" for t in trackers)]
    out = {"sequence": f"mean of {len(common)}", "depth_motion": None}
    for t in trackers:
        cell = {"status": "ok" if common else "failed"}
        for key, _, _ in COLUMNS:
            vals = [r[t].get(key) for r in common]
            cell[key] = sum(vals) / len(vals) if vals and None not in vals else None
        out[t] = cell
    return out


def render_markdown(table: list[list[str]]) -> str:
    widths = [max(len(row[i]) for row in table) for i in range(len(table[0]))]
    def line(row):
        return "| " + " | ".join(c.ljust(w) for c, w in zip(row, widths)) + " |"
    sep = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    return "\n".join([line(table[0]), sep] + [line(r) for r in table[1:]])


def main(argv=None) -> int:
    args, extra = parse_args(argv)
    try:
        suite = Path(args.suite)
        names = list_sequences(suite)
        if args.only:
            wanted = [n.strip() for n in args.only.split(",") if n.strip()]
            unknown = [n for n in wanted if n not in names]
            if unknown:
                raise UserError(f"--only names {', '.join(unknown)}, not in the suite "
                                f"({', '.join(names)})")
            names = [n for n in names if n in wanted]
        if args.threads < 1:
            raise UserError("--threads must be at least 1")
        trackers = tracker_list(args.tracker)
        if "3d" in trackers and not TRACKERS["3d"].exists() and not args.eval_only:
            msg = f"the 3D tracker {TRACKERS['3d']} does not exist (yet)"
            if args.tracker == "3d":
                raise UserError(msg)
            print(f"run_suite: {msg}; its columns stay empty", file=sys.stderr)
        out = Path(args.out) if args.out else Path("runs") / suite.resolve().name
        tag = "_free_sides" if args.free_sides else ""
        own = {"2d": shlex.split(args.args2d), "3d": shlex.split(args.args3d),
               "mediapipe": shlex.split(args.args_mp)}
        frame_args = [*(["--start", str(args.start)] if args.start is not None else []),
                      *(["--end", str(args.end)] if args.end is not None else [])]
        rows = []
        for name in names:
            seq = suite / name
            _, meta = read_ground_truth(seq)
            row = {"sequence": name, "depth_motion": meta.get("depth_motion")}
            evals = {}
            for t in trackers:
                run_dir = out / t / name
                if args.eval_only:
                    run = {"status": "ok", "message": ""}
                elif not TRACKERS[t].exists():
                    row[t] = {"status": "failed", "message": f"{TRACKERS[t].name} missing"}
                    continue
                else:
                    print(f"run_suite: {t} on {name} ...", file=sys.stderr, flush=True)
                    run = run_tracker(t, seq, run_dir, [*frame_args, *extra, *own[t]],
                                      args.threads)
                    if run["status"] != "ok":
                        print(f"run_suite: {t} failed on {name}: {run['message']}",
                              file=sys.stderr)
                row[t], ev = score(seq, run_dir, run, t, args.start, args.end,
                                   not args.no_plots, args.free_sides) \
                    if run["status"] == "ok" or (run_dir / "joints2d.csv").exists() \
                    else ({**run}, None)
                if ev is not None:
                    evals[t] = ev
            if len(evals) > 1 and not args.no_plots:
                plot_errors(evals, out / f"error_{name}{tag}.png",
                            title=f"{name}: 2D error per joint, " + " vs ".join(evals))
            rows.append(row)
        rows_all = rows + ([mean_row(rows, trackers)] if len(rows) > 1 else [])
        table = make_table(rows_all, trackers)
        text = render_markdown(table)
        print(text)
        out.mkdir(parents=True, exist_ok=True)
        (out / f"table{tag}.md").write_text(
            f"Suite `{suite}`, tracker {args.tracker}, extra args `{' '.join(extra)}`"
            + (", sides free (each frame's labelling nearer the truth)" if args.free_sides
               else "") + "\n\n"
            + text + "\n")
        (out / f"table{tag}.json").write_text(json.dumps(
            {"suite": str(suite), "trackers": trackers, "extra_args": extra,
             "free_sides": args.free_sides,
             "args2d": own["2d"], "args3d": own["3d"], "args_mediapipe": own["mediapipe"],
             "rows": rows_all},
            indent=2, allow_nan=False, default=str) + "\n")
        for r in rows:
            for t in trackers:
                c = r.get(t) or {}
                if c.get("status") != "ok" or c.get("message"):
                    print(f"run_suite: {r['sequence']} {t}: {c.get('message', '')}",
                          file=sys.stderr)
    except UserError as e:
        print(f"run_suite: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
