"""The first-frame annotation tool's local web server (``tools/annotate.py``).

It serves the page in ``torchtrack/web/`` (no network, no CDN), the video's frames as PNG,
and a small JSON API; saving validates with :func:`torchtrack.annotation.parse_init` and
writes INIT.json with :func:`torchtrack.annotation.save_init`. The server binds to
127.0.0.1 only.

Endpoints:

* ``GET /`` the page; ``GET /app.js``, ``/app.css`` its script and style.
* ``GET /api/state``: video size and frame count, the skeleton (joints, parents, sides,
  segments, width fractions), the starting INIT dict (``init``), where it came from
  (``guess``: ``file``, ``auto-init`` or ``template``), the template pose and the output path.
* ``GET /frame/K.png``: frame K.
* ``POST /api/check`` (body: an INIT dict): ``{"ok": true, "warnings": [...]}`` or, status 400,
  ``{"ok": false, "error": "one line"}``.
* ``POST /api/save``: the same check, then writes the file: ``{"ok": true, "path", "warnings"}``.
* ``GET /api/autoinit?frame=K``: the auto-initialiser's INIT dict for frame K, or an error.

Convention: pixels follow INTERFACE.md, the centre of pixel (i, j) is (u, v) = (i, j); the page
draws the frame from (-0.5, -0.5) to (W - 0.5, H - 0.5) so that its coordinates are these.
"""
from __future__ import annotations

import json
import os
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from urllib.parse import parse_qs, urlparse

import cv2
import numpy as np

from .errors import UserError
from .skeleton import (ANKLE_HEIGHT_FRACTION, BONE_FRACTIONS, JOINTS, PARENTS, REST_AXIS,
                       REST_SIGN, SEGMENTS, SIDE_OF_JOINT, WIDTH_FRACTIONS)
from .video import VideoReader

HOST = "127.0.0.1"
CALIBRATION_JOINTS = ("neck", "r_shoulder", "r_elbow", "r_wrist")
TEMPLATE_HEIGHT_FRACTION = 0.70
_STATIC = {"/": ("index.html", "text/html; charset=utf-8"),
           "/index.html": ("index.html", "text/html; charset=utf-8"),
           "/app.js": ("app.js", "text/javascript; charset=utf-8"),
           "/app.css": ("app.css", "text/css; charset=utf-8")}
_MAX_BODY = 1 << 20


def rest_pose_2d() -> np.ndarray:
    """The rest pose on the image, in body heights, relative to the pelvis.

    Returns:
        ``(16, 2)``: (u, v) offsets from the pelvis in units of standing height (v down),
        built from ``BONE_FRACTIONS`` and the rest directions of ``skeleton.py``.
    """
    uv = np.zeros((len(JOINTS), 2))
    for j in range(1, len(JOINTS)):
        s = j - 1
        step = np.zeros(2)
        step[REST_AXIS[s]] = REST_SIGN[s] * BONE_FRACTIONS[s]
        uv[j] = uv[PARENTS[j]] + step
    return uv


def template_init(image_size: tuple[int, int], frame: int = 0) -> dict:
    """A scaled template pose as an INIT dict: the rest pose, centred, 70% of the frame's height.

    The rest pose's extent (head top to ankles) fills ``TEMPLATE_HEIGHT_FRACTION`` of the
    frame's height and its middle sits at the frame's centre. Joints are rounded to 0.1 px.

    Args:
        image_size: ``(W, H)`` in pixels.
        frame: the frame number to write into the dict.
    """
    w, h = image_size
    rest = rest_pose_2d()
    extent = rest[:, 1].max() - rest[:, 1].min()
    scale = TEMPLATE_HEIGHT_FRACTION * h / extent
    middle = 0.5 * (rest.max(axis=0) + rest.min(axis=0))
    centre = np.array([(w - 1) / 2, (h - 1) / 2])
    uv = np.round(centre + scale * (rest - middle), 1)
    return {"frame": int(frame),
            "joints": {n: [float(u), float(v)] for n, (u, v) in zip(JOINTS, uv)}}


