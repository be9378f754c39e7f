"""Waypoint -> keypoint projection and the keypoint mask over a point cloud (pure, no I/O).

* :func:`project_keypoint` turns a world point (a waypoint's end-effector position) into a
  pixel keypoint of a calibrated camera, with in-frame and occlusion flags. This is how demos
  give grounding labels for free.
* :func:`keypoint_mask` is the paper's P_R: deproject the grounding-camera depth at every pixel
  within ``radius_px`` of the keypoint, and flag the cloud points within ``match_m`` of those
  3D points. Training (mask channel), the annotator (3D preview) and the robot (inference) all
  call it, so the mask means the same thing everywhere.

Pixel convention as :mod:`kite_data.geometry`: the centre of ``depth[i, j]`` is ``(u, v) = (j, i)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from kite_data import geometry
from kite_data.records import CameraCalibration


@dataclass(frozen=True)
class ProjectedKeypoint:
    """A world point seen by a camera.

    u, v: pixel (NaN when the point is behind the camera); depth_m: the point's z in the
    camera frame (metres, <= 0 behind); in_frame: the pixel lies in the image and z > 0;
    visible: in_frame and not occluded (see :func:`project_keypoint`); surface_depth_m: the
    depth image at the pixel (:func:`surface_depth_at`; NaN when out of frame, invalid or no
    depth was given).
    """

    u: float
    v: float
    depth_m: float
    in_frame: bool
    visible: bool
    surface_depth_m: float


def surface_depth_at(depth_m: np.ndarray, u: float, v: float) -> float:
    """Depth (metres) of the surface seen at (u, v): the largest valid depth among the (up to
    four) pixel centres around it; NaN when none is valid or (u, v) is outside the image.

    Taking the far one of the neighbours keeps a point on a steep, distant surface (a table at
    a grazing angle changes depth by centimetres per pixel) from being called occluded just
    because its pixel was rounded; a real occluder covers all four."""
    if not (math.isfinite(u) and math.isfinite(v)):
        return math.nan
    h, w = depth_m.shape[:2]
    if not (-0.5 <= u < w - 0.5 and -0.5 <= v < h - 0.5):
        return math.nan
    i0, j0 = int(math.floor(v)), int(math.floor(u))
    rows = [i for i in (i0, i0 + 1) if 0 <= i < h]
    cols = [j for j in (j0, j0 + 1) if 0 <= j < w]
    d = np.asarray(depth_m[np.ix_(rows, cols)], dtype=np.float64)
    d = d[np.isfinite(d) & (d > 0)]
    return float(d.max()) if d.size else math.nan


def project_keypoint(point_world: np.ndarray, calib: CameraCalibration, depth_m: np.ndarray | None, *,
                     tolerance_m: float = 0.03) -> ProjectedKeypoint:
    """Project one world point (3,) through ``calib``.

    visible = in_frame and surface depth >= point depth - tolerance_m. The end-effector point
    of a grasp sits inside or at the object, so the object's own surface is in front of it by
    up to about the tolerance; anything nearer (another object, the arm) is an occluder. With
    ``depth_m=None`` there is no occlusion information and visible = in_frame; an invalid
    depth pixel (0 / NaN) cannot confirm visibility, so visible is False there.
    """
    p = np.asarray(point_world, dtype=np.float64).reshape(1, 3)
    if not np.all(np.isfinite(p)):
        raise ValueError(f"cannot project a non-finite point: {p[0].tolist()}")
    uv, z = geometry.project_world(p, calib)
    u, v, zc = float(uv[0, 0]), float(uv[0, 1]), float(z[0])
    inside = bool(zc > 0 and geometry.in_frame(uv, calib.intrinsics)[0])
    if not inside:
        return ProjectedKeypoint(u, v, zc, False, False, math.nan)
    if depth_m is None:
        return ProjectedKeypoint(u, v, zc, True, True, math.nan)
    surf = surface_depth_at(depth_m, u, v)
    visible = math.isfinite(surf) and surf >= zc - tolerance_m
    return ProjectedKeypoint(u, v, zc, True, bool(visible), surf)


def keypoint_region_points(depth_m: np.ndarray, calib: CameraCalibration, u: float, v: float, *,
                           radius_px: float = 10.0) -> np.ndarray:
    """(M, 3) float64 world points deprojected from the valid depth pixels whose centre lies
    within ``radius_px`` of (u, v) — the candidate set P_R of the paper."""
    intr = calib.intrinsics
    if depth_m.shape[:2] != (intr.height, intr.width):
        raise ValueError(f"camera {calib.name}: depth shape {depth_m.shape} does not match "
                         f"intrinsics {intr.width}x{intr.height}")
    if not (math.isfinite(u) and math.isfinite(v)):
        return np.zeros((0, 3))
    rc = geometry.pixels_within_radius(u, v, radius_px, intr.width, intr.height)
    if len(rc) == 0:
        return np.zeros((0, 3))
    d = depth_m[rc[:, 0], rc[:, 1]].astype(np.float64)
    ok = np.isfinite(d) & (d > 0)
    rc, d = rc[ok], d[ok]
    cam = geometry.deproject(np.stack([rc[:, 1], rc[:, 0]], axis=1).astype(np.float64), d, intr)
    return calib.T_world_camera.transform_points(cam)


def keypoint_mask(points_world: np.ndarray, depth_m: np.ndarray, calib: CameraCalibration, u: float,
                  v: float, *, radius_px: float = 10.0, match_m: float = 0.01) -> np.ndarray:
    """(N,) bool mask over ``points_world`` (N, 3): True for points within ``match_m`` metres of
    a point of :func:`keypoint_region_points`. All False when the keypoint has no valid depth
    around it (e.g. out of frame). The KD-tree is built on the small region (hundreds of
    points), and the cloud queries it, which keeps 20k points at a few milliseconds."""
    pts = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
    region = keypoint_region_points(depth_m, calib, u, v, radius_px=radius_px)
    if len(region) == 0 or len(pts) == 0:
        return np.zeros(len(pts), dtype=bool)
    # Pre-filter with the region's bounding box: most of the cloud is far away.
    lo, hi = region.min(axis=0) - match_m, region.max(axis=0) + match_m
    near = np.all((pts >= lo) & (pts <= hi), axis=1)
    mask = np.zeros(len(pts), dtype=bool)
    if near.any():
        dist, _ = cKDTree(region).query(pts[near], k=1, distance_upper_bound=match_m)
        mask[np.flatnonzero(near)] = np.isfinite(dist)
    return mask
