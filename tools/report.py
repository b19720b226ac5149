"""One self-contained HTML page for a results folder.

    python tools/report.py OUTDIR [--gt GT] [--out OUTDIR/report.html]

The page opens from disk with no server and no network. Pictures are embedded as data: URIs;
videos are referenced by relative path: browser-playable WebM copies of ``overlay.mp4`` and
``view3d.mp4`` are written to a folder beside the page (``report_files/``), with the original
``.mp4`` as a second source. With ``--gt`` (a synthetic sequence folder holding ``gt/``, or a
results folder of ground truth) the page adds the error summary, per-joint errors and the
error-over-time plot (``torchtrack.metrics``).
"""
from __future__ import annotations

import argparse
import base64
import contextlib
import html
import io
import json
import math
import os
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from torchtrack import views  # noqa: E402
from torchtrack.errors import UserError  # noqa: E402
from torchtrack.results import Results, read_results  # noqa: E402
from torchtrack.skeleton import JOINTS  # noqa: E402

WEBM_FOURCC = "VP80"

CSS = """
body { font-family: system-ui, sans-serif; margin: 24px auto; max-width: 1220px; color: #222;
       background: #fafafa; }
h1 { font-size: 22px; margin-bottom: 4px; } h2 { font-size: 17px; margin: 26px 0 8px;
     border-bottom: 1px solid #ddd; padding-bottom: 4px; }
.sub { color: #666; margin-top: 0; }
.row { display: flex; gap: 16px; flex-wrap: wrap; align-items: flex-start; }
figure { margin: 0; } figcaption { font-size: 12px; color: #555; margin-top: 4px; }
img, video { max-width: 100%; background: #fff; border: 1px solid #ddd; }
table { border-collapse: collapse; font-size: 13px; background: #fff; }
td, th { border: 1px solid #ddd; padding: 3px 8px; text-align: left; }
th { background: #f0f0f0; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
.key { display: inline-block; width: 12px; height: 12px; vertical-align: middle;
       margin: 0 4px 0 12px; }
.warn { color: #a35a00; } .note { color: #777; font-size: 13px; }
pre { background: #fff; border: 1px solid #ddd; padding: 8px; font-size: 12px; overflow: auto; }
"""


def _esc(x) -> str:
    return html.escape(str(x))


def _data_uri(data: bytes, mime: str) -> str:
    return f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"


def _png_uri(path_or_img) -> str:
    if isinstance(path_or_img, (str, os.PathLike)):
        return _data_uri(Path(path_or_img).read_bytes(), "image/png")
    ok, buf = cv2.imencode(".png", path_or_img)
    if not ok:
        raise UserError("cannot encode a picture for the report")
    return _data_uri(buf.tobytes(), "image/png")


def _jpeg_uri(img: np.ndarray) -> str:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])
    return _data_uri(buf.tobytes(), "image/jpeg") if ok else ""


def _fig_uri(fig) -> str:
    plt = views._pyplot()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    return _data_uri(buf.getvalue(), "image/png")


def _rel(path: Path, page: Path) -> str:
    return Path(os.path.relpath(path.resolve(), page.parent.resolve())).as_posix()


