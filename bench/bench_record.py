"""Can the episode writer keep up with three 640x480 RGB-D cameras at 30 Hz on ONE core?

Writes ``--seconds`` of log time (3 cameras x 30 Hz colour + depth, plus 30 Hz robot states)
through :class:`kite_data.mcap_writer.EpisodeWriter` and through a naive baseline writer,
in the same process, pinned to one CPU with one OpenCV/BLAS thread. The frames are textured
table-top scenes with sensor noise (moving objects, a tilted table plane, 1 mm depth noise,
3% invalid depth), or with ``--sim`` the PyBullet workcell's three cameras plus sensor noise,
precomputed before timing so only writing is timed: colour encoding, depth
quantisation, protobuf serialisation, chunk compression and the file writes, close included.

Configurations:

* ``kite-jpeg-zstd`` (the default WriterOptions): CompressedImage JPEG q90 + RawImage 16UC1
  depth, zstd chunks of 1 MiB, flush every second;
* ``kite-jpeg-lz4``: the same with lz4 chunks (the fallback when CPU-bound);
* ``kite-raw-zstd``: lossless RawImage rgb8 colour, zstd; ``kite-jpeg-none``: JPEG without
  chunk compression, to show what zstd costs (add them with ``--configs``);
* ``baseline-png``: the naive first attempt, ``mcap_protobuf`` Writer defaults (zstd) with
  colour and depth as CompressedImage PNG from ``cv2.imencode`` defaults.

Usage::

    python bench/bench_record.py                     # 5 s of log time per config (< 60 s total)
    python bench/bench_record.py --seconds 5 --repeat 3   # best of 3 interleaved rounds
    python bench/bench_record.py --sim                    # frames rendered by the PyBullet workcell
    python bench/bench_record.py --seconds 20 --configs kite-jpeg-zstd,kite-jpeg-lz4,kite-raw-zstd,baseline-png
"""

from __future__ import annotations

import os

os.environ["OMP_NUM_THREADS"] = "1"  # before numpy/cv2 load their thread pools

import argparse
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from mcap_protobuf.writer import Writer as PbWriter

from kite_data import mcap_messages as mm
from kite_data import schema
from kite_data.mcap_reader import EpisodeReader
from kite_data.mcap_writer import EpisodeWriter, WriterOptions
from kite_data.records import (
    CameraCalibration,
    CameraIntrinsics,
    EpisodeMeta,
    Pose,
    RGBDFrame,
    RobotState,
)

W, H, FPS = 640, 480, 30
CAMERAS = ("front", "left", "right")
CONFIGS = {
    "kite-jpeg-zstd": WriterOptions(color_format="jpeg", jpeg_quality=90, compression="zstd"),
    "kite-jpeg-lz4": WriterOptions(color_format="jpeg", jpeg_quality=90, compression="lz4"),
    "kite-raw-zstd": WriterOptions(color_format="raw", compression="zstd"),
    "kite-jpeg-none": WriterOptions(color_format="jpeg", compression="none"),
    "baseline-png": None,
}


# -- realistic synthetic frames --------------------------------------------------------------


