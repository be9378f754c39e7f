"""How fast are the dataset-building pieces, against the obvious alternatives?

Three measurements on ray-cast synthetic table-top scenes (plane + boxes, exact depth, the
generator of tests/kite_data/dataset_fixtures.py), one thread, best of ``--repeat``:

1. ``keypoint_mask`` on a 20k-point fused cloud, radius 10 px at 640x480: ours (KD-tree on the
   few hundred region points, bounding-box prefilter, query the cloud) vs the baseline of a
   KD-tree on the whole cloud queried with ``query_ball_point`` from every region point. Both
   give the same mask (checked).
2. ``fuse_frames`` for 3 cameras at 640x480 -> 20k points: open3d voxel downsampling (ours)
   vs a numpy voxel hash (``np.unique`` over integer voxel keys, averaging per voxel).
3. ``build_dataset`` throughput on ``--episodes`` synthetic episodes (320x240, 3 cameras,
   pick->place): seconds per episode with 1 worker vs 2 workers (spawned processes; the
   builder skips the pool below 8 episodes per worker).

Usage::

    python bench/bench_dataset.py                  # ~30-60 s on 2 cores
    python bench/bench_dataset.py --repeat 5 --episodes 32
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from kite_data.dataset_builder import build_dataset  # noqa: E402
from kite_data.keypoints import keypoint_mask, keypoint_region_points  # noqa: E402
from kite_data.pointcloud import WorkspaceBox, fuse_frames, frame_to_world_points, sample_points  # noqa: E402
from tests.kite_data.dataset_fixtures import (  # noqa: E402
    DEFAULT_BOX,
    TABLE_Z,
    Box,
    make_calibration,
    pick_place_steps,
    render,
    write_episode,
)

BOXES = (DEFAULT_BOX, Box((0.45, 0.2, TABLE_Z + 0.08), (0.04, 0.06, 0.08), (30, 30, 200)),
         Box((0.7, -0.25, TABLE_Z + 0.03), (0.08, 0.05, 0.03), (30, 200, 30)))


def cameras(w: int, h: int):
    return {
        "front": make_calibration("front", (1.30, 0.0, 1.30), (0.55, 0.0, TABLE_Z), w, h),
        "left": make_calibration("left", (0.55, 0.75, 1.25), (0.55, 0.0, TABLE_Z), w, h),
        "right": make_calibration("right", (0.55, -0.75, 1.25), (0.55, 0.0, TABLE_Z), w, h),
    }


def best(fn, repeat: int) -> tuple[float, object]:
    out, times = None, []
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return min(times), out


def mask_baseline(cloud, depth, calib, u, v, radius_px=10.0, match_m=0.01):
    region = keypoint_region_points(depth, calib, u, v, radius_px=radius_px)
    mask = np.zeros(len(cloud), bool)
    for idx in cKDTree(cloud).query_ball_point(region, r=match_m):
        mask[idx] = True
    return mask


def numpy_voxel(xyz, rgb, voxel):
    keys = np.floor(xyz / voxel).astype(np.int64)
    _, inv, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    out = np.zeros((len(counts), 3))
    col = np.zeros((len(counts), 3))
    np.add.at(out, inv, xyz)
    np.add.at(col, inv, rgb.astype(np.float64))
    return out / counts[:, None], np.round(col / counts[:, None]).astype(np.uint8)


def fuse_numpy(frames, calibs, box, voxel, n, rng):
    parts = [frame_to_world_points(f, calibs[f.camera]) for f in frames]
    xyz = np.concatenate([p[0] for p in parts])
    rgb = np.concatenate([p[1] for p in parts])
    keep = box.contains(xyz)
    xyz, rgb = numpy_voxel(xyz[keep], rgb[keep], voxel)
    return sample_points(xyz, rgb, n, rng)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--episodes", type=int, default=16)  # >= 8 per worker, or the pool is skipped
    args = ap.parse_args()

    calibs = cameras(640, 480)
    frames = [render(c, boxes=BOXES) for c in calibs.values()]
    box = WorkspaceBox()
    print("== 1. keypoint_mask, 20k points, radius 10 px, 640x480 ==")
    cloud = fuse_frames(frames, calibs, n_points=20000, rng=np.random.default_rng(0)).xyz
    front = calibs["front"]
    from kite_data.geometry import project_world
    (u, v), = project_world(np.array([DEFAULT_BOX.center]) + [0, 0, DEFAULT_BOX.half[2]], front)[0]
    t_ours, m_ours = best(lambda: keypoint_mask(cloud, frames[0].depth_m, front, u, v), args.repeat * 5)
    t_base, m_base = best(lambda: mask_baseline(cloud, frames[0].depth_m, front, u, v), args.repeat * 5)
    assert np.array_equal(m_ours, m_base), "masks differ"
    print(f"ours     {t_ours * 1e3:7.2f} ms  ({m_ours.sum()} masked points)")
    print(f"baseline {t_base * 1e3:7.2f} ms  (KD-tree over the whole cloud)   ratio {t_base / t_ours:.1f}x")

    print("== 2. fuse_frames, 3 x 640x480 -> 20k points, 4 mm voxels ==")
    t_o3d, c1 = best(lambda: fuse_frames(frames, calibs, box=box, n_points=20000,
                                         rng=np.random.default_rng(0)), args.repeat)
    t_np, c2 = best(lambda: fuse_numpy(frames, calibs, box, 0.004, 20000, np.random.default_rng(0)), args.repeat)
    print(f"open3d voxel (ours) {t_o3d * 1e3:7.1f} ms")
    print(f"numpy voxel hash    {t_np * 1e3:7.1f} ms   ratio {t_np / t_o3d:.2f}x")

    print(f"== 3. build_dataset, {args.episodes} pick->place episodes, 3 cameras 320x240, 20k points ==")
    with tempfile.TemporaryDirectory() as tmp:
        eps = Path(tmp) / "eps"
        eps.mkdir()
        small = cameras(320, 240)
        for i in range(args.episodes):
            write_episode(eps / f"ep{i:03d}.mcap", f"ep-{i:03d}", task="pick_place", cameras=small,
                          steps=pick_place_steps())
        for workers in (1, 2):
            t = time.perf_counter()
            rep = build_dataset(eps, Path(tmp) / f"ds{workers}", n_points=20000, workers=workers, progress=False)
            dt = time.perf_counter() - t
            print(f"workers={workers}: {dt:6.2f} s total, {dt / args.episodes:5.2f} s/episode, "
                  f"{rep.n_grounding} grounding rows, {sum(rep.skill_counts['pick'].values())} pick rows")


if __name__ == "__main__":
    main()
