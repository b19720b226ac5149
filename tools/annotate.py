"""Mark the 16 joints of a video's first frame in a browser and save INIT.json.

    python tools/annotate.py VIDEO [--frame K] [--out INIT.json] [--port P] [--no-browser]
                             [--auto-init]

Serves a local page (127.0.0.1 only) showing frame K with the joints as draggable handles,
segment widths, zoom, optional height, focal length and calibration frame. Save validates the
annotation and writes INIT.json (INTERFACE.md). The handles start from, in this order: the
file at --out if it exists and is valid, the auto-initialiser with --auto-init (MediaPipe;
``pip install 'torchtrack[autoinit]'``), or a template pose scaled to the frame.
Stop the server with Ctrl-C. Exit status 2 with a one-line message on a user error.
"""
from __future__ import annotations

import argparse
import json
import sys
import webbrowser
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from torchtrack.errors import UserError  # noqa: E402


def starting_guess(reader, frame: int, out: Path, auto_init: bool) -> tuple[dict | None, str, str]:
    """``(initial INIT dict or None, guess source, note)`` for the page (see the docstring)."""
    note = ""
    if out.exists():
        try:
            from torchtrack.annotation import parse_init

            data = json.loads(out.read_text())
            parse_init(data, image_size=reader.size)
            return data, "file", ""
        except (UserError, ValueError, OSError) as exc:
            note = f"{out} not used ({str(exc).splitlines()[0] if str(exc) else exc})"
            print(f"annotate: {note}", file=sys.stderr)
    if auto_init:
        from torchtrack.autoinit import detect_init

        try:
            return detect_init(reader.read(frame), frame=frame, strict=False), "auto-init", note
        except UserError as exc:
            note = f"auto-init not used: {exc}"
            print(f"annotate: {note}", file=sys.stderr)
    return None, "template", note


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description="Mark the joints of a first frame in a browser and save INIT.json.")
    parser.add_argument("video", type=Path, help="a video file or a folder of images")
    parser.add_argument("--frame", type=int, default=0, help="the frame to annotate (default 0)")
    parser.add_argument("--out", type=Path, default=Path("INIT.json"),
                        help="where Save writes the annotation (default ./INIT.json)")
    parser.add_argument("--port", type=int, default=0,
                        help="port on 127.0.0.1 (default: a free one)")
    parser.add_argument("--no-browser", action="store_true", help="only print the URL")
    parser.add_argument("--auto-init", action="store_true",
                        help="start from MediaPipe's detection (needs the autoinit extra)")
    args = parser.parse_args(argv)
    try:
        from torchtrack.annotate_app import AnnotateApp, make_server, url_of
        from torchtrack.video import VideoReader

        reader = VideoReader(args.video)
        if not 0 <= args.frame < len(reader):
            raise UserError(f"--frame {args.frame} is outside the video (it has "
                            f"{len(reader)} frames)")
        initial, guess, note = starting_guess(reader, args.frame, args.out, args.auto_init)
        if initial is None:
            initial_frame = args.frame
        else:
            initial_frame = int(initial.get("frame", args.frame))
        app = AnnotateApp(args.video, args.out, frame=initial_frame, initial=initial,
                          guess=guess, note=note)
        server = make_server(app, args.port)
    except UserError as exc:
        print(f"annotate: {exc}", file=sys.stderr)
        return 2
    url = url_of(server)
    print(f"annotate: open {url} (saves to {args.out}); Ctrl-C to stop", flush=True)
    if not args.no_browser:
        webbrowser.open(url)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
