"""tools/report.py: the page is written, parses, embeds its pictures and finds its videos."""
from __future__ import annotations

import base64
from html.parser import HTMLParser
from pathlib import Path

import cv2
import numpy as np
import pytest
from test_export import write_synthetic_results

from torchtrack.results import ResultsWriter, read_results
from torchtrack.views import view3d, write_overlay

TOOL = Path(__file__).resolve().parents[1] / "tools" / "report.py"


class _Refs(HTMLParser):
    def __init__(self):
        super().__init__()
        self.refs, self.tags, self.ids = [], [], set()

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self.tags.append(tag)
        if "id" in a:
            self.ids.add(a["id"])
        for key in ("src", "href", "poster"):
            if a.get(key):
                self.refs.append((tag, key, a[key]))


def _tool():
    import importlib.util
    spec = importlib.util.spec_from_file_location("report_tool", TOOL)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    write_synthetic_results(root / "seq" / "gt", frames=16, lost=False, video=True)
    res = root / "res"
    write_synthetic_results(res, frames=16, lost=True)
    r = read_results(res)
    with ResultsWriter(res) as w:   # a prediction a few pixels off the truth
        for i, f in enumerate(r.frames):
            w.write(f, r.joints2d[i] + 3.0, r.joints3d[i], r.angles_deg[i], r.scores[i])
    # the overlay and 3D view as the tracker leaves them; the page draws the missing curves
    write_overlay(root / "seq" / "video.mp4", res, res / "overlay.mp4")
    view3d(res, res / "view3d.mp4")
    return root


def test_report_page_is_self_contained(run_folder, tmp_path, capfd):
    out = tmp_path / "pages" / "run.html"
    assert _tool().main([str(run_folder / "res"), "--gt", str(run_folder / "seq"),
                         "--out", str(out)]) == 0
    assert capfd.readouterr().err == ""
    text = out.read_text()
    p = _Refs()
    p.feed(text)
    assert {"html", "body", "video", "img", "table"} <= set(p.tags)
    assert {"overlay", "error-summary"} <= p.ids
    images = 0
    for tag, key, ref in p.refs:
        assert not ref.startswith(("http:", "https:", "//")), ref      # no network
        if ref.startswith("data:"):
            data = base64.b64decode(ref.split(",", 1)[1])
            img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
            assert img is not None and img.size > 0
            images += 1
        else:
            target = (out.parent / ref).resolve()
            assert target.exists(), ref                                 # relative, beside it
            if target.suffix in (".mp4", ".webm"):
                cap = cv2.VideoCapture(str(target))
                ok, frame = cap.read()
                assert ok and frame.shape == (480, 640, 3)
    # overlay poster + 3D contact sheet + angles + scores + error plot
    assert images >= 5
    sources = [ref for tag, _, ref in p.refs if tag == "source"]
    assert any(s.endswith("overlay.webm") for s in sources)
    assert any(s.endswith("overlay.mp4") for s in sources)
    assert "PCK" in text and "2D error" in text and "bone lengths" in text.lower()
    assert {"angles.png", "scores.png"} <= {q.name for q in (out.parent / "run_files").iterdir()}


def test_report_without_pictures_or_gt_and_errors(tmp_path, capsys):
    report = _tool()
    write_synthetic_results(tmp_path / "bare", frames=6, lost=False)
    for name in ("angles.csv", "scores.csv", "track.json"):
        (tmp_path / "bare" / name).unlink()
    assert report.main([str(tmp_path / "bare")]) == 0
    text = (tmp_path / "bare" / "report.html").read_text()
    assert "No overlay.mp4" in text and "error-summary" not in text
    assert "No angles.csv" in text and "No scores.csv" in text and "No track.json" in text
    assert (tmp_path / "bare" / "report_files" / "view3d_still.png").exists()
    capsys.readouterr()
    assert report.main([str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1
    assert report.main([str(tmp_path / "bare"), "--gt", str(tmp_path / "nowhere")]) == 2
    assert "gt/" in capsys.readouterr().err