class AnnotateApp:
    """What the server serves: one video, the frame to annotate, the starting guess, the output.

    Args:
        video: a video file or image folder (``VideoReader``).
        out_path: where Save writes INIT.json.
        frame: the frame to annotate.
        initial: the starting INIT dict (its ``frame`` wins over ``frame``); None: the template.
        guess: where ``initial`` came from (``file``, ``auto-init``, ``template``).
        note: a line the page shows beside the guess (e.g. why auto-init was not used).
    """

    def __init__(self, video: str | os.PathLike, out_path: str | os.PathLike, frame: int = 0,
                 initial: dict | None = None, guess: str = "template", note: str = ""):
        self.reader = VideoReader(video)
        self.video = Path(video)
        self.out_path = Path(out_path)
        if initial is not None:
            frame = int(initial.get("frame", frame))
        if not 0 <= frame < len(self.reader):
            raise UserError(f"frame {frame} is outside the video (it has {len(self.reader)} "
                            f"frames)")
        self.frame = frame
        self.template = template_init(self.reader.size, frame)
        self.initial = initial if initial is not None else self.template
        self.guess = guess if initial is not None else "template"
        self.note = note
        self._lock = threading.Lock()
        self._png: dict[int, bytes] = {}

    @property
    def image_size(self) -> tuple[int, int]:
        return self.reader.size

    def state(self) -> dict:
        from . import autoinit

        w, h = self.image_size
        return {
            "video": str(self.video), "out": str(self.out_path), "frame": self.frame,
            "frame_count": len(self.reader), "width": w, "height": h,
            "joints": list(JOINTS), "parents": list(PARENTS), "sides": list(SIDE_OF_JOINT),
            "segments": list(SEGMENTS), "width_fractions": list(WIDTH_FRACTIONS),
            "ankle_height_fraction": ANKLE_HEIGHT_FRACTION,
            "calibration_joints": list(CALIBRATION_JOINTS),
            "init": self.initial, "guess": self.guess, "note": self.note,
            "template": self.template, "autoinit_available": autoinit.available(),
        }

    def frame_png(self, index: int) -> bytes:
        """Frame ``index`` encoded as PNG (a few are cached)."""
        with self._lock:
            if index not in self._png:
                ok, buf = cv2.imencode(".png", self.reader.read(index))
                if not ok:
                    raise UserError(f"frame {index} could not be encoded")
                if len(self._png) >= 8:
                    self._png.pop(next(iter(self._png)))
                self._png[index] = buf.tobytes()
            return self._png[index]

    def check(self, data: object) -> list[str]:
        """Validate an INIT dict (``parse_init``); returns its warnings, raises UserError."""
        from .annotation import parse_init

        if not isinstance(data, dict):
            raise UserError("the annotation must be a JSON object")
        return list(parse_init(data, image_size=self.image_size).warnings)

    def save(self, data: object) -> list[str]:
        """Validate and write INIT.json to ``out_path``; returns the warnings."""
        from .annotation import parse_init, save_init

        if not isinstance(data, dict):
            raise UserError("the annotation must be a JSON object")
        annotation = parse_init(data, image_size=self.image_size)
        self.out_path.parent.mkdir(parents=True, exist_ok=True)
        save_init(annotation, self.out_path)
        return list(annotation.warnings)

    def auto_init(self, index: int) -> dict:
        from .autoinit import detect_init

        frame = self.reader.read(index)
        with self._lock:  # MediaPipe's graph is not meant to be shared between threads
            return detect_init(frame, frame=index, strict=False)


class _Handler(BaseHTTPRequestHandler):
    app: AnnotateApp  # set on the subclass by make_server
    server_version = "torchtrack-annotate"

    def log_message(self, format, *args):  # noqa: A002 - keep the terminal for the URL
        pass

    def _send(self, status: int, body: bytes, content_type: str) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(body)

    def _json(self, status: int, obj: dict) -> None:
        self._send(status, json.dumps(obj, allow_nan=False).encode(), "application/json")

    def _error(self, status: int, message: str) -> None:
        self._json(status, {"ok": False, "error": message})

    def do_GET(self):  # noqa: N802 - http.server's name
        url = urlparse(self.path)
        try:
            if url.path in _STATIC:
                name, ctype = _STATIC[url.path]
                body = resources.files("torchtrack").joinpath("web", name).read_bytes()
                self._send(HTTPStatus.OK, body, ctype)
            elif url.path == "/favicon.ico":
                self._send(HTTPStatus.NO_CONTENT, b"", "image/x-icon")
            elif url.path == "/api/state":
                self._json(HTTPStatus.OK, self.app.state())
            elif url.path.startswith("/frame/") and url.path.endswith(".png"):
                stem = url.path[len("/frame/"):-len(".png")]
                if not stem.isdigit():
                    self._error(HTTPStatus.NOT_FOUND, f"no such frame: {stem}")
                    return
                self._send(HTTPStatus.OK, self.app.frame_png(int(stem)), "image/png")
            elif url.path == "/api/autoinit":
                query = parse_qs(url.query)
                index = int(query.get("frame", [self.app.frame])[0])
                self._json(HTTPStatus.OK, {"ok": True, "init": self.app.auto_init(index)})
            else:
                self._error(HTTPStatus.NOT_FOUND, f"not found: {url.path}")
        except (UserError, ValueError) as exc:
            self._error(HTTPStatus.BAD_REQUEST, str(exc).splitlines()[0] if str(exc) else
                        type(exc).__name__)

    def do_POST(self):  # noqa: N802
        url = urlparse(self.path)
        if url.path not in ("/api/check", "/api/save"):
            self._error(HTTPStatus.NOT_FOUND, f"not found: {url.path}")
            return
        length = int(self.headers.get("Content-Length") or 0)
        if length > _MAX_BODY:
            self._error(HTTPStatus.REQUEST_ENTITY_TOO_LARGE, "the annotation is too large")
            return
        try:
            data = json.loads(self.rfile.read(length) or b"null")
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            self._error(HTTPStatus.BAD_REQUEST, f"the annotation is not valid JSON: {exc}")
            return
        try:
            if url.path == "/api/check":
                self._json(HTTPStatus.OK, {"ok": True, "warnings": self.app.check(data)})
            else:
                warnings = self.app.save(data)
                self._json(HTTPStatus.OK, {"ok": True, "path": str(self.app.out_path),
                                           "warnings": warnings})
        except UserError as exc:
            self._error(HTTPStatus.BAD_REQUEST, str(exc))
        except OSError as exc:
            self._error(HTTPStatus.INTERNAL_SERVER_ERROR,
                        f"cannot write {self.app.out_path}: {exc.strerror or exc}")


def make_server(app: AnnotateApp, port: int = 0) -> ThreadingHTTPServer:
    """A server for ``app`` on 127.0.0.1 (``port=0``: a free port; see ``server_address``)."""
    handler = type("AnnotateHandler", (_Handler,), {"app": app})
    try:
        server = ThreadingHTTPServer((HOST, port), handler)
    except OSError as exc:
        raise UserError(f"cannot listen on {HOST}:{port}: {exc.strerror or exc}") from exc
    server.daemon_threads = True
    return server


def url_of(server: ThreadingHTTPServer) -> str:
    host, port = server.server_address[:2]
    return f"http://{host}:{port}/"
