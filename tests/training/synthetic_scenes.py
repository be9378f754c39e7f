"""Geometric synthetic tabletop scenes written as a real KITE Parquet dataset.

A calibrated top-down RGB-D camera over a table with coloured, yawed boxes, rendered by exact
ray casting (table plane + box top faces); the instruction names one box by colour, the
keypoint is the projection of its top centre and the pick waypoint is a top-down grasp at
the box centre with the box's yaw. Used where a test needs controlled geometry (and as the
fallback when recorded sim episodes are not available).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from kite_data import dataset_io, schema
from kite_data.dataset_io import GroundingSample, SkillSample
from kite_data.geometry import depth_to_points, matrix_to_quat, project_world
from kite_data.records import CameraCalibration, CameraIntrinsics, Pose

COLOURS = {"red": (200, 40, 40), "blue": (40, 60, 210), "green": (40, 170, 60), "yellow": (220, 200, 40)}
CAM_HEIGHT = 0.9


def camera(width: int, height: int) -> CameraCalibration:
    intr = CameraIntrinsics(width, height, fx=0.9 * width, fy=0.9 * width, cx=(width - 1) / 2, cy=(height - 1) / 2)
    R = np.diag([1.0, -1.0, -1.0])  # looking straight down, image x = world x
    return CameraCalibration("top", intr, Pose(np.array([0.5, 0.0, CAM_HEIGHT]), matrix_to_quat(R)))


def render_scene(rng: np.random.Generator, calib: CameraCalibration, n_boxes: int = 2):
    """-> rgb (H,W,3) uint8, depth (H,W) float32, boxes [(colour, centre xy, yaw, size, height)]."""
    intr = calib.intrinsics
    h, w = intr.height, intr.width
    jj, ii = np.meshgrid(np.arange(w), np.arange(h))
    # ray through pixel (j, i) hits plane z = z0 at world x = 0.5 + (j-cx)/fx t, y = -(i-cy)/fy t, t = H - z0
    rx, ry = (jj - intr.cx) / intr.fx, -(ii - intr.cy) / intr.fy
    rgb = np.full((h, w, 3), 150, np.float32) + rng.normal(0, 6, (h, w, 1))
    depth = np.full((h, w), CAM_HEIGHT, np.float32)
    names = rng.choice(list(COLOURS), size=n_boxes, replace=False)
    boxes, centres = [], []
    for name in names:
        for _ in range(100):
            c = np.array([0.5 + rng.uniform(-0.17, 0.17), rng.uniform(-0.12, 0.12)])
            if all(np.linalg.norm(c - o) > 0.12 for o in centres):
                break
        centres.append(c)
        yaw, size, hb = rng.uniform(-np.pi / 2, np.pi / 2), rng.uniform(0.05, 0.075), rng.uniform(0.03, 0.07)
        t = CAM_HEIGHT - hb
        px, py = 0.5 + rx * t - c[0], ry * t - c[1]
        lx, ly = np.cos(yaw) * px + np.sin(yaw) * py, -np.sin(yaw) * px + np.cos(yaw) * py
        inside = (np.abs(lx) <= size / 2) & (np.abs(ly) <= size / 4 + 0.01)  # elongated: yaw is observable
        rgb[inside] = np.array(COLOURS[name], np.float32)
        depth[inside] = t
        boxes.append((str(name), c, yaw, size, hb))
    return np.clip(rgb, 0, 255).astype(np.uint8), depth, boxes


def make_samples(seed: int, calib: CameraCalibration, n_points: int, split: str, idx: int):
    rng = np.random.default_rng(seed)
    rgb, depth, boxes = render_scene(rng, calib)
    name, c, yaw, _, hb = boxes[int(rng.integers(len(boxes)))]
    top = np.array([c[0], c[1], hb])
    uv, _ = project_world(top[None], calib)
    u, v = float(uv[0, 0]), float(uv[0, 1])
    wp = np.array([c[0], c[1], hb - 0.015])
    Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    q = matrix_to_quat(Rz @ np.diag([1.0, -1.0, -1.0]))
    cam_pts, rc = depth_to_points(depth, calib.intrinsics)
    pts = calib.T_world_camera.transform_points(cam_pts).astype(np.float32)
    sel = np.sort(rng.choice(len(pts), size=n_points, replace=False))
    instr = f"pick up the {name} block"
    ep = f"syn{idx:03d}"
    g = GroundingSample(sample_id=f"{ep}-g0", episode_id=ep, split=split, rgb=rgb, depth_m=depth, camera="top",
                        intrinsics=calib.intrinsics, T_world_camera=calib.T_world_camera, instruction=instr,
                        skill="pick", task="pick", u=u, v=v, in_frame=True, visible=True,
                        source=schema.SOURCE_PROJECTED, labeler="", step=0)
    s = SkillSample(sample_id=f"{ep}-s0", episode_id=ep, split=split, skill="pick", task="pick", step=0,
                    instruction=instr, points_xyz=pts[sel], points_rgb=rgb[rc[sel, 0], rc[sel, 1]], rgb=rgb,
                    depth_m=depth, calibration=calib, u=u, v=v, waypoint_positions=wp[None],
                    waypoint_quats=q[None], waypoint_gripper=np.array([0.0]), success=True, seed=seed)
    return g, s


def write_synthetic_dataset(root: str | Path, n_train: int, n_val: int, *, width: int = 80, height: int = 64,
                            n_points: int = 1024, seed: int = 0, with_depth: bool = True) -> Path:
    root = Path(root)
    calib = camera(width, height)
    gs, ss = [], []
    for i in range(n_train + n_val):
        g, s = make_samples(seed * 1000 + i, calib, n_points, "train" if i < n_train else "val", i)
        if not with_depth:
            g = GroundingSample(**{**g.__dict__, "depth_m": None})
        gs.append(g)
        ss.append(s)
    (root / schema.DATASET_GROUNDING_DIR).mkdir(parents=True, exist_ok=True)
    (root / schema.DATASET_SKILLS_DIR / "pick").mkdir(parents=True, exist_ok=True)
    for split in schema.SPLITS:
        dataset_io.write_grounding(root / schema.DATASET_GROUNDING_DIR / f"{split}.parquet",
                                   [g for g in gs if g.split == split])
        dataset_io.write_skill(root / schema.DATASET_SKILLS_DIR / "pick" / f"{split}.parquet",
                               [s for s in ss if s.split == split])
    dataset_io.write_manifest(root, {"schema_version": schema.SCHEMA_VERSION, "created_utc": "",
                                     "parameters": {"synthetic": True, "seed": seed},
                                     "counts": {"grounding": {"total": len(gs)}}})
    return root
