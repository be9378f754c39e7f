"""A calibrated simulated RGB-D camera: a :class:`robot.protocols.Camera` on a :class:`SimWorld`.

Calibration (verified by ray casting in tests/robot/test_sim_core.py; notes/sim_pybullet.md §2):

* ``fx = P[0,0]·W/2``, ``fy = P[1,1]·H/2`` from PyBullet's projection matrix ``P``.
* Principal point depends on the renderer actually active in the world, in our convention
  (the centre of ``array[i, j]`` is pixel ``(u, v) = (j, i)``):
  EGL/OpenGL samples true pixel centres -> ``(W/2 - 0.5, H/2 - 0.5)``;
  TinyRenderer samples pixel corners and flips rows -> ``(W/2, H/2 - 1)``.
* ``T_world_camera = inv(diag(1, -1, -1, 1) · V)`` (GL camera -> OpenCV optical frame).
* Metric depth along the optical axis ``z = far·near / (far - (far - near)·zbuffer)``;
  background (nothing within ``far``) -> 0 (invalid).
"""

from __future__ import annotations

import logging
from typing import Sequence

import numpy as np
import pybullet

from kite_data.records import CameraCalibration, CameraIntrinsics, Pose, RGBDFrame
from robot.sim.world import SimWorld, quiet_c_output

log = logging.getLogger(__name__)

_GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])


class SimCamera:
    """A fixed pinhole RGB-D camera looking from ``eye`` at ``target``; satisfies
    :class:`robot.protocols.Camera`. Images are (height, width)."""

    def __init__(self, world: SimWorld, name: str, eye: Sequence[float], target: Sequence[float],
                 up: Sequence[float] = (0.0, 0.0, 1.0), *, width: int = 640, height: int = 480,
                 fov_deg: float = 60.0, near: float = 0.05, far: float = 4.0,
                 shadows: bool = False) -> None:
        if width <= 0 or height <= 0:
            raise ValueError(f"camera {name}: invalid size {width}x{height}")
        if not (0 < near < far):
            raise ValueError(f"camera {name}: need 0 < near < far, got near={near} far={far}")
        if not (1.0 <= fov_deg <= 170.0):
            raise ValueError(f"camera {name}: fov_deg={fov_deg} outside [1, 170]")
        self.world = world
        self.name = name
        self.width, self.height = int(width), int(height)
        self.fov_deg, self.near, self.far = float(fov_deg), float(near), float(far)
        self.eye = tuple(float(x) for x in eye)
        self.target = tuple(float(x) for x in target)
        self.up = tuple(float(x) for x in up)
        self.shadows = bool(shadows)
        p = world.p
        self._view = p.computeViewMatrix(self.eye, self.target, self.up)
        self._proj = p.computeProjectionMatrixFOV(self.fov_deg, self.width / self.height,
                                                  self.near, self.far)
        self._calib = self._compute_calibration()

    # -- calibration -------------------------------------------------------------------------
    @property
    def view_matrix(self) -> np.ndarray:
        """4x4 GL view matrix V (world -> GL camera), column-major as PyBullet returns it."""
        return np.array(self._view).reshape(4, 4, order="F")

    @property
    def projection_matrix(self) -> np.ndarray:
        return np.array(self._proj).reshape(4, 4, order="F")

    def _compute_calibration(self) -> CameraCalibration:
        P = self.projection_matrix
        W, H = self.width, self.height
        fx, fy = P[0, 0] * W / 2.0, P[1, 1] * H / 2.0
        if self.world.renderer == "egl":
            cx, cy = W / 2.0 - 0.5, H / 2.0 - 0.5
        else:
            cx, cy = W / 2.0, H / 2.0 - 1.0
        T_cam_world = _GL_TO_CV @ self.view_matrix
        return CameraCalibration(self.name, CameraIntrinsics(W, H, fx, fy, cx, cy),
                                 Pose.from_matrix(np.linalg.inv(T_cam_world)))

    def calibration(self) -> CameraCalibration:
        return self._calib

    # -- rendering ---------------------------------------------------------------------------
    def _render(self, segmentation: bool):
        p = self.world.p
        if segmentation:
            flags = pybullet.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX
        else:
            flags = pybullet.ER_NO_SEGMENTATION_MASK
        renderer = (pybullet.ER_BULLET_HARDWARE_OPENGL if self.world.renderer == "egl"
                    else pybullet.ER_TINY_RENDERER)
        args = dict(shadow=int(self.shadows), flags=flags, renderer=renderer)
        if self.world.renderer == "egl":
            # The plugin printf()s its GL vendor on early renders (the 2nd, measured); a few
            # syscalls per render is nothing next to the render itself.
            with quiet_c_output((1,)):
                out = p.getCameraImage(self.width, self.height, self._view, self._proj, **args)
        else:
            out = p.getCameraImage(self.width, self.height, self._view, self._proj, **args)
        _, _, rgba, zbuf, seg = out
        return rgba, zbuf, seg

    def _frame(self, rgba, zbuf) -> RGBDFrame:
        H, W = self.height, self.width
        rgb = np.ascontiguousarray(np.asarray(rgba, dtype=np.uint8).reshape(H, W, 4)[:, :, :3])
        zb = np.asarray(zbuf, dtype=np.float64).reshape(H, W)
        n, f = self.near, self.far
        depth = f * n / (f - (f - n) * zb)
        depth[(zb >= 1.0 - 1e-7) | (depth >= f * (1 - 1e-6))] = 0.0
        return RGBDFrame(self.name, self.world.now_ns(), rgb, depth.astype(np.float32))

    @staticmethod
    def _split_seg(seg, H: int, W: int) -> tuple[np.ndarray, np.ndarray]:
        s = np.asarray(seg, dtype=np.int64).reshape(H, W)
        bg = s < 0
        obj = np.where(bg, -1, s & 0xFFFFFF).astype(np.int32)
        link = np.where(bg, -1, (s >> 24) - 1).astype(np.int32)
        return obj, link

    def capture(self) -> RGBDFrame:
        """Render RGB + metric depth now, stamped with the sim clock."""
        rgba, zbuf, _ = self._render(segmentation=False)
        return self._frame(rgba, zbuf)

    def capture_segmentation(self) -> tuple[np.ndarray, np.ndarray]:
        """(body id (H, W) int32, link index (H, W) int32); background is -1 in both, and a
        body's base link is also -1 in the link image (check the body image first).
        Visual-only geometry (e.g. table legs) is segmented too."""
        _, _, seg = self._render(segmentation=True)
        return self._split_seg(seg, self.height, self.width)

    def capture_with_segmentation(self) -> tuple[RGBDFrame, np.ndarray, np.ndarray]:
        """One render giving the frame and its segmentation (cheaper than two renders)."""
        rgba, zbuf, seg = self._render(segmentation=True)
        obj, link = self._split_seg(seg, self.height, self.width)
        return self._frame(rgba, zbuf), obj, link
