"""kite-record: record demonstrations as MCAP episodes (one file per episode).

The first argument picks the backend. ``sim`` records scripted demos in the seeded PyBullet
workcell (seeds S .. S+N-1, each a different scene); real-hardware backends plug in as further
subcommands wiring their robot.protocols.Robot / Camera objects into robot.sim.episode's
``run_recorded_demo`` flow.

Examples::

    kite-record sim --skill pick --episodes 50 --seed 0 --tier 1 --out runs/episodes
    kite-record sim --skill open --episodes 20 --seed 1000 --tier 3 --out runs/episodes \\
        --resolution 320x240 --workers 2
    kite-record sim --skill semantic_grasp --episodes 10 --unseen --out runs/unseen \\
        --templates my_phrasings.jsonl --jpeg-quality 95
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from kite_data.mcap_writer import WriterOptions
from kite_data.schema import TASKS
from robot.sim.episode import record_batch
from robot.sim.scene import SceneConfig

REAL_BACKENDS = ("franka",)


def parse_resolution(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"--resolution must look like 640x480, got {text!r}") from e
    if w < 16 or h < 16:
        raise argparse.ArgumentTypeError(f"--resolution {text!r} is too small")
    return w, h


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="kite-record", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog=__doc__.split("Examples::")[1])
    sub = ap.add_subparsers(dest="backend", required=True, metavar="BACKEND")
    sim = sub.add_parser("sim", help="scripted demos in the PyBullet workcell")
    sim.add_argument("--skill", required=True, choices=TASKS, help="task to demonstrate")
    sim.add_argument("--episodes", type=int, default=1, help="number of episodes (default 1)")
    sim.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    sim.add_argument("--tier", type=int, default=1, choices=(1, 2, 3), help="scene/language tier")
    sim.add_argument("--out", type=Path, required=True, help="output directory for *.mcap")
    sim.add_argument("--resolution", type=parse_resolution, default=(640, 480), help="WxH (640x480)")
    sim.add_argument("--templates", type=Path, default=None,
                     help="extra instruction templates (JSON Lines)")
    sim.add_argument("--jpeg-quality", type=int, default=90, help="colour JPEG quality 1-100")
    sim.add_argument("--stream-rate", type=float, default=2.0,
                     help="continuous camera stream rate in Hz (0 = observations only)")
    sim.add_argument("--unseen", action="store_true", help="semantic_grasp: held-out instances")
    sim.add_argument("--workers", type=int, default=1, help="parallel worker processes")
    sim.add_argument("--no-egl", action="store_true", help="use TinyRenderer instead of EGL")
    sim.add_argument("-v", "--verbose", action="store_true")
    for name in REAL_BACKENDS:
        sub.add_parser(name, help=f"{name} hardware (not available in this install)")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.backend != "sim":
        print(f"kite-record: backend {args.backend!r} is not implemented in this install; "
              "real robots plug in by implementing robot.protocols.Robot/Camera and calling "
              "robot.sim.episode.run_recorded_demo (use 'kite-record sim' for simulation)",
              file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    if args.episodes < 1 or args.workers < 1:
        print(f"kite-record: --episodes ({args.episodes}) and --workers ({args.workers}) must be "
              ">= 1", file=sys.stderr)
        return 2
    if args.templates is not None and not args.templates.is_file():
        print(f"kite-record: --templates file not found: {args.templates}", file=sys.stderr)
        return 2
    try:
        options = WriterOptions(jpeg_quality=args.jpeg_quality)
    except ValueError as e:
        print(f"kite-record: {e}", file=sys.stderr)
        return 2
    configs = [SceneConfig(seed=args.seed + i, task=args.skill, tier=args.tier,
                           resolution=args.resolution, unseen=args.unseen, use_egl=not args.no_egl)
               for i in range(args.episodes)]
    summary = record_batch(configs, args.out, templates_file=args.templates,
                           writer_options=options, stream_rate_hz=args.stream_rate,
                           workers=args.workers)
    print("\n".join(summary.lines()))
    return 0 if not summary.errors else 1


if __name__ == "__main__":
    sys.exit(main())
