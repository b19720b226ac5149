import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from torchtrack.results import ResultsWriter, read_results

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))

import evaluate as evaluate_cli  # noqa: E402
import compare_configs  # noqa: E402
import depth_signs  # noqa: E402
import error_budget  # noqa: E402
import probe_truth  # noqa: E402
import run_suite  # noqa: E402
import yaw_error  # noqa: E402
from test_baseline2d import stick_figure  # noqa: E402


def write_results(folder, j2, j3=None):
    F = len(j2)
    j3 = np.full((F, 16, 3), np.nan) if j3 is None else j3
    with ResultsWriter(folder) as w:
        for f in range(F):
            w.write(f, j2[f], j3[f], np.zeros((15, 3)), np.ones(16))


@pytest.fixture
def seq(tmp_path):
    """A SEQ folder with gt/ only (no video), 12 frames."""
    rng = np.random.default_rng(0)
    F = 12
    j3 = rng.normal(size=(F, 16, 3)) * 0.3 + np.array([0, 0, 4.0])
    j2 = j3[..., :2] / j3[..., 2:] * 800 + 320
    write_results(tmp_path / "seq" / "gt", j2, j3)
    (tmp_path / "seq" / "gt" / "meta.json").write_text(json.dumps({"depth_motion": True}))
    return tmp_path / "seq", j2, j3


def test_scores_a_shifted_result_and_writes_json_and_plot(seq, tmp_path, capsys):
    folder, j2, j3 = seq
    pred = j2 + np.array([3.0, 4.0])
    pred[4] = np.nan
    write_results(tmp_path / "pred", pred)
    out, png = tmp_path / "s.json", tmp_path / "e.png"
    assert evaluate_cli.main([str(folder), str(tmp_path / "pred"), "--out", str(out),
                              "--plot", str(png)]) == 0
    d = json.loads(out.read_text())
    assert d["err2d_mean_px"] == pytest.approx(5, abs=1e-4)
    assert d["lost"] == pytest.approx(1 / 12) and d["mpjpe_mm"] is None
    assert png.stat().st_size > 10_000
    assert "PCK@10" in capsys.readouterr().out
    # The gt/ folder itself is accepted too, and a 3D prediction gets 3D scores.
    write_results(tmp_path / "pred3", j2, j3)
    assert evaluate_cli.main([str(folder / "gt"), str(tmp_path / "pred3"),
                              "--out", str(out)]) == 0
    assert json.loads(out.read_text())["mpjpe_mm"] == 0
    # Labelled with the sides exchanged: far off, except with --free-sides.
    from torchtrack.skeleton import SIDE_SWAP
    write_results(tmp_path / "mirrored", j2[:, list(SIDE_SWAP)] + np.array([3.0, 4.0]))
    assert evaluate_cli.main([str(folder), str(tmp_path / "mirrored"), "--out", str(out)]) == 0
    assert json.loads(out.read_text())["err2d_mean_px"] > 20
    assert evaluate_cli.main([str(folder), str(tmp_path / "mirrored"), "--out", str(out),
                              "--free-sides"]) == 0
    assert json.loads(out.read_text())["err2d_mean_px"] == pytest.approx(5, abs=1e-4)


