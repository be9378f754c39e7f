"""Multi-view point-cloud fusion: deproject every camera's depth into the world, crop to the
workspace, voxel-downsample (open3d) and sample a fixed number of points.

The skill policy sees a fixed-size cloud (the paper uses 20k points), so :func:`fuse_frames`
always returns exactly ``n_points``. Sampling is seeded by the caller's generator; the builder
derives it from the episode id and step so rebuilds are identical.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from kite_data import geometry
from kite_data.records import CameraCalibration, RGBDFrame

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class WorkspaceBox:
    """Axis-aligned crop box in the world frame (metres), inclusive.

    The default covers the table top in front of a Panda whose base sits at (0, 0, 0.625) on a
    table top at z = 0.625: x 0.15..1.0 m ahead of the base (beyond the robot's own base and
    links), y -0.6..0.6 m either side, and z 0.60..1.30 m — from just below the table surface
    (so the table itself is kept as context) to above the cabinet's top drawer.
    """

    lo: tuple[float, float, float] = (0.15, -0.6, 0.60)
    hi: tuple[float, float, float] = (1.0, 0.6, 1.30)

    def __post_init__(self) -> None:
        if any(not (a < b) for a, b in zip(self.lo, self.hi)):
            raise ValueError(f"WorkspaceBox: lo {self.lo} must be below hi {self.hi} on every axis")

    def contains(self, xyz: np.ndarray) -> np.ndarray:
        """(N,) bool for (N, 3) points."""
        return np.all((xyz >= np.asarray(self.lo)) & (xyz <= np.asarray(self.hi)), axis=1)


@dataclass(frozen=True)
class PointCloud:
    """xyz (N, 3) float32 world metres; rgb (N, 3) uint8."""

    xyz: np.ndarray
    rgb: np.ndarray

    def __post_init__(self) -> None:
        if self.xyz.shape != self.rgb.shape or self.xyz.ndim != 2 or self.xyz.shape[1] != 3:
            raise ValueError(f"PointCloud: xyz {self.xyz.shape} and rgb {self.rgb.shape} must both be (N, 3)")


def frame_to_world_points(frame: RGBDFrame, calib: CameraCalibration, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Deproject one RGB-D frame -> ((M, 3) float64 world points, (M, 3) uint8 colours)."""
    intr = calib.intrinsics
    if frame.depth_m.shape != (intr.height, intr.width):
        raise ValueError(f"camera {frame.camera}: depth {frame.depth_m.shape} does not match calibration "
                         f"{intr.width}x{intr.height}")
    depth = np.where(np.isfinite(frame.depth_m), frame.depth_m, 0.0)
    cam, rc = geometry.depth_to_points(depth, intr, stride=stride)
    return calib.T_world_camera.transform_points(cam), frame.rgb[rc[:, 0], rc[:, 1]]


def voxel_downsample(xyz: np.ndarray, rgb: np.ndarray, voxel_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Average points (and colours) per voxel with open3d; output sorted by position so the
    order (and so the seeded sample after it) does not depend on hash-map iteration."""
    import open3d as o3d  # deferred: importing open3d costs ~2 s, and most importers never fuse

    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(np.asarray(xyz, dtype=np.float64))
    pcd.colors = o3d.utility.Vector3dVector(np.asarray(rgb, dtype=np.float64) / 255.0)
    down = pcd.voxel_down_sample(voxel_m)
    pts = np.asarray(down.points)
    cols = np.clip(np.round(np.asarray(down.colors) * 255.0), 0, 255).astype(np.uint8)
    order = np.lexsort((pts[:, 2], pts[:, 1], pts[:, 0]))
    return pts[order], cols[order]


def sample_points(xyz: np.ndarray, rgb: np.ndarray, n_points: int, rng: np.random.Generator) -> PointCloud:
    """Exactly n_points: a random subset without replacement when there are enough points;
    otherwise every point once plus random repeats (duplicates change nothing geometric for
    PointNet++ and keep the tensor shape fixed)."""
    m = len(xyz)
    if m == 0:
        raise ValueError("cannot sample from an empty point cloud")
    if m >= n_points:
        idx = np.sort(rng.choice(m, size=n_points, replace=False))
    else:
        idx = np.concatenate([np.arange(m), rng.choice(m, size=n_points - m, replace=True)])
    return PointCloud(xyz[idx].astype(np.float32), rgb[idx].astype(np.uint8))


def fuse_frames(frames: Sequence[RGBDFrame], calibrations: Mapping[str, CameraCalibration], *,
                box: WorkspaceBox = WorkspaceBox(), voxel_m: float = 0.004, n_points: int = 20000,
                rng: np.random.Generator) -> PointCloud:
    """Fuse RGB-D frames of calibrated cameras into one world-frame cloud of exactly n_points.

    Deproject every valid depth pixel, transform to the world, keep points inside ``box``,
    voxel-downsample at ``voxel_m`` (averaging colours), then :func:`sample_points`. Raises
    ValueError naming the camera when a frame has no calibration, or when nothing is left
    inside the box.
    """
    if not frames:
        raise ValueError("fuse_frames: no frames given")
    xyzs, rgbs = [], []
    for frame in frames:
        calib = calibrations.get(frame.camera)
        if calib is None:
            raise ValueError(f"fuse_frames: no calibration for camera {frame.camera!r} "
                             f"(have {sorted(calibrations)})")
        xyz, rgb = frame_to_world_points(frame, calib)
        keep = box.contains(xyz)
        xyzs.append(xyz[keep])
        rgbs.append(rgb[keep])
    xyz, rgb = np.concatenate(xyzs), np.concatenate(rgbs)
    if len(xyz) == 0:
        raise ValueError(f"fuse_frames: no points of cameras {[f.camera for f in frames]} inside "
                         f"the workspace box lo={box.lo} hi={box.hi}")
    if voxel_m > 0:
        xyz, rgb = voxel_downsample(xyz, rgb, voxel_m)
    if len(xyz) < n_points:
        log.debug("fused cloud has %d points < %d requested; repeating points", len(xyz), n_points)
    return sample_points(xyz, rgb, n_points, rng)
