"""The annotation server's endpoints (no browser), the template pose and the command line."""
from __future__ import annotations

import json
import subprocess
import sys
import threading
import urllib.error
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest

from torchtrack.annotate_app import (AnnotateApp, make_server, rest_pose_2d, template_init,
                                     url_of)
from torchtrack.skeleton import BONE_FRACTIONS, JOINTS, PARENTS

ROOT = Path(__file__).resolve().parents[1]
W, H = 160, 120


def make_video(folder: Path, frames: int = 3) -> Path:
    """A folder of ``frames`` small PNG frames, each a different grey."""
    folder.mkdir(parents=True, exist_ok=True)
    for k in range(frames):
        img = np.full((H, W, 3), 40 + 60 * k, np.uint8)
        cv2.rectangle(img, (70, 20), (90, 100), (0, 0, 200), -1)
        cv2.imwrite(str(folder / f"{k:03d}.png"), img)
    return folder


@pytest.fixture
def server(tmp_path):
    app = AnnotateApp(make_video(tmp_path / "video"), tmp_path / "out" / "INIT.json", frame=1)
    srv = make_server(app, 0)
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    yield app, url_of(srv)
    srv.shutdown()
    srv.server_close()


def get(url: str) -> tuple[int, bytes, str]:
    try:
        with urllib.request.urlopen(url, timeout=10) as r:
            return r.status, r.read(), r.headers.get("Content-Type", "")
    except urllib.error.HTTPError as e:
        return e.code, e.read(), e.headers.get("Content-Type", "")


def post(url: str, body: object, raw: bytes | None = None) -> tuple[int, dict]:
    data = raw if raw is not None else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, method="POST",
                                 headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


def test_rest_pose_matches_bone_lengths():
    uv = rest_pose_2d()
    for j in range(1, len(JOINTS)):
        assert np.linalg.norm(uv[j] - uv[PARENTS[j]]) == pytest.approx(BONE_FRACTIONS[j - 1])
    assert uv[JOINTS.index("head"), 1] < uv[JOINTS.index("neck"), 1] < 0  # up is -v
    assert uv[JOINTS.index("r_shoulder"), 0] < 0 < uv[JOINTS.index("l_shoulder"), 0]


def test_template_fills_70_percent_of_the_height_at_the_centre():
    init = template_init((640, 480), frame=5)
    uv = np.array([init["joints"][n] for n in JOINTS])
    assert init["frame"] == 5 and list(init["joints"]) == list(JOINTS)
    assert np.ptp(uv[:, 1]) == pytest.approx(0.7 * 480, abs=0.2)
    mid = (uv.max(0) + uv.min(0)) / 2
    np.testing.assert_allclose(mid, [319.5, 239.5], atol=0.2)


def test_template_is_a_valid_rest_pose():
    annotation = pytest.importorskip("torchtrack.annotation")
    init = template_init((640, 480))
    parsed = annotation.parse_init(init, image_size=(640, 480))
    assert not [w for w in parsed.warnings if "rest" in w.lower()]


def test_static_files_and_state(server):
    app, url = server
    status, body, ctype = get(url)
    assert status == 200 and ctype.startswith("text/html") and b"app.js" in body
    for name, kind in (("app.js", "javascript"), ("app.css", "css")):
        status, body, ctype = get(url + name)
        assert status == 200 and kind in ctype and body
    status, body, ctype = get(url + "api/state")
    state = json.loads(body)
    assert status == 200 and ctype == "application/json"
    assert (state["width"], state["height"], state["frame_count"], state["frame"]) == (W, H, 3, 1)
    assert state["joints"] == list(JOINTS) and state["guess"] == "template"
    assert state["init"] == template_init((W, H), 1)
    assert state["calibration_joints"] == ["neck", "r_shoulder", "r_elbow", "r_wrist"]


def test_frame_png(server):
    _, url = server
    status, body, ctype = get(url + "frame/2.png")
    assert status == 200 and ctype == "image/png"
    img = cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (H, W, 3) and img[0, 0, 0] == 160
    status, body, _ = get(url + "frame/3.png")
    assert status == 400 and "outside the video" in json.loads(body)["error"]
    assert get(url + "frame/x.png")[0] == 404
    assert get(url + "nothing")[0] == 404
    assert get(url + "../pyproject.toml")[0] == 404


def test_bad_requests(server):
    _, url = server
    status, reply = post(url + "api/save", None, raw=b"{not json")
    assert status == 400 and not reply["ok"] and "not valid JSON" in reply["error"]
    status, reply = post(url + "api/elsewhere", {})
    assert status == 404