def test_missing_folder_exits_2_with_one_line(seq, tmp_path):
    folder, j2, _ = seq
    proc = subprocess.run([sys.executable, str(ROOT / "tools" / "evaluate.py"),
                           str(tmp_path / "nowhere"), str(folder / "gt")],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "nowhere" in lines[0] and "Traceback" not in proc.stderr


def test_missing_or_wrong_results_folder_exits_2(seq, tmp_path, capsys):
    folder, _, _ = seq
    assert evaluate_cli.main([str(folder), str(tmp_path / "nowhere")]) == 2
    assert "nowhere" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert evaluate_cli.main([str(folder), str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "joints2d.csv" in err[0]


def make_suite(root, names=("walk", "stand"), F=8, video=True):
    """A suite of stick-figure clips in the SEQ layout of docs/CONTRACTS.md."""
    from torchtrack.skeleton import JOINTS
    from torchtrack.video import VideoWriter
    for k, name in enumerate(names):
        frames, joints, _ = stick_figure(F=F, seed=k)
        seq = root / name
        if video:
            with VideoWriter(seq / "video.mp4", 30, (frames.shape[2], frames.shape[1])) as w:
                for f in frames:
                    w.write(f)
        else:
            seq.mkdir(parents=True)
        (seq / "INIT.json").write_text(json.dumps(
            {"frame": 0, "joints": {n: joints[0, j].tolist() for j, n in enumerate(JOINTS)}}))
        write_results(seq / "gt", joints, np.zeros((F, 16, 3)) + np.arange(16)[:, None] * 0.1)
        (seq / "gt" / "meta.json").write_text(json.dumps({"depth_motion": k == 0}))
    (root / "suite.json").write_text(json.dumps({"sequences": [{"name": n} for n in names]}))
    return root


@pytest.mark.slow
def test_run_suite_runs_the_2d_baseline_and_writes_the_table(tmp_path, capsys):
    suite = make_suite(tmp_path / "suite")
    out = tmp_path / "runs"
    assert run_suite.main([str(suite), "--tracker", "2d", "--out", str(out), "--end", "5",
                           "--2d-args", "--particles 20"]) == 0
    table = json.loads((out / "table.json").read_text())
    rows = {r["sequence"]: r for r in table["rows"]}
    assert set(rows) == {"walk", "stand", "mean of 2"}
    cell = rows["walk"]["2d"]
    assert cell["status"] == "ok" and cell["frames"] == 4  # frames 1..4 scored
    assert cell["err2d_mean_px"] < 20 and cell["mpjpe_mm"] is None and cell["fps"] > 0
    assert rows["walk"]["depth_motion"] is True
    md = (out / "table.md").read_text()
    assert "| walk" in md and "PCK@10" in md
    assert (out / "2d" / "walk" / "eval.json").exists()
    assert (out / "2d" / "walk" / "error.png").exists()
    assert "| stand" in capsys.readouterr().out
    # Scoring again without running, on one sequence only.
    assert run_suite.main([str(suite), "--tracker", "2d", "--out", str(out), "--eval-only",
                           "--only", "stand"]) == 0
    rows = json.loads((out / "table.json").read_text())["rows"]
    assert [r["sequence"] for r in rows] == ["stand"]
    # Without --end all 7 frames after the annotated one are scored: 3 were never tracked.
    assert rows[0]["2d"]["frames"] == 7 and rows[0]["2d"]["lost"] >= 3 / 7


def test_run_suite_bad_input_exits_2(tmp_path, capsys):
    assert run_suite.main([str(tmp_path / "nowhere"), "--tracker", "2d"]) == 2
    assert "nowhere" in capsys.readouterr().err
    suite = make_suite(tmp_path / "suite", names=("walk",), F=3)
    assert run_suite.main([str(suite), "--tracker", "2d", "--only", "jump"]) == 2
    assert "jump" in capsys.readouterr().err


def test_run_suite_scores_existing_results_into_a_table(tmp_path, capsys):
    suite = make_suite(tmp_path / "suite", F=6, video=False)
    out = tmp_path / "runs"
    for k, name in enumerate(("walk", "stand")):
        gt = read_results(suite / name / "gt")
        write_results(out / "2d" / name, gt.joints2d + np.array([0.0, 4.0 * k]))
    assert run_suite.main([str(suite), "--tracker", "2d", "--out", str(out),
                           "--eval-only", "--no-plots"]) == 0
    rows = {r["sequence"]: r["2d"] for r in json.loads((out / "table.json").read_text())["rows"]}
    assert rows["walk"]["err2d_mean_px"] == 0 and rows["walk"]["pck"] == 1
    assert rows["stand"]["err2d_mean_px"] == pytest.approx(4, abs=1e-4)
    assert rows["mean of 2"]["err2d_mean_px"] == pytest.approx(2, abs=1e-4)
    assert rows["walk"]["frames"] == 5  # the annotated frame 0 is not scored
    assert "| mean of 2" in capsys.readouterr().out


def test_run_suite_without_the_3d_tracker(tmp_path, capsys, monkeypatch):
    suite = make_suite(tmp_path / "suite", names=("walk",), F=4, video=False)
    monkeypatch.setitem(run_suite.TRACKERS, "3d", tmp_path / "track.py")
    assert run_suite.main([str(suite), "--tracker", "3d", "--out", str(tmp_path / "r")]) == 2
    assert "does not exist" in capsys.readouterr().err


@pytest.mark.slow
def test_run_suite_both_runs_2d_when_3d_is_missing(tmp_path, capsys, monkeypatch):
    suite = make_suite(tmp_path / "suite", names=("walk",), F=4)
    monkeypatch.setitem(run_suite.TRACKERS, "3d", tmp_path / "track.py")
    assert run_suite.main([str(suite), "--tracker", "both", "--out", str(tmp_path / "r"),
                           "--2d-args", "--particles 10"]) == 0
    captured = capsys.readouterr()
    assert "does not exist" in captured.err and "mean px 3d" in captured.out
    row = json.loads((tmp_path / "r" / "table.json").read_text())["rows"][0]
    assert row["3d"]["status"] == "failed" and row["2d"]["status"] == "ok"


def test_compare_configs_paired_difference_closed_form():
    """``paired``: per-seed differences averaged over the sequences, their mean and its
    standard error (``std(ddof=1) / sqrt(seeds)``), and the runs where the new setting is
    lower, against numbers worked by hand."""
    ref = np.array([[10.0, 12.0, 11.0], [5.0, 6.0, 7.0]])          # 2 sequences, 3 seeds
    new = np.array([[9.0, 12.5, 10.0], [5.0, 5.0, 8.0]])
    mean, se, better, runs = compare_configs.paired(ref, new)
    # differences: [[-1, 0.5, -1], [0, -1, 1]]; per seed (over sequences): -0.5, -0.25, 0
    assert mean == pytest.approx(-0.25)
    assert se == pytest.approx(np.std([-0.5, -0.25, 0.0], ddof=1) / np.sqrt(3))
    assert (better, runs) == (3, 6)
    one = compare_configs.paired(ref[:, :1], new[:, :1])
    assert one[0] == pytest.approx(-0.5) and np.isnan(one[1]) and one[2:] == (1, 2)


def test_compare_configs_bad_input_exits_2(tmp_path, capsys):
    assert compare_configs.main([str(tmp_path / "nope"), "--configs", "-"]) == 2
    assert "suite folder not found" in capsys.readouterr().err
    assert compare_configs.main([str(tmp_path), "--configs", str(tmp_path / "x.yaml")]) == 2
    assert "config file not found" in capsys.readouterr().err
    assert compare_configs.main([str(tmp_path), "--configs", "-"]) == 2
    assert "holds no sequence" in capsys.readouterr().err


def test_yaw_error_splits_frontal_and_turned_frames(tmp_path, capsys):
    """A body turning from frontal to profile about the vertical axis: the yaw of its
    shoulder line is the turn, and the error of each half is the offset given to it."""
    from torchtrack.skeleton import JOINT_INDEX

    F = 10
    turn = np.radians(np.linspace(0, 90, F))                        # 0 .. 90 degrees
    j3 = np.zeros((F, 16, 3)) + np.array([0, 0, 4.0])
    for name, side in (("r_shoulder", -1), ("l_shoulder", 1)):
        j3[:, JOINT_INDEX[name], 0] = side * 0.2 * np.cos(turn)
        j3[:, JOINT_INDEX[name], 2] = 4.0 + side * 0.2 * np.sin(turn)
    np.testing.assert_allclose(yaw_error.torso_yaw_deg(j3), np.degrees(turn), atol=1e-9)
    j2 = j3[..., :2] / j3[..., 2:] * 800 + 320
    write_results(tmp_path / "suite" / "seq" / "gt", j2, j3)
    off = np.where(np.degrees(turn) < 35, 2.0, 8.0)[:, None, None] * np.array([1.0, 0.0])
    write_results(tmp_path / "runs" / "seq", j2 + off)
    png = tmp_path / "yaw.png"
    assert yaw_error.main([str(tmp_path / "suite"), str(tmp_path / "runs"), "--out", str(png),
                           "--frontal-deg", "35"]) == 0
    row = capsys.readouterr().out.splitlines()[1].split()
    assert row[0] == "seq" and float(row[2]) == pytest.approx(2.0)
    assert float(row[4]) == pytest.approx(8.0)
    assert png.stat().st_size > 1000
    assert yaw_error.main([str(tmp_path / "suite"), str(tmp_path / "nothing")]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_error_budget_splits_turned_frames_sides_and_limbs(tmp_path, capsys):
    """Two seeds of one turning sequence: seed 0 off by 2 px everywhere, seed 1 exact but for
    its arms given the wrong sides on the turned frames. Each share is worked by hand: the
    turned frames' and the limbs' shares sum to the mean, and with the arms' sides free seed 1
    is exact."""
    from torchtrack.skeleton import JOINT_INDEX, SIDE_SWAP

    F = 10
    turn = np.radians(np.linspace(0, 90, F))
    j3 = np.random.default_rng(1).normal(size=(F, 16, 3)) * 0.3 + np.array([0, 0, 4.0])
    for name, side in (("r_shoulder", -1), ("l_shoulder", 1)):
        j3[:, JOINT_INDEX[name], 0] = side * 0.2 * np.cos(turn)
        j3[:, JOINT_INDEX[name], 2] = 4.0 + side * 0.2 * np.sin(turn)
    j2 = j3[..., :2] / j3[..., 2:] * 800 + 320
    write_results(tmp_path / "suite" / "seq" / "gt", j2, j3)
    turned = np.degrees(turn) >= 35                                  # frames 4-9
    write_results(tmp_path / "runs" / "seed0" / "seq", j2 + np.array([2.0, 0.0]))
    arms = error_budget.GROUPS["arms"]
    wrong = j2.copy()
    wrong[np.ix_(turned, arms)] = j2[turned][:, [SIDE_SWAP[j] for j in arms]]
    write_results(tmp_path / "runs" / "seed1" / "seq", wrong)
    arm_err = np.linalg.norm(wrong - j2, axis=-1)                    # (F, 16), 0 off the arms
    png = tmp_path / "budget.png"
    assert error_budget.main([str(tmp_path / "suite"), str(tmp_path / "runs"), "--seeds", "0",
                              "1", "--frontal-deg", "35", "--out", str(png)]) == 0
    name, runs, *row = capsys.readouterr().out.splitlines()[1].split()
    assert (name, runs) == ("seq", "2")
    mean, share, adds, frontal, free, pairs, torso, arm, legs = row
    seed1 = arm_err.mean()
    assert float(mean) == pytest.approx((2.0 + seed1) / 2, abs=0.006)
    assert share == "60%"
    assert float(adds) == pytest.approx((2.0 * 0.6 + seed1) / 2, abs=0.006)
    assert float(frontal) == pytest.approx(1.0, abs=0.006)           # (2 + 0) / 2
    assert float(pairs) == pytest.approx(1.0, abs=0.006)             # seed 1 exact, arms free
    assert float(free) <= float(mean) + 0.006
    assert float(torso) + float(arm) + float(legs) == pytest.approx(float(mean), abs=0.02)
    assert float(arm) == pytest.approx((2.0 * len(arms) / 16 + seed1) / 2, abs=0.006)
    assert png.stat().st_size > 1000
    # One folder of results per sequence (no seedN) reads as one run.
    assert error_budget.main([str(tmp_path / "suite"), str(tmp_path / "runs" / "seed0")]) == 0
    assert capsys.readouterr().out.splitlines()[1].split()[1:3] == ["1", "2.00"]
    for bad in (["nope"], ["runs", "--seeds", "7"], ["suite"]):
        assert error_budget.main([str(tmp_path / "suite"), str(tmp_path / bad[0])] + bad[1:]) == 2
        assert capsys.readouterr().err.count("\n") == 1


def test_depth_signs_tells_flat_bones_from_wrong_signs(tmp_path, capsys):
    """One forearm leaning half its length towards the camera in frames 0-9 of the truth
    (flat in 10-11); the run leans it the right way in 0-3, the wrong way in 4-5, draws it
    flat in 6-9 and leans it in 10-11 (not counted: the truth is flat there)."""
    from torchtrack.skeleton import JOINT_INDEX, SEGMENTS

    F, length = 12, 0.25
    wrist, elbow = JOINT_INDEX["r_wrist"], JOINT_INDEX["r_elbow"]
    base = np.zeros((16, 3)) + np.array([0, 0, 4.0])
    base[:, 1] = np.arange(16) * 0.1              # distinct joints, all the other bones flat

    def pose(lean):                                # the forearm leaning ``lean`` of its length
        p = base.copy()
        p[wrist] = p[elbow] + length * np.array([np.sqrt(1 - lean ** 2), 0, lean])
        return p
    gt = np.stack([pose(0.5)] * 10 + [pose(0.0)] * 2)
    run = np.stack([pose(0.5)] * 4 + [pose(-0.5)] * 2 + [pose(0.0)] * 4 + [pose(0.3)] * 2)
    to2d = lambda j3: j3[..., :2] / j3[..., 2:] * 800 + 320       # noqa: E731
    write_results(tmp_path / "seq" / "gt", to2d(gt), gt)
    write_results(tmp_path / "run", to2d(run), run)
    table = depth_signs.depth_signs(tmp_path / "seq", tmp_path / "run")
    seg = SEGMENTS.index("r_wrist")
    for name in ("r_wrist", "limbs", "all"):
        row = table[name]
        assert row["leaning_frames"] == 10
        assert row["flat"] == pytest.approx(0.4)
        assert row["sign_right"] == pytest.approx(4 / 6)
        assert row["all_right"] == pytest.approx(0.4)
        assert row["flips"] == 1                  # + to - at frame 4; flat frames break runs
    assert table["r_elbow"]["leaning_frames"] == 0 and table["r_elbow"]["flat"] is None
    assert seg in depth_signs.LIMBS and table["all"]["frames"] == F
    # A stricter lean drops the frames: the truth leans 0.5, not more.
    assert depth_signs.depth_signs(tmp_path / "seq", tmp_path / "run",
                                   lean=0.6)["r_wrist"]["leaning_frames"] == 0
    assert depth_signs.main([str(tmp_path / "seq"), str(tmp_path / "run")]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == ["segment", "leaning", "flat", "sign", "ok", "all", "ok", "flips"]
    assert lines[-1].split()[:5] == ["all", "10", "0.40", "0.67", "0.40"]
    assert depth_signs.main([str(tmp_path / "seq"), str(tmp_path / "none")]) == 2
    assert depth_signs.main([str(tmp_path / "seq"), str(tmp_path / "run"), "--lean", "2"]) == 2
    assert capsys.readouterr().err.count("\n") == 2


def test_run_suite_tracker_lists(tmp_path, capsys):
    assert run_suite.tracker_list("all") == ["3d", "2d", "mediapipe"]
    assert run_suite.tracker_list("mediapipe,both,2d") == ["mediapipe", "3d", "2d"]
    suite = make_suite(tmp_path / "suite", names=("walk",), F=4, video=False)
    out = tmp_path / "runs"
    gt = read_results(suite / "walk" / "gt")
    write_results(out / "2d" / "walk", gt.joints2d)
    write_results(out / "mediapipe" / "walk", gt.joints2d + np.array([3.0, 4.0]))
    assert run_suite.main([str(suite), "--tracker", "2d,mediapipe", "--out", str(out),
                           "--eval-only", "--no-plots"]) == 0
    row = json.loads((out / "table.json").read_text())["rows"][0]
    assert row["2d"]["err2d_mean_px"] == 0
    assert row["mediapipe"]["err2d_mean_px"] == pytest.approx(5, abs=1e-4)
    assert "mean px mediapipe" in capsys.readouterr().out
    # Labelled with the sides exchanged, the joints are found as well with --free-sides.
    from torchtrack.skeleton import SIDE_SWAP
    write_results(out / "mediapipe" / "walk", gt.joints2d[:, list(SIDE_SWAP)] + [3.0, 4.0])
    assert run_suite.main([str(suite), "--tracker", "mediapipe", "--out", str(out),
                           "--eval-only", "--no-plots", "--free-sides"]) == 0
    free = json.loads((out / "table_free_sides.json").read_text())["rows"][0]["mediapipe"]
    assert free["err2d_mean_px"] == pytest.approx(5, abs=1e-4)
    assert (out / "mediapipe" / "walk" / "eval_free_sides.json").exists()
    assert json.loads((out / "table.json").read_text())["rows"][0]["2d"]["err2d_mean_px"] == 0
    assert run_suite.main([str(suite), "--tracker", "3d,openpose", "--out", str(out)]) == 2
    assert "'openpose' is not one of 3d, 2d, mediapipe, both, all" in capsys.readouterr().err


def test_probe_truth_summary_closed_form():
    """``summarise`` keeps each frame's first row and compares the truth's better root with
    the best other candidate; errors are the tracked and the offered positions' distances; the
    match's terms are compared over the missed frames only."""
    truth = np.zeros((5, 16, 2))
    truth[2, 6] = (6.0, 8.0)
    tracked = np.zeros((5, 16, 2))
    tracked[1, 6] = (3.0, 4.0)                                  # 5 px off at frame 1
    tracked[2, 6] = (6.0, 8.0)                                  # on the truth at frame 2
    rows = np.array([
        # frame joint parent  u  v  m_near m_far t_near t_far best u v best_m best_t, then
        # motion, length, depth, then hist, layout, coverage, foreground, edge, explains: the
        # truth's, the best's
        [1, 6, 1, 1, 0.0, 0.0, 0.5, 0.7, 0.1, 0.3, 30, 40, 0.6, 0.4,
         0.3, 0.1, 0.0, 0.0, 0.1, 0.0,
         0.5, 0.9, 0.2, 0.4, 1.0, 1.0, 0.9, 0.5, 0.1, 0.1, 0.3, 0.1],  # missed (50 px)
        [1, 6, 1, 1, 9.0, 9.0, 0.0, 0.0, 0.0, 0.0, 0, 0, 0.9, 0.9,
         0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
         9.0, 0.0, 9.0, 0.0, 9.0, 0.0, 9.0, 0.0, 9.0, 0.0, 9.0, 0.0],  # a later pass: ignored
        [2, 6, 1, 1, 6.0, 8.0, 0.2, 0.1, 0.5, 0.2, 6, 8, 0.4, 0.2,
         0.0, 0.1, 0.0, 0.3, 0.0, 0.0,
         9.0, 0.0, 9.0, 0.0, 9.0, 0.0, 9.0, 0.0, 9.0, 0.0, 9.0, 0.0],  # found (0 px): not a term's
        [3, 6, 1, 1, 0.0, 10., 0.2, 0.3, 0.1, 0.0, 0, 12, 0.5, 0.3,
         0.2, 0.2, 0.1, 0.0, 0.0, 0.0,
         0.7, 0.7, 0.6, 0.2, 0.8, 1.0, 0.5, 0.7, 0.3, 0.1, 0.2, 0.6],  # missed (12 px)
        [4, 6, 30, 1, 0.0, 10., 0.2, 0.3, 0.1, 0.0, 0, 12, 0.5, 0.3,
         0.2, 0.2, 0.1, 0.0, 0.0, 0.0,
         0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0]])  # missed, parent 30 px off
    r = probe_truth.summarise(rows[:4], truth[:4], tracked[:4])[6]
    assert r["frames"] == 3 and r["missed"] == pytest.approx(2 / 3)
    assert r["err"] == pytest.approx(5 / 3) and r["err_truth"] == pytest.approx(10 / 3)
    assert r["match_ge"] == pytest.approx(0.5) and r["match_gap"] == pytest.approx(-0.05)
    assert r["total_ge"] == pytest.approx(1 / 3) and r["total_gap"] == pytest.approx(0.0)
    # The priors' cost to the truth's better root beyond the best's: frame 1 (0.7 - 0.3) -
    # (0.6 - 0.4) = 0.2, frame 2 (0.2 - 0.5) - (0.4 - 0.2) = -0.5, frame 3 0.1 - 0.2 = -0.1;
    # of it the motion prior's 0.2, -0.1, 0.0, the foreshortening's 0, -0.3, 0.1, the
    # depth's 0.1, 0, 0.
    assert r["motion"] == pytest.approx(0.1 / 3) and r["length"] == pytest.approx(-0.2 / 3)
    assert r["depth"] == pytest.approx(0.1 / 3)
    assert r["other"] == pytest.approx(-0.4 / 3 - 0.1 / 3 + 0.2 / 3 - 0.1 / 3)
    # The match's terms over the missed frames 1 and 3 (their parent 1.4 px from its truth):
    # the truth's minus the best's. Frame 4's parent (the right elbow) lies 30 px off: its
    # terms do not count, it adds to the share of missed frames with the parent off.
    assert r["parent_off"] == 0.0
    full = probe_truth.summarise(rows, truth, tracked)[6]
    assert full["parent_off"] == pytest.approx(1 / 3)
    for terms in (r["terms"], full["terms"]):
        assert terms == pytest.approx({"hist": -0.2, "layout": 0.1, "coverage": -0.1,
                                       "foreground": 0.1, "edge": 0.1, "explains": -0.1})


def test_probe_truth_bad_input_exits_2(tmp_path, capsys):
    assert probe_truth.main([str(tmp_path / "none"), str(tmp_path / "out"),
                             "--joints", "r_wrist"]) == 2
    assert "not a sequence folder" in capsys.readouterr().err
    assert probe_truth.main([str(tmp_path), str(tmp_path / "out"), "--joints", "wrist"]) == 2
    assert "--joints takes names of" in capsys.readouterr().err
    assert probe_truth.main([str(tmp_path), str(tmp_path / "out"), "--joints", "pelvis"]) == 2
    assert "cannot be probed" in capsys.readouterr().err
    with pytest.raises(SystemExit) as stop:         # argparse: one mode or the other
        probe_truth.main([str(tmp_path), str(tmp_path / "out"), "--joints", "r_wrist",
                          "--score-only", "--force"])
    assert stop.value.code == 2 and "not allowed with" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