@contextlib.contextmanager
def _quiet_stderr():
    """Hide FFmpeg's note that OpenCV's VP8 tag is remapped (printed on fd 2, harmless)."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def to_webm(src: Path, dst: Path) -> tuple[Path | None, np.ndarray | None]:
    """Copy a video as WebM (VP8), which every browser plays; returns the copy (None if this
    OpenCV cannot write WebM) and a poster frame (the middle one)."""
    cap = cv2.VideoCapture(str(src))
    fps = cap.get(cv2.CAP_PROP_FPS) or 30.0
    count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    writer, poster, i = None, None, 0
    try:
        while True:
            ok, img = cap.read()
            if not ok:
                break
            if writer is None:
                dst.parent.mkdir(parents=True, exist_ok=True)
                with _quiet_stderr():
                    writer = cv2.VideoWriter(str(dst), cv2.VideoWriter_fourcc(*WEBM_FOURCC),
                                             fps, (img.shape[1], img.shape[0]))
                if not writer.isOpened():
                    writer = False
            if writer:
                writer.write(img)
            if poster is None or i == count // 2:
                poster = img
            i += 1
    finally:
        cap.release()
        if writer:
            writer.release()
    return (dst if writer and dst.exists() else None), poster


def _video_block(name: str, mp4: Path, page: Path, assets: Path, caption: str,
                 width: int) -> str:
    webm, poster = to_webm(mp4, assets / f"{mp4.stem}.webm")
    if poster is None:
        return f'<p class="warn">{_esc(mp4.name)} holds no frames.</p>'
    sources = ""
    if webm is not None:
        sources += f'<source src="{_esc(_rel(webm, page))}" type="video/webm">'
    sources += f'<source src="{_esc(_rel(mp4, page))}" type="video/mp4">'
    return (f'<figure><video id="{name}" controls loop muted preload="metadata" width="{width}" '
            f'poster="{_jpeg_uri(poster)}">{sources}</video>'
            f'<figcaption>{caption}</figcaption></figure>')


def _image_block(uri: str, caption: str, width: int | None = None) -> str:
    w = f' width="{width}"' if width else ""
    return (f'<figure><img src="{uri}"{w} alt="{_esc(caption)}">'
            f'<figcaption>{caption}</figcaption></figure>')


def _legend() -> str:
    def key(bgr, text):
        return (f'<span class="key" style="background: rgb({bgr[2]},{bgr[1]},{bgr[0]})"></span>'
                f'{text}')
    return ("<p class='note'>Colours:" + key(views.RIGHT_BGR, "subject's right") +
            key(views.LEFT_BGR, "subject's left") + key(views.CENTRE_BGR, "centre line") +
            " &nbsp; ring = match score below 0.5</p>")


def _fmt(x, digits=1, unit="") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    if isinstance(x, float):
        return f"{x:.{digits}f}{unit}"
    return f"{x}{unit}"


def _meta_table(meta: dict) -> str:
    rows = []
    keys = [("version", "torchtrack version"), ("status", "status"), ("message", "message"),
            ("video", "video"), ("init", "annotation"), ("start", "first frame"),
            ("last_frame", "last frame"), ("frames_tracked", "frames tracked"),
            ("frame_count_video", "frames in the video"), ("video_fps", "video frame rate"),
            ("fps_achieved", "tracking speed (frames/s)"), ("image_size", "image size (px)"),
            ("focal_px", "focal length (px)"), ("focal_source", "focal length from"),
            ("k", "k = 1/f"), ("principal_px", "principal point (px)"),
            ("height_m", "body height (m)"), ("root_scale_m_per_px", "root scale (m/px)"),
            ("device", "device"), ("resumed_from", "resumed from frame")]
    for k, label in keys:
        if k in meta and meta[k] not in (None, ""):
            v = meta[k]
            v = _fmt(v, 4) if isinstance(v, float) else v
            rows.append(f"<tr><th>{_esc(label)}</th><td>{_esc(v)}</td></tr>")
    out = "<table>" + "".join(rows) + "</table>"
    if meta.get("warnings"):
        out += ("<ul>" + "".join(f"<li class='warn'>{_esc(w)}</li>" for w in meta["warnings"]) +
                "</ul>")
    lengths = meta.get("bone_lengths_m")
    if isinstance(lengths, dict):
        out += ("<h3 style='font-size:14px'>Bone lengths (m)</h3><table><tr>" +
                "".join(f"<th>{_esc(k)}</th>" for k in lengths) + "</tr><tr>" +
                "".join(f"<td class='num'>{_fmt(float(v), 3)}</td>" for v in lengths.values()) +
                "</tr></table>")
    if "config" in meta:
        out += ("<details><summary>configuration</summary><pre>" +
                _esc(json.dumps(meta["config"], indent=2)) + "</pre></details>")
    return out


def load_gt(path: str | os.PathLike) -> Results:
    """Ground truth from a synthetic sequence folder (its ``gt/``) or a results folder."""
    path = Path(path)
    if (path / "gt" / "joints2d.csv").exists():
        path = path / "gt"
    if not (path / "joints2d.csv").exists():
        raise UserError(f"{path} is neither a sequence folder with gt/ nor a results folder "
                        f"(no joints2d.csv)")
    return read_results(path)


def _error_plot(ev) -> str:
    plt = views._pyplot()
    err = ev.err2d                                                       # (F, J)
    frames = ev.frame_numbers
    fig, ax = plt.subplots(figsize=(11, 3.6))
    with np.errstate(invalid="ignore"):
        import warnings
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(err, axis=1)
            worst = np.nanmax(err, axis=1)
    for limb, segs in views.LIMBS:
        idx = [JOINTS.index(s) for s in segs]
        side = views.JOINT_BGR[idx[-1]]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            ax.plot(frames, np.nanmean(err[:, idx], 1), color=views._rgb(side), lw=0.9,
                    alpha=0.8, ls="-" if "right" in limb or "torso" in limb else "--",
                    label=limb)
    ax.plot(frames, worst, color="0.6", lw=0.8, label="worst joint")
    ax.plot(frames, mean, color="k", lw=1.8, label="mean over joints")
    ax.axhline(ev.lost_px, color="0.3", ls=":", lw=1, label=f"lost ({ev.lost_px:g} px)")
    missing = ~np.isfinite(err).all(1)
    if missing.any():
        ax.plot(frames[missing], np.zeros(missing.sum()), "|", color="red", ms=10,
                label="missing joint(s)")
    ax.set_xlabel("frame")
    ax.set_ylabel("2D error (px)")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=4, loc="upper left")
    fig.tight_layout()
    return _fig_uri(fig)


def _gt_section(gt_path, res: Results) -> str:
    from torchtrack.metrics import evaluate
    gt = load_gt(gt_path)
    ev = evaluate(gt, res)
    summary = [("frames evaluated", f"{ev.frames} ({ev.first_frame}–{ev.last_frame})"),
               ("2D error, mean / median / p95 (px)",
                f"{_fmt(ev.err2d_mean_px)} / {_fmt(ev.err2d_median_px)} / {_fmt(ev.err2d_p95_px)}"),
               (f"PCK @ {ev.pck_px:g} px", _fmt(100 * ev.pck, 1, " %")),
               (f"lost frames (mean error > {ev.lost_px:g} px or a joint missing)",
                _fmt(100 * ev.lost, 1, " %")),
               ("missing joints", _fmt(100 * ev.missing, 1, " %")),
               ("2D acceleration error (px/frame²)", _fmt(ev.accel2d_px, 2))]
    if ev.mpjpe_mm is not None:
        summary += [("MPJPE, pelvis-aligned (mm)", _fmt(ev.mpjpe_mm)),
                    ("PA-MPJPE (mm)", _fmt(ev.pa_mpjpe_mm)),
                    ("3D acceleration error (mm/frame²)", _fmt(ev.accel3d_mm, 2))]
    out = ["<table id='error-summary'>"] + [
        f"<tr><th>{_esc(k)}</th><td class='num'>{_esc(v)}</td></tr>" for k, v in summary]
    out.append("</table>")
    out.append(_image_block(_error_plot(ev), "2D error over time (pixels): mean over the "
                            "joints, each limb, the worst joint", 1100))
    head = ["joint", "mean px", "median px", "p95 px", "PCK", "missing"]
    if ev.mpjpe_mm is not None:
        head += ["MPJPE mm", "PA-MPJPE mm"]
    out.append("<details open><summary>per joint</summary><table><tr>" +
               "".join(f"<th>{h}</th>" for h in head) + "</tr>")
    for name, s in ev.per_joint.items():
        cells = [_fmt(s.err2d_mean_px), _fmt(s.err2d_median_px), _fmt(s.err2d_p95_px),
                 _fmt(100 * s.pck, 0, " %"), _fmt(100 * s.missing, 0, " %")]
        if ev.mpjpe_mm is not None:
            cells += [_fmt(s.mpjpe_mm), _fmt(s.pa_mpjpe_mm)]
        out.append(f"<tr><th>{_esc(name)}</th>" +
                   "".join(f"<td class='num'>{c}</td>" for c in cells) + "</tr>")
    out.append("</table></details>")
    return f"<p class='sub'>ground truth: {_esc(gt_path)}</p>" + "".join(out)


def build_report(outdir: str | os.PathLike, out: str | os.PathLike | None = None,
                 gt: str | os.PathLike | None = None) -> Path:
    """Write the report page (default ``OUTDIR/report.html``); returns its path."""
    outdir = Path(outdir)
    res = read_results(outdir)
    page = Path(out) if out is not None else outdir / "report.html"
    page.parent.mkdir(parents=True, exist_ok=True)
    assets = page.parent / f"{page.stem}_files"
    meta = views._read_meta(outdir)
    n = len(res.frames)
    title = f"torchtrack run: {outdir.name}"
    body = [f"<h1>{_esc(title)}</h1>",
            f"<p class='sub'>{_esc(outdir.resolve())} — {n} frames "
            f"({int(res.frames.min()) if n else '–'}–{int(res.frames.max()) if n else '–'})</p>"]

    body.append("<h2>Tracked skeleton, in the image and in 3D</h2>" + _legend())
    row = []
    if (outdir / "overlay.mp4").exists():
        row.append(_video_block("overlay", outdir / "overlay.mp4", page, assets,
                                "overlay.mp4: the tracked 2D joints on the video", 480))
    else:
        row.append("<p class='note'>No overlay.mp4 in the results folder (the tracker writes "
                   "it when it has the video).</p>")
    if res.joints3d is not None and np.isfinite(res.joints3d).all(-1).any():
        turned = "from the front (as the camera saw it) and turned 45° about the vertical axis"
        if (outdir / "view3d.mp4").exists():
            row.append(_video_block("view3d", outdir / "view3d.mp4", page, assets,
                                    f"view3d.mp4: the recovered 3D skeleton {turned}", 720))
        else:
            sheet = outdir / "view3d.png"
            if not sheet.exists():
                sheet = views.still3d(res, int(res.frames[n // 2]), assets / "view3d_still.png")
            row.append(_image_block(_png_uri(sheet), f"{sheet.name}: the recovered 3D "
                                    f"skeleton {turned}", 720))
    else:
        row.append("<p class='note'>No 3D joints (joints3d.csv) in the results folder.</p>")
    body.append("<div class='row'>" + "".join(row) + "</div>")

    body.append("<h2>Joint angles</h2>")
    if res.angles_deg is not None:
        p = outdir / "angles.png"
        if not p.exists():
            p = views.plot_angles(res, assets / "angles.png")
        body.append(_image_block(_png_uri(p), "Each segment's Euler angles relative to its "
                                 "parent (solid z, dashed x or y; the twist is 0)", 1100))
    else:
        body.append("<p class='note'>No angles.csv.</p>")

    body.append("<h2>Match scores</h2>")
    if res.scores is not None:
        p = outdir / "scores.png"
        if not p.exists():
            p = views.plot_scores(res, assets / "scores.png")
        body.append(_image_block(_png_uri(p), "Each joint's match score over time", 1100))
    else:
        body.append("<p class='note'>No scores.csv.</p>")

    if gt is not None:
        body.append("<h2>Error against ground truth</h2>" + _gt_section(gt, res))

    body.append("<h2>Run</h2>" + (_meta_table(meta) if meta else
                                  "<p class='note'>No track.json in the results folder.</p>"))
    if (outdir / "motion.bvh").exists():
        body.append(f"<p>Motion as BVH: <a href='{_esc(_rel(outdir / 'motion.bvh', page))}'>"
                    f"motion.bvh</a></p>")
    doc = ("<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'>"
           f"<title>{_esc(title)}</title><style>{CSS}</style></head><body>\n" +
           "\n".join(body) + "\n</body></html>\n")
    page.write_text(doc, encoding="utf-8")
    return page


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Write a self-contained HTML report of a "
                                             "results folder.")
    ap.add_argument("outdir", help="the results folder")
    ap.add_argument("--gt", default=None, help="ground truth: a sequence folder with gt/, or a "
                                               "results folder")
    ap.add_argument("--out", default=None, help="the page to write (default OUTDIR/report.html)")
    args = ap.parse_args(argv)
    try:
        page = build_report(args.outdir, args.out, args.gt)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(page)
    return 0


if __name__ == "__main__":
    sys.exit(main())
