"""``kite-annotate``: the browser keypoint-labeling app.

Usage::

    kite-annotate episodes/ --labels labels.sqlite
    kite-annotate episodes/ --labels labels.sqlite --images extra_images/ --labeler alice
    kite-annotate episodes/ --labels labels.sqlite --port 8081     # then open http://127.0.0.1:8081

Click the image to place the keypoint, drag the red sphere to correct it. Hotkeys (outside text
fields): Y accept, R reject, L skip, U undo, N next, P previous, F first unlabeled, K add another
(instruction, keypoint) pair; Ctrl/Cmd+K lists every command. W A S D Q E / arrows move the camera.

Binds 127.0.0.1 by default; pass ``--host 0.0.0.0`` only on a trusted network (there is no
login). Every tab is its own labeler position in the queue; labels are saved as you go.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="kite-annotate", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("episodes_dir", help="directory of recorded *.mcap episodes (searched recursively)")
    ap.add_argument("--labels", required=True, help="SQLite label store (created if missing)")
    ap.add_argument("--images", default=None, help="directory of extra RGB images to label (png/jpg)")
    ap.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    ap.add_argument("--port", type=int, default=8080)
    ap.add_argument("--labeler", default="", help="default labeler name recorded with each label")
    ap.add_argument("--mask-radius-px", type=float, default=10.0, help="keypoint mask radius shown in 3D")
    ap.add_argument("--points", type=int, default=8000, help="points in the 3D preview cloud")
    ap.add_argument("--serve-seconds", type=float, default=None, help=argparse.SUPPRESS)  # smoke tests
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")

    from annotator.app import AnnotatorApp

    # SIGTERM (service manager, CI) and Ctrl+C only set a flag: raising from the handler could
    # land inside app.stop() and kill the process mid-shutdown. Installed before the server
    # starts, so a signal sent as soon as a supervisor sees the ready line is handled.
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda signum, frame: stop.set())
    signal.signal(signal.SIGINT, lambda signum, frame: stop.set())

    try:
        app = AnnotatorApp(args.episodes_dir, args.labels, args.images, host=args.host, port=args.port,
                           labeler=args.labeler, mask_radius_px=args.mask_radius_px, n_points=args.points,
                           progress=True).start()
    except (NotADirectoryError, ValueError, OSError) as e:
        print(f"kite-annotate: {e}", file=sys.stderr)
        return 2
    c = app.session.counts()
    print(f"kite-annotate: {c.total} items ({c.left} left, {len(app.unreadable)} unreadable files) "
          f"at {app.url}", flush=True)
    try:
        stop.wait(args.serve_seconds)
    finally:
        app.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