def scene_frames(camera_index: int, n: int, rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray]]:
    """n (rgb uint8 (H,W,3), depth float32 m (H,W)) frames of one camera: a wood-grain table in
    perspective, a wall, three objects drifting across it, lighting falloff, sensor noise."""
    ii, jj = np.mgrid[0:H, 0:W].astype(np.float32)
    horizon = 90 + 20 * camera_index
    table = ii >= horizon
    # Wood grain: stretched sinusoids in table coordinates (perspective: rows compress upward).
    ty = 1.0 / np.maximum(ii - horizon + 40, 1.0)
    tx = (jj - W / 2) * ty
    grain = np.sin(400 * tx + 6 * np.sin(3000 * ty) + 0.3 * camera_index)
    wood = np.stack([150 + 30 * grain, 105 + 22 * grain, 70 + 15 * grain], axis=-1)
    wall = np.stack([200 - 0.1 * ii, 205 - 0.1 * ii, 210 - 0.08 * ii], axis=-1)
    base = np.where(table[..., None], wood, wall)
    light = 1.1 - 0.35 * ((jj - W * 0.4) ** 2 + (ii - H * 0.3) ** 2) / (W * W)
    base = base * light[..., None]
    # Depth: wall at 2.5 m; table plane closer towards the bottom rows.
    depth0 = np.where(table, 0.55 + 1.3 * (horizon + 40) / (ii + 40), 2.5).astype(np.float32)
    objects = [((200, 300), (40, 55), (200, 40, 40), 0.09), ((380, 330), (55, 35), (40, 160, 60), 0.05),
               ((470, 250), (30, 30), (230, 200, 40), 0.12)]
    frames = []
    for k in range(n):
        rgb = base.copy()
        depth = depth0.copy()
        for (cx, cy), (ax, ay), color, height in objects:
            cx, cy = cx + 3 * k + 25 * camera_index, cy + (k % 7)
            mask = ((jj - cx) / ax) ** 2 + ((ii - cy) / ay) ** 2 <= 1
            shade = 0.75 + 0.25 * np.clip((cy - ii) / ay, -1, 1)  # top-lit
            rgb[mask] = (np.array(color, np.float32)[None] * shade[mask][:, None])
            cap = height * np.sqrt(np.clip(1 - ((jj - cx) / ax) ** 2 - ((ii - cy) / ay) ** 2, 0, 1))
            depth[mask] = (depth0[mask] - cap[mask]).astype(np.float32)
        rgb = cv2.GaussianBlur(rgb.astype(np.float32), (3, 3), 0.8)
        rgb = np.clip(rgb + rng.normal(0, 2.0, rgb.shape), 0, 255).astype(np.uint8)
        depth = depth + rng.normal(0, 0.001, depth.shape).astype(np.float32)
        holes = cv2.dilate((rng.random((H, W)) < 0.004).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        depth[holes] = 0.0
        depth[:, :8] = 0.0  # IR/RGB baseline shadow at the border
        frames.append((rgb, depth.astype(np.float32)))
    return frames


def sim_frames(n: int, rng: np.random.Generator, seed: int = 1) -> list[list[tuple[np.ndarray, np.ndarray]]]:
    """Per camera, n frames of the PyBullet workcell (tier-2 clutter): one render per camera,
    then per frame the noise a real RGB-D sensor adds (sigma 2 on colour, 1 mm on depth)."""
    from robot.sim.scene import SceneConfig, Workcell  # only here: the default needs no sim

    out = []
    with Workcell(SceneConfig(seed=seed, tier=2, resolution=(W, H))) as cell:
        if tuple(cell.cameras) != CAMERAS:
            raise SystemExit(f"sim cameras {list(cell.cameras)} != {list(CAMERAS)}")
        for cam in cell.cameras.values():
            f = cam.capture()
            frames = []
            for _ in range(n):
                rgb = np.clip(f.rgb + rng.normal(0, 2.0, f.rgb.shape), 0, 255).astype(np.uint8)
                depth = np.where(f.depth_m > 0, f.depth_m + rng.normal(0, 0.001, f.depth_m.shape), 0)
                frames.append((rgb, depth.astype(np.float32)))
            out.append(frames)
    return out


def make_calibrations() -> list[CameraCalibration]:
    intr = CameraIntrinsics(W, H, 615.0, 615.0, 319.5, 239.5)
    return [CameraCalibration(c, intr, Pose(np.array([0.5, 0.4 * (i - 1), 1.1]), np.array([1.0, 0, 0, 0])))
            for i, c in enumerate(CAMERAS)]


def make_meta() -> EpisodeMeta:
    return EpisodeMeta("bench", schema.SCHEMA_VERSION, "bench", CAMERAS, CAMERAS[0], "pick", ("pick",),
                       "pick up the lemon", 0, 1)


def state(k: int, t: int) -> RobotState:
    return RobotState(t, np.full(9, 0.01 * k), Pose(np.array([0.4, 0.0, 0.3]), np.array([1.0, 0, 0, 0])),
                      0.04, False)


# -- writers under test ----------------------------------------------------------------------


@dataclass
class Result:
    name: str
    triplets: int
    wall_s: float
    cpu_s: float
    per_triplet_ms: np.ndarray
    size_bytes: int
    frames_read_back: int


def run_kite(path: Path, frames, seconds: float, options: WriterOptions) -> tuple[float, float, np.ndarray]:
    n = int(seconds * FPS)
    dt = 1_000_000_000 // FPS
    lat = np.empty(n)
    w0, c0 = time.perf_counter(), time.process_time()
    w = EpisodeWriter(path, make_meta(), make_calibrations(), options, start_ns=0)
    for k in range(n):
        t0 = time.perf_counter()
        t = k * dt
        for ci, cam in enumerate(CAMERAS):
            rgb, depth = frames[ci][k % len(frames[ci])]
            w.write_frame(RGBDFrame(cam, t, rgb, depth))
        w.write_robot_state(state(k, t))
        lat[k] = time.perf_counter() - t0
    w.close(success=True)
    return time.perf_counter() - w0, time.process_time() - c0, lat


def run_baseline(path: Path, frames, seconds: float) -> tuple[float, float, np.ndarray]:
    n = int(seconds * FPS)
    dt = 1_000_000_000 // FPS
    lat = np.empty(n)
    w0, c0 = time.perf_counter(), time.process_time()
    with open(path, "wb") as f:
        w = PbWriter(f)
        for k in range(n):
            t0 = time.perf_counter()
            t = k * dt
            for ci, cam in enumerate(CAMERAS):
                rgb, depth = frames[ci][k % len(frames[ci])]
                ok1, png = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
                ok2, png16 = cv2.imencode(".png", mm.quantize_depth_mm(depth))
                assert ok1 and ok2
                w.write_message(schema.topic_color(cam), mm.PbCompressedImage(data=png.tobytes(), format="png"), t, t)
                w.write_message(schema.topic_depth(cam), mm.PbCompressedImage(data=png16.tobytes(), format="png"), t, t)
            lat[k] = time.perf_counter() - t0
        w.finish()
    return time.perf_counter() - w0, time.process_time() - c0, lat


def count_baseline_frames(path: Path) -> int:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        stats = make_reader(f).get_summary().statistics
    return stats.message_count // (2 * len(CAMERAS))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="log time written per config (default 5)")
    ap.add_argument("--configs", default="kite-jpeg-zstd,kite-jpeg-lz4,baseline-png",
                    help=f"comma-separated, from {list(CONFIGS)}")
    ap.add_argument("--repeat", type=int, default=1, help="interleaved rounds; the best of each is shown")
    ap.add_argument("--unique-frames", type=int, default=15, help="distinct frames per camera, cycled")
    ap.add_argument("--sim", action="store_true",
                    help="frames rendered by the PyBullet workcell (+ sensor noise) instead of synthetic ones")
    ap.add_argument("--cpu", type=int, default=None, help="core to pin to (default: first allowed)")
    ap.add_argument("--out", type=Path, default=None, help="keep the files here (default: temp dir)")
    args = ap.parse_args(argv)
    names = args.configs.split(",")
    unknown = [n for n in names if n not in CONFIGS]
    if unknown:
        ap.error(f"unknown configs {unknown}; choose from {list(CONFIGS)}")

    cpu = args.cpu if args.cpu is not None else min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    cv2.setNumThreads(1)
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    if args.sim:
        frames = sim_frames(args.unique_frames, rng)
    else:
        frames = [scene_frames(i, args.unique_frames, rng) for i in range(len(CAMERAS))]
    print(f"pinned to CPU {cpu}; {'sim-rendered' if args.sim else 'generated'} "
          f"{args.unique_frames} x {len(CAMERAS)} frames "
          f"{W}x{H} in {time.perf_counter() - t0:.1f} s (not timed)")
    raw_per_triplet = len(CAMERAS) * (W * H * 3 + W * H * 2)  # rgb8 + uint16 depth bytes

    best: dict[str, Result] = {}
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        for _ in range(args.repeat):  # rounds interleave the configs, so load hits them alike
            for name in names:
                path = out / f"{name}.mcap"
                if CONFIGS[name] is None:
                    wall, cpu_s, lat = run_baseline(path, frames, args.seconds)
                    back = count_baseline_frames(path)
                else:
                    wall, cpu_s, lat = run_kite(path, frames, args.seconds, CONFIGS[name])
                    with EpisodeReader(path) as r:
                        back = sum(len(r.frame_times(c)) for c in CAMERAS) // len(CAMERAS)
                res = Result(name, len(lat), wall, cpu_s, lat, path.stat().st_size, back)
                if name not in best or res.wall_s < best[name].wall_s:
                    best[name] = res
    results = [best[n] for n in names]

    base = next((r for r in results if r.name == "baseline-png"), None)
    need = len(CAMERAS) * FPS
    print(f"\n{args.seconds:g} s of log time = {int(args.seconds * FPS)} triplets of {len(CAMERAS)} RGB-D "
          f"frames {W}x{H} at {FPS} Hz; real time needs {need} frames/s, "
          f"{1000 / FPS:.1f} ms per triplet, {raw_per_triplet * FPS / 1e6:.1f} MB/s raw input")
    hdr = (f"{'config':<16}{'frames/s':>10}{'need':>6}{'ms/triplet':>12}{'p95 ms':>8}{'max ms':>8}"
           f"{'MB/s in':>9}{'file MB':>9}{'ratio':>7}{'RTF':>6}{'cpu ms/trip':>12}{'RTF cpu':>8}"
           f"{'cpu/wall':>9}{'read':>6}"
           f"{'speed vs base':>15}{'size vs base':>14}")
    print(hdr)
    for r in results:
        fps = r.triplets * len(CAMERAS) / r.wall_s
        rtf = r.triplets / FPS / r.wall_s
        vs = (f"{(base.wall_s / base.triplets) / (r.wall_s / r.triplets):>14.2f}x"
              f"{base.size_bytes / r.size_bytes:>13.2f}x") if base else ""
        print(f"{r.name:<16}{fps:>10.1f}{need:>6}{1000 * r.wall_s / r.triplets:>12.2f}"
              f"{1000 * np.percentile(r.per_triplet_ms, 95):>8.1f}{1000 * r.per_triplet_ms.max():>8.1f}"
              f"{raw_per_triplet * r.triplets / r.wall_s / 1e6:>9.1f}{r.size_bytes / 1e6:>9.1f}"
              f"{raw_per_triplet * r.triplets / r.size_bytes:>7.1f}{rtf:>6.2f}"
              f"{1000 * r.cpu_s / r.triplets:>12.2f}{r.triplets / FPS / r.cpu_s:>8.2f}{r.cpu_s / r.wall_s:>9.2f}"
              f"{r.frames_read_back:>6}{vs}")
    print("\nframes/s: camera frames (colour+depth) written per wall second; ms/triplet: wall time per "
          "3-camera step incl. close; RTF: log seconds per wall second (>= 1 keeps up); ratio: raw "
          "input bytes / file bytes; cpu ms/trip, RTF cpu: the same per CPU second of this process "
          "(what one uncontended core would do; cpu/wall < 0.9 means the core was shared); read: "
          "triplets read back from the file; "
          f"best of {args.repeat} interleaved round(s).")


if __name__ == "__main__":
    main()
