"""Synthetic scenes for the dataset tests: a table plane with boxes, ray-cast exactly through
known pinhole cameras, so projected keypoints, fused clouds and occlusion have known answers.
(Sim-recorded episodes are exercised in test_sim_projection.py.)"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kite_data.geometry import matrix_to_quat
from kite_data.records import CameraCalibration, CameraIntrinsics, Pose, RGBDFrame

TABLE_Z = 0.625
TABLE_RGB = (120, 120, 120)
W, H = 160, 120


@dataclass(frozen=True)
class Box:
    center: tuple[float, float, float]
    half: tuple[float, float, float]
    rgb: tuple[int, int, int] = (200, 30, 30)


DEFAULT_BOX = Box((0.55, 0.0, TABLE_Z + 0.05), (0.05, 0.05, 0.05))


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> Pose:
    """T_world_camera of an OpenCV camera at ``eye`` looking at ``target``."""
    eye, target, up = (np.asarray(a, dtype=np.float64) for a in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=1)
    return Pose(eye, matrix_to_quat(R))


def make_calibration(name: str, eye, target, width: int = W, height: int = H, fov_deg: float = 60.0) -> CameraCalibration:
    f = height / (2.0 * np.tan(np.radians(fov_deg) / 2.0))
    intr = CameraIntrinsics(width, height, f, f, (width - 1) / 2.0, (height - 1) / 2.0)
    return CameraCalibration(name, intr, look_at(eye, target))


def two_cameras() -> dict[str, CameraCalibration]:
    """A front camera (the grounding camera) and a side camera over the table."""
    return {
        "front": make_calibration("front", (1.30, 0.0, 1.30), (0.55, 0.0, TABLE_Z)),
        "side": make_calibration("side", (0.55, -0.75, 1.25), (0.55, 0.0, TABLE_Z)),
    }


def render(calib: CameraCalibration, boxes=(DEFAULT_BOX,), stamp_ns: int = 0,
           table_z: float = TABLE_Z) -> RGBDFrame:
    """Ray-cast the table plane (infinite, z = table_z) and axis-aligned boxes."""
    intr = calib.intrinsics
    jj, ii = np.meshgrid(np.arange(intr.width), np.arange(intr.height))
    d_cam = np.stack([(jj - intr.cx) / intr.fx, (ii - intr.cy) / intr.fy, np.ones_like(jj, float)], -1)
    R = calib.T_world_camera.matrix()[:3, :3]
    o = calib.T_world_camera.position
    d = d_cam @ R.T  # world direction per pixel, scaled so the parameter s is the camera z
    s_best = np.full(d.shape[:2], np.inf)
    rgb = np.zeros(d.shape, np.uint8)
    with np.errstate(divide="ignore", invalid="ignore"):
        s_plane = (table_z - o[2]) / d[..., 2]
    hit = np.isfinite(s_plane) & (s_plane > 0)
    s_best[hit] = s_plane[hit]
    rgb[hit] = TABLE_RGB
    for b in boxes:
        lo = np.asarray(b.center) - np.asarray(b.half)
        hi = np.asarray(b.center) + np.asarray(b.half)
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (lo - o) / d, (hi - o) / d
        tmin = np.nanmax(np.minimum(t1, t2), axis=-1)
        tmax = np.nanmin(np.maximum(t1, t2), axis=-1)
        hitb = (tmax >= tmin) & (tmin > 0) & (tmin < s_best)
        s_best[hitb] = tmin[hitb]
        rgb[hitb] = b.rgb
    depth = np.where(np.isfinite(s_best), s_best, 0.0).astype(np.float32)
    return RGBDFrame(calib.name, stamp_ns, rgb, depth)
