"""tools/track.py and torchtrack.run: bad input, streaming, resuming, smoothing, the files.

Every run is ``main(argv)`` in-process on one tiny rendered clip (160x120, 12 frames) with a
fast configuration; what is checked is the command's behaviour, not the tracking accuracy
(tests/test_tracker.py does that).
"""
from __future__ import annotations

import importlib.util
import io
import json
import re
import shutil
import weakref
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

import torchtrack.tracker as tracker_mod
from torchtrack.results import FILES, header, read_results, read_table
from torchtrack.run import Progress, WorkScale, moving_average
from torchtrack.skeleton import JOINTS, SEGMENTS
from torchtrack.synth import DEMO_BVH, SynthOptions, render_sequence
from torchtrack.video import VideoReader

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("track_cli", ROOT / "tools" / "track.py")
track_cli = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(track_cli)


def _tool(name: str):
    spec = importlib.util.spec_from_file_location(f"{name}_tool", ROOT / "tools" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module

FRAMES = 12
FAST = ("candidates: 16\nroot_candidates: 16\nbeam: 2\ntemplate_pixels: 64\neval_pixels: 32\n"
        "smooth: 0\n")       # the rows as tracked (the default smooths them at the end)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="session")
def clip(tmp_path_factory) -> dict:
    """A rendered 12-frame clip, the same as an image folder, and a fast configuration."""
    root = tmp_path_factory.mktemp("track_cli")
    seq = root / "seq"
    render_sequence(DEMO_BVH, seq, SynthOptions(size=(160, 120), length=FRAMES, rest_frames=2,
                                                blend_frames=4, keep_depth_motion=False),
                    progress=False)
    images = root / "images"
    images.mkdir()
    for i, img in VideoReader(seq / "video.mp4").frames():
        cv2.imwrite(str(images / f"{i:04d}.png"), img)
    config = root / "fast.yaml"
    config.write_text(FAST)
    return {"root": root, "video": seq / "video.mp4", "init": seq / "INIT.json",
            "images": images, "config": config, "init_data": json.loads((seq / "INIT.json")
                                                                        .read_text())}


@pytest.fixture(scope="session")
def reference(clip, tmp_path_factory) -> Path:
    """One uninterrupted run of the whole clip, with the pictures and motion.bvh."""
    out = tmp_path_factory.mktemp("reference") / "out"
    assert track_cli.main([str(clip["video"]), "--init", str(clip["init"]), "--out", str(out),
                           "--config", str(clip["config"]), "--quiet"]) == 0
    return out


def track(clip, out, *extra, video=None, init=None):
    """Run the command on the clip with the fast configuration; returns its exit status."""
    argv = [str(video or clip["video"]), "--out", str(out), "--config", str(clip["config"]),
            "--quiet", *extra]
    if "--auto-init" not in extra:
        argv += ["--init", str(init or clip["init"])]
    return track_cli.main(argv)


def write_init(clip, path, **joints) -> Path:
    data = json.loads(json.dumps(clip["init_data"]))
    data["joints"].update(joints)
    path.write_text(json.dumps(data))
    return path


def error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("track.py: error: ")
    return err[0]


def csv_text(out: Path) -> dict:
    return {name: (out / name).read_text() for name in FILES}


# ----------------------------------------------------------------------------- bad input

def _bad_inputs(clip, tmp: Path) -> dict:
    j = clip["init_data"]["joints"]
    empty = tmp / "empty.mp4"
    cv2.VideoWriter(str(empty), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (160, 120)).release()
    if not empty.exists():
        empty.write_bytes(b"")
    notvideo = tmp / "notes.mp4"
    notvideo.write_text("not a video\n")
    noimages = tmp / "noimages"
    noimages.mkdir()
    (noimages / "readme.txt").write_text("no pictures here\n")
    notjson = tmp / "notjson.json"
    notjson.write_text("{\"frame\": 0, \"joints\": {")
    nojoints = tmp / "nojoints.json"
    nojoints.write_text(json.dumps({"frame": 0, "height_m": 1.7}))
    sh = j["r_shoulder"]
    arm_out = write_init(clip, tmp / "arm_out.json", r_elbow=[sh[0] - 16.0, sh[1] + 1.0],
                         r_wrist=[sh[0] - 28.0, sh[1] + 2.0])
    badkey = tmp / "badkey.yaml"
    badkey.write_text("candidatez: 16\n")
    return {
        "missing video": dict(video=tmp / "nowhere.mp4"),
        "unreadable video": dict(video=notvideo),
        "empty video": dict(video=empty),
        "folder without images": dict(video=noimages),
        "INIT.json not JSON": dict(init=notjson),
        "INIT.json without joints": dict(init=nojoints),
        "INIT.json missing": dict(init=tmp / "nowhere.json"),
        "joint outside the frame": dict(init=write_init(clip, tmp / "outside.json",
                                                        head=[80.0, -30.0])),
        "bone of zero length": dict(init=write_init(clip, tmp / "zero.json",
                                                    r_wrist=j["r_elbow"])),
        "arm held out sideways": dict(init=arm_out),
        "--start past the end": dict(extra=("--start", str(FRAMES))),
        "--end before --start": dict(extra=("--start", "5", "--end", "3")),
        "unknown config key": dict(extra=("--config", str(badkey))),
        "--device cuda without a GPU": dict(extra=("--device", "cuda")),
        "unknown option": dict(extra=("--frobnicate", "5")),
        "--threads 0": dict(extra=("--threads", "0")),
        "--workers -1": dict(extra=("--workers", "-1")),
        "--work-width 10": dict(extra=("--work-width", "10")),
        "--resume with no earlier run": dict(extra=("--resume",)),
    }


BAD = ["missing video", "unreadable video", "empty video", "folder without images",
       "INIT.json not JSON", "INIT.json without joints", "INIT.json missing",
       "joint outside the frame", "bone of zero length", "arm held out sideways",
       "--start past the end", "--end before --start", "unknown config key",
       "--device cuda without a GPU", "unknown option", "--threads 0", "--workers -1",
       "--work-width 10", "--resume with no earlier run"]


@pytest.mark.parametrize("case", BAD)
def test_bad_input_is_one_line_status_2_and_writes_nothing(clip, tmp_path, capsys, case):
    if case == "--device cuda without a GPU":
        if torch.cuda.is_available():
            pytest.skip("a GPU is here")
    bad = _bad_inputs(clip, tmp_path)[case]
    out = tmp_path / "out"
    status = track(clip, out, *bad.get("extra", ()), video=bad.get("video"),
                   init=bad.get("init"))
    line = error_line(capsys)
    assert status == 2, line
    assert not out.exists(), f"{case}: {sorted(p.name for p in out.iterdir())}"


def test_undecodable_annotated_frame_is_a_user_error(clip, tmp_path, capsys):
    images = tmp_path / "images"
    shutil.copytree(clip["images"], images)
    (images / "0003.png").write_bytes(b"broken")
    init = tmp_path / "init3.json"
    init.write_text(json.dumps(dict(clip["init_data"], frame=3)))
    out = tmp_path / "out"
    assert track(clip, out, video=images, init=init) == 2
    assert "frame 3: cannot read 0003.png" in error_line(capsys)
    assert not out.exists()


def test_bad_input_leaves_an_earlier_run_untouched(clip, reference, tmp_path, capsys):
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert track(clip, out, "--start", "99") == 2
    assert "past the end" in error_line(capsys)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


# ----------------------------------------------------------------------------- the files

def test_output_files_parse_as_interface_md_says(clip, reference):
    out = reference
    for name in FILES:
        kind = name[:-4]
        lines = (out / name).read_text().splitlines()
        assert lines[0] == ",".join(header(kind))
        assert len(lines) == 1 + FRAMES
        frames, values = read_table(out / name, kind)
        assert frames.tolist() == list(range(FRAMES))
        assert np.isfinite(values).all()
    assert header("joints2d")[1:3] == ["pelvis_u", "pelvis_v"]
    assert header("angles")[1:4] == ["spine_z", "spine_y", "spine_x"]
    assert header("scores")[1:] == list(JOINTS)
    res = read_results(out)
    assert ((res.scores >= 0) & (res.scores <= 1)).all()
    # The annotated frame's row is the annotation.
    init = np.array([clip["init_data"]["joints"][j] for j in JOINTS])
    np.testing.assert_allclose(res.joints2d[0], init, atol=1e-3)

    meta = json.loads((out / "track.json").read_text())
    for key in ("version", "config", "focal_px", "focal_source", "bone_lengths_m",
                "frames_tracked", "fps_achieved", "status"):
        assert key in meta, key
    assert meta["status"] == "complete" and meta["frames_tracked"] == FRAMES
    assert meta["config"]["candidates"] == 16
    assert meta["focal_px"] == pytest.approx(clip["init_data"]["focal_px"])
    assert "INIT.json" in meta["focal_source"]
    assert list(meta["bone_lengths_m"]) == list(SEGMENTS)
    assert all(v > 0 for v in meta["bone_lengths_m"].values())
    assert meta["fps_achieved"] > 0

    bvh = (out / "motion.bvh").read_text()
    assert bvh.startswith("HIERARCHY\nROOT pelvis") and f"Frames: {FRAMES}" in bvh
    assert all(f"JOINT {j}" in bvh for j in JOINTS[1:])
    assert (out / "overlay.mp4").stat().st_size > 0
    assert len(VideoReader(out / "overlay.mp4")) == FRAMES


def test_progress_redraws_on_a_terminal_and_prints_lines_into_a_pipe():
    class Tty(io.StringIO):
        def isatty(self):
            return True

    tty, pipe = Tty(), io.StringIO()
    for stream in (tty, pipe):
        prog = Progress(5, stream=stream, pipe_every_s=0.0)
        prog.every = 0.0
        for f in range(5):
            prog.update(f)
        prog.close()
    assert tty.getvalue().count("\r") == 5 and tty.getvalue().endswith("\n")
    assert tty.getvalue().count("\n") == 1
    lines = pipe.getvalue().splitlines()
    assert "\r" not in pipe.getvalue() and len(lines) == 5
    assert lines[-1].startswith("tracking [" + "#" * 24 + "] 5/5 frames (frame 4)")
    assert " fps, " in lines[-1]
    # Piped, the default is a line every few seconds, and always the last one.
    pipe = io.StringIO()
    prog = Progress(100, stream=pipe)
    for f in range(100):
        prog.update(f)
    assert len(pipe.getvalue().splitlines()) <= 3 and "100/100" in pipe.getvalue()


def test_progress_line_of_a_run_on_stderr(clip, tmp_path, capsys):
    argv = [str(clip["video"]), "--init", str(clip["init"]), "--out", str(tmp_path / "o"),
            "--config", str(clip["config"]), "--end", "4", "--no-visuals"]
    assert track_cli.main(argv) == 0
    err = capsys.readouterr().err
    assert "tracking [" in err and "4/4 frames" in err and "fps" in err
    assert "tracked frames 0-3" in err.splitlines()[-1]


# ----------------------------------------------------------------------------- streaming

def test_frames_are_streamed_not_held(clip, tmp_path, monkeypatch):
    """At most a few decoded frames are alive at any time (constant memory)."""
    alive: list = []
    most = [0]
    frames = VideoReader.frames

    def counting(self, start=0, end=None):
        for i, img in frames(self, start, end):
            alive.append(weakref.ref(img))
            most[0] = max(most[0], sum(r() is not None for r in alive))
            yield i, img
            del img

    monkeypatch.setattr(VideoReader, "frames", counting)
    assert track(clip, tmp_path / "out", "--no-visuals") == 0
    assert len(alive) >= FRAMES - 1
    assert most[0] <= 3


def test_rows_are_on_disk_while_tracking(clip, tmp_path, monkeypatch):
    """Each frame's rows are flushed to all four files before the next frame is tracked (by
    the ensemble of the defaults, its members in worker processes, or by one tracker)."""
    from torchtrack import ensemble as ensemble_mod

    out = tmp_path / "out"
    seen = {}

    def spy(cls, kind):
        original = cls.step

        def spying(self, model, state, frame):
            seen.setdefault(kind, []).append(
                {n: len((out / n).read_text().splitlines()) - 1 for n in FILES})
            return original(self, model, state, frame)
        monkeypatch.setattr(cls, "step", spying)

    spy(tracker_mod.Tracker, "single")
    spy(ensemble_mod.EnsembleTracker, "ensemble")
    for kind, extra in (("ensemble", ()), ("single", ("--ensemble", "1"))):
        seen.clear()
        assert track(clip, out, "--end", "5", "--no-visuals", *extra) == 0
        assert [s["joints2d.csv"] for s in seen[kind]] == [1, 2, 3, 4]
        assert all(len(set(s.values())) == 1 for s in seen[kind])


# ----------------------------------------------------------------------------- stopping early

def test_corrupt_middle_frame_keeps_the_frames_before_it(clip, tmp_path, capsys):
    images = tmp_path / "images"
    shutil.copytree(clip["images"], images)
    (images / "0006.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
    out = tmp_path / "out"
    assert track(clip, out, video=images) == 0
    err = capsys.readouterr().err
    assert "frame 6 could not be decoded" in err and "frames 0-5 are written" in err
    res = read_results(out)
    assert res.frames.tolist() == list(range(6))
    meta = json.loads((out / "track.json").read_text())
    assert meta["status"] == "stopped" and meta["last_frame"] == 5
    assert "frame 6" in meta["message"]
    assert (out / "motion.bvh").exists() and (out / "overlay.mp4").exists()


def test_video_ending_before_its_frame_count_keeps_what_was_tracked(clip, tmp_path, capsys,
                                                                     monkeypatch):
    monkeypatch.setattr(VideoReader, "__len__", lambda self: FRAMES + 5)
    out = tmp_path / "out"
    assert track(clip, out, "--no-visuals") == 0
    assert "ended early, at frame 12" in capsys.readouterr().err
    assert read_results(out).frames.tolist() == list(range(FRAMES))
    assert json.loads((out / "track.json").read_text())["status"] == "stopped"


# ----------------------------------------------------------------------------- resuming

def _rows(out: Path) -> dict:
    return {name: (out / name).read_text().splitlines() for name in FILES}


def _assert_unique_contiguous(out: Path, n: int) -> None:
    for name in FILES:
        frames, _ = read_table(out / name, name[:-4])
        assert frames.tolist() == list(range(n)), name


def test_resume_after_a_shorter_run_writes_nothing_twice(clip, reference, tmp_path, capsys):
    out = tmp_path / "out"
    assert track(clip, out, "--end", "5", "--no-visuals") == 0
    first = _rows(out)
    assert track(clip, out, "--resume") == 0
    _assert_unique_contiguous(out, FRAMES)
    after, whole = _rows(out), _rows(reference)
    for name in FILES:
        assert after[name][:6] == first[name]        # rows already written are untouched
        assert first[name] == whole[name][:6]        # and are the uninterrupted run's (seeded)
    meta = json.loads((out / "track.json").read_text())
    assert meta["resumed_from"] == 5 and meta["status"] == "complete"
    assert (out / "overlay.mp4").exists() and (out / "motion.bvh").exists()
    # Resuming a finished run adds nothing.
    assert track(clip, out, "--resume", "--no-visuals") == 0
    assert "nothing to resume" in capsys.readouterr().err
    assert _rows(out) == after


def test_ensemble_resumes_without_writing_twice(clip, tmp_path):
    """``--ensemble 2``: every member is restored from the combined rows; the rows already
    written stay as they were, the rest follow once each, and track.json records the
    setting and both members' restarts."""
    out = tmp_path / "out"
    assert track(clip, out, "--ensemble", "2", "--end", "6", "--no-visuals") == 0
    first = _rows(out)
    assert track(clip, out, "--ensemble", "2", "--resume", "--no-visuals") == 0
    _assert_unique_contiguous(out, FRAMES)
    after = _rows(out)
    for name in FILES:
        assert after[name][:7] == first[name]
    meta = json.loads((out / "track.json").read_text())
    assert meta["config"]["ensemble"] == 2 and meta["resumed_from"] == 6
    assert meta["processes"] == min(2, tracker_mod.usable_cores())
    assert meta["status"] == "complete" and set(meta["restarts"]) == {"arms", "legs"}
    res = read_results(out)
    assert np.isfinite(res.joints2d).all() and np.isfinite(res.angles_deg).all()


def test_ctrl_c_keeps_rows_and_resume_continues(clip, tmp_path, capsys, monkeypatch):
    out = tmp_path / "out"
    frames = VideoReader.frames

    def interrupted(self, start=0, end=None):
        for i, img in frames(self, start, end):
            if i == 7:
                raise KeyboardInterrupt
            yield i, img

    monkeypatch.setattr(VideoReader, "frames", interrupted)
    assert track(clip, out) == 130
    assert "interrupted: frames 0-6 are written (continue with --resume)" in \
        capsys.readouterr().err
    _assert_unique_contiguous(out, 7)
    meta = json.loads((out / "track.json").read_text())
    assert meta["status"] == "interrupted" and meta["last_frame"] == 6
    assert not (out / "overlay.mp4").exists()
    kept = _rows(out)
    # A crash in the middle of a row: joints3d.csv has half of frame 7's.
    with open(out / "joints3d.csv", "a", newline="") as f:
        f.write("7,0.1,0.2")
    monkeypatch.setattr(VideoReader, "frames", frames)
    assert track(clip, out, "--resume", "--no-visuals") == 0
    _assert_unique_contiguous(out, FRAMES)
    after = _rows(out)
    for name in FILES:
        assert after[name][:8] == kept[name]


def test_python_warnings_are_one_line_on_the_command_line(capsys):
    """The command prints a fallback the tracker takes (a Python warning, such as the
    ensemble's workers not starting) as its other warnings: one ``warning:`` line."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("always")
        track_cli.one_line_warnings()
        warnings.warn("the ensemble's worker processes did not start (x)", RuntimeWarning)
    assert capsys.readouterr().err == ("warning: the ensemble's worker processes did not "
                                       "start (x)\n")


def test_a_real_ctrl_c_ends_the_command_and_its_workers(clip, tmp_path):
    """A terminal's Ctrl-C (SIGINT to the whole process group) while the default ensemble's
    members run in their worker processes: exit status 130, the rows so far on disk and
    ``track.json`` saying so, and no worker process left behind."""
    import os
    import signal
    import subprocess
    import sys
    import time

    images = tmp_path / "long"
    images.mkdir()
    frames = sorted(clip["images"].iterdir())
    for k in range(400):                       # the clip there and back, over and over
        lap, i = divmod(k, len(frames))
        shutil.copy(frames[i if lap % 2 == 0 else len(frames) - 1 - i], images / f"{k:04d}.png")
    out = tmp_path / "out"
    tool = Path(__file__).resolve().parents[1] / "tools" / "track.py"
    proc = subprocess.Popen([sys.executable, str(tool), str(images), "--init",
                             str(clip["init"]), "--out", str(out), "--config",
                             str(clip["config"]), "--quiet", "--no-visuals"],
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    rows = out / "joints2d.csv"
    children: set = set()
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        task = Path(f"/proc/{proc.pid}/task/{proc.pid}/children")
        if task.exists():
            children |= {int(c) for c in task.read_text().split()}
        if rows.exists() and len(rows.read_text().splitlines()) > 5:
            break
        time.sleep(0.05)
    assert proc.poll() is None, proc.stderr.read()
    os.killpg(proc.pid, signal.SIGINT)
    status = proc.wait(timeout=60)
    err = proc.stderr.read()
    assert status == 130, err
    assert "continue with --resume" in err and "Traceback" not in err
    meta = json.loads((out / "track.json").read_text())
    assert meta["status"] == "interrupted"
    assert len(read_results(out).frames) == meta["last_frame"] + 1 >= 5
    if Path("/proc").is_dir():                  # Linux: the workers were its children
        assert len(children) == (2 if tracker_mod.usable_cores() >= 2 else 0)
        time.sleep(2.0)
        assert not [c for c in children if Path(f"/proc/{c}").exists()], "workers left"


def test_start_after_the_annotation_tracks_through_and_resumes(clip, reference, tmp_path):
    """--start 3: frames 1-2 are tracked, not written; the rows are the whole run's rows."""
    out = tmp_path / "out"
    assert track(clip, out, "--start", "3", "--end", "6", "--no-visuals") == 0
    whole = _rows(reference)
    first = _rows(out)
    for name in FILES:
        assert first[name] == [whole[name][0]] + whole[name][4:7]
    assert track(clip, out, "--start", "3", "--resume", "--no-visuals") == 0
    after = _rows(out)
    for name in FILES:
        frames, _ = read_table(out / name, name[:-4])
        assert frames.tolist() == list(range(3, FRAMES))
        assert after[name][:4] == first[name]


def test_resume_refuses_other_options(clip, tmp_path, capsys):
    out = tmp_path / "out"
    assert track(clip, out, "--end", "3", "--no-visuals") == 0
    before = _rows(out)
    assert track(clip, out, "--resume", "--candidates", "17") == 2
    assert "configuration differs" in error_line(capsys)
    assert _rows(out) == before


# ----------------------------------------------------------------------------- working size

def test_work_scale_maps_pixel_centres():
    work = WorkScale.of((1280, 720), 640)
    assert work.size == (640, 360) and work.active and (work.sx, work.sy) == (0.5, 0.5)
    # The image centre and corners' pixel edges map onto the working image's.
    np.testing.assert_allclose(work.to_work([[639.5, 359.5], [-0.5, -0.5], [1279.5, 719.5]]),
                               [[319.5, 179.5], [-0.5, -0.5], [639.5, 359.5]])
    uv = np.random.default_rng(0).uniform(0, 700, (5, 16, 2))
    np.testing.assert_allclose(work.to_video(work.to_work(uv)), uv)
    for size, width in (((640, 480), 640), ((640, 480), 960), ((640, 480), 0)):
        same = WorkScale.of(size, width)
        assert not same.active and same.size == size
    assert WorkScale.of((1920, 1080), 960).size == (960, 540)


def test_work_width_tracks_the_scaled_frames_and_writes_video_pixels(clip, tmp_path):
    """A 320x240 clip tracked at ``work_width: 160`` writes exactly the rows of the same frames
    scaled down beforehand (an image folder, INIT.json scaled alike) and tracked as they are,
    in the video's pixels; its 3D rows and angles are the same."""
    big = tmp_path / "big"
    render_sequence(DEMO_BVH, big, SynthOptions(size=(320, 240), length=6, rest_frames=2,
                                                blend_frames=2, keep_depth_motion=False),
                    progress=False)
    work = WorkScale.of((320, 240), 160)
    small = tmp_path / "small"
    small.mkdir()
    for i, img in VideoReader(big / "video.mp4").frames():
        cv2.imwrite(str(small / f"{i:04d}.png"), work.frame(img))
    data = json.loads((big / "INIT.json").read_text())
    data["joints"] = {n: work.to_work(uv).tolist() for n, uv in data["joints"].items()}
    data["widths_px"] = {n: w * work.sx for n, w in data["widths_px"].items()} \
        if isinstance(data["widths_px"], dict) else [w * work.sx for w in data["widths_px"]]
    data["focal_px"] *= work.sx
    data["principal_px"] = work.to_work(data["principal_px"]).tolist()
    (tmp_path / "small.json").write_text(json.dumps(data))
    config = tmp_path / "work.yaml"
    config.write_text(FAST + "work_width: 160\n")
    assert track_cli.main([str(big / "video.mp4"), "--init", str(big / "INIT.json"), "--out",
                           str(tmp_path / "a"), "--config", str(config), "--quiet",
                           "--no-visuals"]) == 0
    assert track(clip, tmp_path / "b", "--no-visuals", video=small,
                 init=tmp_path / "small.json") == 0
    a, b = read_results(tmp_path / "a"), read_results(tmp_path / "b")
    np.testing.assert_allclose(a.joints2d, work.to_video(b.joints2d), atol=1e-3)
    np.testing.assert_allclose(a.joints3d, b.joints3d, atol=1e-6)
    np.testing.assert_allclose(a.angles_deg, b.angles_deg, atol=1e-4)
    meta_a = json.loads((tmp_path / "a" / "track.json").read_text())
    meta_b = json.loads((tmp_path / "b" / "track.json").read_text())
    assert meta_a["image_size"] == [320, 240] and meta_a["work_size"] == [160, 120]
    assert meta_a["focal_px"] == pytest.approx(2 * meta_b["focal_px"])
    assert meta_a["root_scale_m_per_px"] == pytest.approx(meta_b["root_scale_m_per_px"] / 2)
    # The tracked joints lie near the truth in the video's pixels.
    truth = read_results(big / "gt").joints2d
    assert np.nanmedian(np.linalg.norm(a.joints2d - truth, axis=-1)) < 4.0
    # Resumed, the rows in the video's pixels are taken back to the working size.
    run = [str(big / "video.mp4"), "--init", str(big / "INIT.json"), "--out",
           str(tmp_path / "c"), "--config", str(config), "--quiet", "--no-visuals"]
    assert track_cli.main(run + ["--end", "3"]) == 0
    assert track_cli.main(run + ["--resume"]) == 0
    _assert_unique_contiguous(tmp_path / "c", 6)
    c = read_results(tmp_path / "c")
    np.testing.assert_array_equal(c.joints2d[:3], a.joints2d[:3])
    # A resumed state is rebuilt from the rows, not the very state: near (16 candidates a
    # joint here), not equal; rows left at the video's size would lie 80-160 px off.
    assert np.median(np.linalg.norm(c.joints2d[3:] - a.joints2d[3:], axis=-1)) < 8.0


# ----------------------------------------------------------------------------- smoothing

def test_moving_average():
    t = np.arange(9, dtype=float)
    line = np.stack([2 * t + 1, -t], 1)                       # (F, 2) linear motion
    for window in (2, 3, 4, 5):
        np.testing.assert_allclose(moving_average(line, window), line, atol=1e-12)
    zig = np.array([[0.0], [1.0], [0.0], [1.0], [0.0]])
    np.testing.assert_allclose(moving_average(zig, 3)[1:-1, 0], [1 / 3, 2 / 3, 1 / 3])
    np.testing.assert_allclose(moving_average(zig, 2)[1:-1, 0], [0.5, 0.5, 0.5])
    with_nan = np.array([[0.0], [np.nan], [3.0], [6.0], [9.0]])
    out = moving_average(with_nan, 3)
    assert np.isnan(out[1, 0]) and out[2, 0] == pytest.approx(4.5) and out[3, 0] == 6.0
    angles = np.array([[170.0], [179.0], [-179.0], [-170.0]])    # degrees, across +-180
    out = moving_average(angles, 3, period=360.0)
    np.testing.assert_allclose(out[:, 0], [170.0, 179.0 - 7 / 3, -179.0 + 7 / 3, -170.0],
                               atol=1e-9)
    assert np.array_equal(moving_average(line, 1), line)


def test_smooth_option_rewrites_and_keeps_the_raw_rows(clip, reference, tmp_path):
    out = tmp_path / "out"
    assert track(clip, out, "--smooth", "3", "--no-visuals") == 0
    for kind in ("joints2d", "joints3d", "angles"):
        raw = (out / f"{kind}_raw.csv").read_text()
        assert raw == (reference / f"{kind}.csv").read_text()     # the rows as tracked
        frames, values = read_table(out / f"{kind}.csv", kind)
        _, raw_values = read_table(out / f"{kind}_raw.csv", kind)
        assert frames.tolist() == list(range(FRAMES))
        want = moving_average(raw_values, 3, period=360.0 if kind == "angles" else None)
        np.testing.assert_allclose(values, want, rtol=1e-5, atol=1e-5)
    assert (out / "scores.csv").read_text() == (reference / "scores.csv").read_text()
    assert json.loads((out / "track.json").read_text())["smoothed"] == 3


# ----------------------------------------------------------------------------- auto-init, pictures

def test_auto_init_writes_the_init_json_it_used(clip, tmp_path, monkeypatch):
    import torchtrack.autoinit as autoinit

    calls = []

    def detect(frame_bgr, frame=0, strict=True):
        calls.append((frame_bgr.shape, frame))
        return {"_source": "test", "frame": frame, "joints": clip["init_data"]["joints"]}

    monkeypatch.setattr(autoinit, "detect_init", detect)
    out = tmp_path / "out"
    assert track(clip, out, "--auto-init", "--end", "4", "--no-visuals") == 0
    assert calls == [((120, 160, 3), 0)]
    written = json.loads((out / "INIT.json").read_text())
    assert written["joints"] == clip["init_data"]["joints"]
    meta = json.loads((out / "track.json").read_text())
    assert meta["auto_init"] and meta["init"] == str(out / "INIT.json")
    assert "field of view" in meta["focal_source"]
    assert read_results(out).frames.tolist() == [0, 1, 2, 3]


def test_auto_init_failure_is_a_user_error(clip, tmp_path, capsys, monkeypatch):
    import torchtrack.autoinit as autoinit
    from torchtrack.errors import UserError

    def detect(frame_bgr, frame=0, strict=True):
        raise UserError("no person found on frame 0")

    monkeypatch.setattr(autoinit, "detect_init", detect)
    out = tmp_path / "out"
    assert track(clip, out, "--auto-init") == 2
    assert "no person found" in error_line(capsys)
    assert not out.exists()


def test_a_failing_picture_never_loses_the_results(clip, reference, tmp_path, capsys,
                                                   monkeypatch):
    import torchtrack.views as views

    def broken(outdir, video=None):
        raise RuntimeError("the codec is gone\nsecond line")

    monkeypatch.setattr(views, "write_visuals", broken)
    out = tmp_path / "out"
    assert track(clip, out) == 0
    err = capsys.readouterr().err
    assert "warning: pictures not written: the codec is gone" in err
    assert csv_text(out) == csv_text(reference)
    assert (out / "motion.bvh").exists()


# ----------------------------------------------------------------------------- the other tools

def test_bench_track_prints_both_speeds_last(clip, capsys):
    bench = _tool("bench_track")
    assert bench.main(["--seq", str(clip["video"].parent), "--frames", "2",
                       "--config", str(clip["config"])]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert re.fullmatch(r"fps \d+\.\d\d default, \d+\.\d\d at 1024 candidates", out[-1])
    assert any("torchtrack/tracker.py:step" in line for line in out)
    # Each setting's two passes (--repeat 2, the default): the fastest is the one reported.
    settings = [re.search(r"([\d.]+) fps .*passes ([\d.]+), ([\d.]+)\)", line)
                for line in out if "candidates, " in line and " fps (" in line]
    assert len(settings) in (2, 4) and all(settings)       # with an ensemble, one tracker too
    assert all(float(m[1]) == max(float(m[2]), float(m[3])) for m in settings)
    reported = re.findall(r"\d+\.\d\d", out[-1])
    assert [float(x) for x in reported] == [float(m[1]) for m in settings[:2]]


def test_demo_renders_tracks_scores_and_says_where_to_look(clip, tmp_path, capsys):
    demo = _tool("demo")
    out = tmp_path / "demo"
    assert demo.main(["--out", str(out), "--frames", "16", "--size", "160x120",
                      "--config", str(clip["config"])]) == 0
    text = capsys.readouterr().out
    assert "2D error" in text and "where to look" in text
    for name in ("overlay.mp4", "motion.bvh", "evaluation.json", "joints3d.csv"):
        assert (out / "track" / name).exists(), name
        assert str(out / "track" / name) in text or name.endswith(".csv")
    assert json.loads((out / "track" / "evaluation.json").read_text())["frames"] == 16


def test_motion_bvh_of_a_tracked_run_round_trips_through_bvhio(reference):
    """motion.bvh of a real run, read by an independent BVH reader (bvhio) and put through
    its forward kinematics, gives back the run's own 3D joints within 1 mm in every frame."""
    from test_export import bvhio_world_positions

    from torchtrack.export import CAM_TO_BVH
    from torchtrack.results import read_results

    res = read_results(reference)
    got = bvhio_world_positions(reference / "motion.bvh") / 100.0            # cm -> m, BVH axes
    want = res.joints3d @ CAM_TO_BVH.T
    assert got.shape == want.shape
    shift = got[0, 0] - want[0, 0]                                          # the floor origin
    assert np.abs(got - shift - want).max() < 1e-3