def test_save_writes_a_valid_init(server):
    annotation = pytest.importorskip("torchtrack.annotation")
    app, url = server
    init = template_init((W, H), 1)
    init["joints"]["r_wrist"] = [init["joints"]["r_wrist"][0] - 1.5, init["joints"]["r_wrist"][1]]
    init["widths_px"] = {"spine": 21}
    init["height_m"] = 1.8
    status, reply = post(url + "api/check", init)
    assert status == 200 and reply["ok"] and not app.out_path.exists()
    status, reply = post(url + "api/save", init)
    assert status == 200 and reply["ok"] and reply["path"] == str(app.out_path)
    saved = json.loads(app.out_path.read_text())
    assert saved["frame"] == 1
    for n in JOINTS:
        np.testing.assert_allclose(saved["joints"][n], init["joints"][n], atol=1e-6)
    assert saved["widths_px"]["spine"] == 21 and saved["height_m"] == 1.8
    annotation.parse_init(saved, image_size=(W, H))


def test_save_refuses_a_missing_joint(server):
    pytest.importorskip("torchtrack.annotation")
    app, url = server
    init = template_init((W, H), 1)
    del init["joints"]["l_knee"]
    status, reply = post(url + "api/save", init)
    assert status == 400 and not reply["ok"] and "l_knee" in reply["error"]
    assert "\n" not in reply["error"] and not app.out_path.exists()
    status, reply = post(url + "api/check", [1, 2])
    assert status == 400 and not reply["ok"]


def test_autoinit_endpoint_without_mediapipe(server, monkeypatch):
    from torchtrack import autoinit

    app, url = server
    monkeypatch.setattr(autoinit, "_load_pose_module",
                        lambda: (_ for _ in ()).throw(autoinit.UserError(autoinit.INSTALL_HINT)))
    status, body, _ = get(url + "api/autoinit?frame=0")
    reply = json.loads(body)
    assert status == 400 and "torchtrack[autoinit]" in reply["error"]


def test_app_refuses_a_frame_outside_the_video(tmp_path):
    from torchtrack.errors import UserError

    with pytest.raises(UserError, match="outside the video"):
        AnnotateApp(make_video(tmp_path / "v", 2), tmp_path / "INIT.json", frame=2)


def test_command_line_user_errors(tmp_path, capsys):
    tool = _load_tool()
    assert tool.main([str(tmp_path / "missing.mp4"), "--no-browser"]) == 2
    assert capsys.readouterr().err.splitlines() == [
        f"annotate: video not found: {tmp_path / 'missing.mp4'}"]
    video = make_video(tmp_path / "video")
    assert tool.main([str(video), "--frame", "7", "--no-browser"]) == 2
    assert capsys.readouterr().err.splitlines() == [
        "annotate: --frame 7 is outside the video (it has 3 frames)"]


def _load_tool():
    import importlib.util

    spec = importlib.util.spec_from_file_location("annotate_tool", ROOT / "tools" / "annotate.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_starting_guess_order(tmp_path, monkeypatch):
    pytest.importorskip("torchtrack.annotation")
    from torchtrack import autoinit
    from torchtrack.video import VideoReader

    tool = _load_tool()
    reader = VideoReader(make_video(tmp_path / "video"))
    out = tmp_path / "INIT.json"
    monkeypatch.setattr(autoinit, "_load_pose_module",
                        lambda: (_ for _ in ()).throw(autoinit.UserError(autoinit.INSTALL_HINT)))
    initial, guess, note = tool.starting_guess(reader, 0, out, auto_init=True)
    assert (initial, guess) == (None, "template") and "torchtrack[autoinit]" in note
    saved = template_init((W, H), 2)
    out.write_text(json.dumps(saved))
    assert tool.starting_guess(reader, 0, out, auto_init=True)[:2] == (saved, "file")
    out.write_text("{broken")
    initial, guess, note = tool.starting_guess(reader, 0, out, auto_init=False)
    assert guess == "template" and str(out) in note


@pytest.mark.slow
def test_command_line_serves_the_page(tmp_path):
    video = make_video(tmp_path / "video")
    proc = subprocess.Popen([sys.executable, str(ROOT / "tools" / "annotate.py"), str(video),
                             "--frame", "2", "--out", str(tmp_path / "INIT.json"), "--no-browser"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert line.startswith("annotate: open http://127.0.0.1:"), line
        url = line.split()[2]
        status, body, _ = get(url + "api/state")
        assert status == 200 and json.loads(body)["frame"] == 2
    finally:
        proc.terminate()
        proc.wait(timeout=30)
        proc.stdout.close()
        proc.stderr.close()
