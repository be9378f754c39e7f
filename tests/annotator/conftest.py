"""Fixtures for the annotator tests: real MCAP episodes (synthetic table-top frames written
through kite_data's EpisodeWriter), plain images, a corrupt episode."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest

from kite_data import schema
from kite_data.geometry import deproject, matrix_to_quat
from kite_data.mcap_writer import EpisodeWriter, WriterOptions
from kite_data.records import (
    CameraCalibration,
    CameraIntrinsics,
    EpisodeMeta,
    Instruction,
    Pose,
    RGBDFrame,
    WaypointMark,
)

W, H = 160, 120
T0 = 2_000_000_000
DT = 100_000_000
TABLE_Z = 0.625
CAM_Z = 1.45


def camera_calibrations(w: int = W, h: int = H) -> list[CameraCalibration]:
    """A grounding camera looking straight down at the table and a tilted side camera
    (focal length scales with the width, so the view is the same at any resolution)."""
    f = 150.0 * w / W
    down = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    front = CameraCalibration("front", CameraIntrinsics(w, h, f, f, w / 2 - 0.5, h / 2 - 0.5),
                              Pose(np.array([0.55, 0.0, CAM_Z]), matrix_to_quat(down)))
    a = 0.35  # side camera: the same view rotated about the camera x axis
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    side = CameraCalibration("side", CameraIntrinsics(w, h, f, f, w / 2 - 0.5, h / 2 - 0.5),
                             Pose(np.array([0.55, -0.3, CAM_Z - 0.05]), matrix_to_quat(down @ rx)))
    return [front, side]


@dataclass(frozen=True)
class EpisodeInfo:
    path: Path
    episode_id: str
    instruction: str
    targets: tuple[tuple[float, float], ...]  # per step: where the waypoint projects (u, v)


def _frame(calib: CameraCalibration, stamp_ns: int, block_uv: tuple[int, int], colour, seed: int,
           k: float = 1.0) -> RGBDFrame:
    rng = np.random.default_rng(seed)
    intr = calib.intrinsics
    jj, ii = np.meshgrid(np.arange(intr.width), np.arange(intr.height))
    rgb = np.stack([90 + jj % 40, 80 + ii % 30, np.full_like(ii, 70)], axis=-1).astype(np.uint8)
    # Depth of the table plane seen through this camera (exact ray/plane intersection).
    rays = deproject(np.stack([jj.ravel(), ii.ravel()], 1).astype(float), np.ones(jj.size), intr)
    R = calib.T_world_camera.matrix()[:3, :3]
    dz = (rays @ R.T)[:, 2]
    t = (TABLE_Z - calib.T_world_camera.position[2]) / dz
    depth = (t * rays[:, 2]).reshape(intr.height, intr.width).astype(np.float32)
    u, v = int(block_uv[0] * k), int(block_uv[1] * k)
    bw, bh = int(12 * k), int(9 * k)
    cv2.rectangle(rgb, (u - bw, v - bh), (u + bw, v + bh), colour, -1)
    depth[v - bh:v + bh + 1, u - bw:u + bw + 1] -= 0.05
    cv2.circle(rgb, (int(rng.integers(20, 140) * k), int(rng.integers(15, 105) * k)), int(8 * k), (30, 60, 200), -1)
    return RGBDFrame(calib.name, stamp_ns, rgb, depth)


def make_episode(path: Path, seed: int = 0, width: int = W) -> EpisodeInfo:
    """A pick-and-place episode: step 0 picks the block, step 1 places it at another spot.
    width: image width (height = 3/4 of it); scene layout is resolution independent."""
    rng = np.random.default_rng(seed)
    k = width / W
    calibs = camera_calibrations(width, int(round(H * k)))
    front = calibs[0]
    block = (int(rng.integers(40, 70)), int(rng.integers(30, 50)))
    goal = (int(rng.integers(100, 130)), int(rng.integers(60, 90)))
    colour = tuple(int(c) for c in rng.integers(120, 255, 3))
    instruction = f"put the block {seed} on the mat"
    meta = EpisodeMeta(episode_id=f"ep-{seed:04d}", schema_version=schema.SCHEMA_VERSION, robot="sim_panda",
                       cameras=("front", "side"), grounding_camera="front", task="pick_place",
                       skills=("pick", "place"), instruction=instruction, seed=seed, tier=1,
                       scene=json.dumps({"objects": ["block"]}))
    obs = (T0, T0 + 3 * DT)
    frames_at = {obs[0]: block, T0 + DT: block, obs[1]: block}
    with EpisodeWriter(path, meta, calibs, WriterOptions(color_format="raw"), start_ns=T0) as w:
        w.write_instruction(Instruction(T0, instruction, ("pick", "place"), "pick_place"))
        for t, b in frames_at.items():
            for c in calibs:
                w.write_frame(_frame(c, t, b, colour, seed, k), log_time_ns=t)
        targets = []
        for step, ((u, v), skill, z) in enumerate(((block, "pick", CAM_Z - TABLE_Z - 0.05 + 0.01),
                                                    (goal, "place", CAM_Z - TABLE_Z - 0.10))):
            u, v = int(u * k), int(v * k)
            p = front.T_world_camera.transform_points(deproject(np.array([[u, v]], float), np.array([z]),
                                                                front.intrinsics))[0]
            w.write_waypoint(WaypointMark(index=step, step=step, skill=skill, stamp_ns=obs[step] + DT, pose=Pose(
                p, np.array([1.0, 0.0, 0.0, 0.0])), gripper_width=0.0, gripper_closed=skill == "pick",
                observation_ns=obs[step], target="block"))
            targets.append((float(u), float(v)))
        w.close(success=True)
    return EpisodeInfo(path, meta.episode_id, instruction, tuple(targets))


def make_image(path: Path, seed: int, width: int = W) -> Path:
    rng = np.random.default_rng(100 + seed)
    k = width / W
    img = np.full((int(round(H * k)), width, 3), 200, np.uint8)
    cv2.circle(img, (int(rng.integers(30, 130) * k), int(rng.integers(30, 90) * k)), int(15 * k), (0, 200, 255), -1)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), img)
    return path


@dataclass(frozen=True)
class Workspace:
    episodes_dir: Path
    images_dir: Path
    labels: Path
    episodes: list[EpisodeInfo]
    images: list[Path]


def make_workspace(root: Path, n_episodes: int = 2, n_images: int = 2, corrupt: bool = True,
                   width: int = W) -> Workspace:
    ep_dir, img_dir = root / "episodes", root / "images"
    ep_dir.mkdir(parents=True)
    eps = [make_episode(ep_dir / f"episode_{i:03d}.mcap", seed=i, width=width) for i in range(n_episodes)]
    if corrupt:
        (ep_dir / "zz_corrupt.mcap").write_bytes(b"\x89MCAP0\r\n" + b"garbage" * 50)
    imgs = [make_image(img_dir / f"extra_{i}.png", i, width) for i in range(n_images)]
    return Workspace(ep_dir, img_dir, root / "labels.sqlite", eps, imgs)


@pytest.fixture
def workspace(tmp_path) -> Workspace:
    return make_workspace(tmp_path)
