"""Pure drawing and scene geometry for the app: where an image pixel lies on the viser image
plane, which pixel a click ray hits, the keypoint overlay drawn into the image, and how the
fused cloud is placed beside the image.

Image plane: ``scene.add_image(name, rgb, render_width=W/H, render_height=1)`` at the scene
origin. viser rotates the image mesh by pi about x, so its local frame is OpenCV-like: +x right,
+y down, plane z = 0, viewed along +z; texture column j spans x in
[j, j+1] / W * render_width - render_width / 2. With the kite_data pixel convention (centre of
column j at u = j) that gives ``x = ((u + 0.5) / W - 0.5) * render_width``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import cv2
import numpy as np

from kite_data.records import CameraCalibration

ACTIVE = (255, 40, 40)
OTHER = (255, 170, 0)
PROJECTED = (0, 220, 255)
MASKED = np.array([255, 0, 0], dtype=np.uint8)


@dataclass(frozen=True)
class ImagePlane:
    """An image of width x height pixels shown at the scene origin, render height 1."""

    width: int
    height: int

    @property
    def render_width(self) -> float:
        return self.width / self.height

    @property
    def render_height(self) -> float:
        return 1.0

    def pixel_to_local(self, u: float, v: float) -> tuple[float, float]:
        return (((u + 0.5) / self.width - 0.5) * self.render_width,
                ((v + 0.5) / self.height - 0.5) * self.render_height)

    def local_to_pixel(self, x: float, y: float) -> tuple[float, float]:
        return ((x / self.render_width + 0.5) * self.width - 0.5,
                (y / self.render_height + 0.5) * self.height - 0.5)

    def ray_to_pixel(self, origin: Sequence[float], direction: Sequence[float]) -> tuple[float, float] | None:
        """Pixel where a world ray meets the plane z = 0; None when parallel or behind."""
        o, d = np.asarray(origin, float), np.asarray(direction, float)
        if abs(d[2]) < 1e-12:
            return None
        t = -o[2] / d[2]
        if t < 0:
            return None
        p = o + t * d
        return self.local_to_pixel(float(p[0]), float(p[1]))

    def contains(self, u: float, v: float) -> bool:
        return -0.5 <= u < self.width - 0.5 and -0.5 <= v < self.height - 0.5

    def clamp(self, u: float, v: float) -> tuple[float, float]:
        return (min(max(u, -0.5), self.width - 0.5 - 1e-6), min(max(v, -0.5), self.height - 0.5 - 1e-6))


def display_scale(width: int, min_width: int = 640) -> int:
    """Integer upscale so small sim images still get crisp markers."""
    return max(1, int(np.ceil(min_width / width)))


@dataclass(frozen=True)
class Marker:
    u: float
    v: float
    number: int
    active: bool
    projected: bool


def draw_overlay(rgb: np.ndarray, markers: Sequence[Marker], radius_px: float) -> np.ndarray:
    """Copy of rgb (upscaled by :func:`display_scale`) with a ring of the mask radius, a cross
    and the label number at each keypoint."""
    h, w = rgb.shape[:2]
    k = display_scale(w)
    img = cv2.resize(rgb, (w * k, h * k), interpolation=cv2.INTER_NEAREST) if k > 1 else rgb.copy()
    shift = 4  # sub-pixel drawing: coordinates in 1/16 px
    for m in markers:
        colour = ACTIVE if m.active else (PROJECTED if m.projected else OTHER)
        cx, cy = (m.u + 0.5) * k - 0.5, (m.v + 0.5) * k - 0.5
        c = (int(round(cx * 16)), int(round(cy * 16)))
        cv2.circle(img, c, int(round(max(radius_px * k, 3) * 16)), colour, 2 if m.active else 1,
                   cv2.LINE_AA, shift)
        arm = 6 * 16
        cv2.line(img, (c[0] - arm, c[1]), (c[0] + arm, c[1]), colour, 1, cv2.LINE_AA, shift)
        cv2.line(img, (c[0], c[1] - arm), (c[0], c[1] + arm), colour, 1, cv2.LINE_AA, shift)
        cv2.putText(img, str(m.number), (int(cx) + 8, int(cy) - 8), cv2.FONT_HERSHEY_SIMPLEX,
                    0.5, colour, 1, cv2.LINE_AA)
    return img


@dataclass(frozen=True)
class CloudPlacement:
    """The cloud in the grounding camera's axes (so it looks like the image from the default
    view), centred on its median depth and scaled so a plane at that depth is as tall as the
    image; shown at ``offset`` to the right of the image, turned ``yaw`` rad about the image y
    axis so depth shows."""

    T_cam_world: np.ndarray  # 4x4
    centre: np.ndarray  # (3,) in camera axes
    scale: float
    offset: np.ndarray  # (3,) scene position of the cloud node
    yaw: float = -0.5

    @property
    def wxyz(self) -> tuple[float, float, float, float]:
        return (float(np.cos(self.yaw / 2)), 0.0, float(np.sin(self.yaw / 2)), 0.0)

    def to_node(self, xyz_world: np.ndarray) -> np.ndarray:
        """(N, 3) world points -> (N, 3) float32 in the cloud node's frame."""
        p = np.asarray(xyz_world, float) @ self.T_cam_world[:3, :3].T + self.T_cam_world[:3, 3]
        return ((p - self.centre) * self.scale).astype(np.float32)


def place_cloud(xyz_world: np.ndarray, calib: CameraCalibration, plane: ImagePlane,
                gap: float = 0.25) -> CloudPlacement:
    T_cam_world = np.linalg.inv(calib.T_world_camera.matrix())
    p = np.asarray(xyz_world, float) @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    z_med = float(np.median(p[:, 2])) if len(p) else 1.0
    z_med = z_med if z_med > 1e-6 else 1.0
    intr = calib.intrinsics
    scale = intr.fy / (intr.height * z_med)  # frame height at z_med -> 1 scene unit
    centre = np.array([(intr.width / 2 - 0.5 - intr.cx) / intr.fx * z_med,
                       (intr.height / 2 - 0.5 - intr.cy) / intr.fy * z_med, z_med])
    offset = np.array([plane.render_width + gap, 0.0, 0.0])
    return CloudPlacement(T_cam_world, centre, scale, offset)


def highlight(rgb: np.ndarray, mask: np.ndarray) -> np.ndarray:
    out = np.array(rgb, dtype=np.uint8, copy=True)
    if mask.size:
        out[mask] = MASKED
    return out


def initial_view(which: str, aspect: float = 4 / 3, gap: float = 0.25, canvas_aspect: float = 1.6,
                 fov: float = float(np.deg2rad(50.0)), margin: float = 1.08) -> tuple[tuple, tuple]:
    """Camera (position, look_at) that fits the image, the cloud, or both into a canvas of
    ``canvas_aspect`` (width / height) with vertical ``fov``. OpenCV axes: the camera looks
    along +z at the image plane z = 0 (the cloud sits to the right of the image)."""
    if which == "Image":
        x, half_w, half_h = 0.0, aspect / 2, 0.5
    elif which == "3D":
        x, half_w, half_h = aspect + gap, aspect / 2 + 0.15, 0.65  # the cloud is turned: some depth
    else:
        x, half_w, half_h = (aspect + gap) / 2, aspect + gap / 2 + 0.1, 0.6
    t = np.tan(fov / 2)
    dist = margin * max(half_h / t, half_w / (t * max(canvas_aspect, 0.2)))
    return (float(x), 0.0, -float(dist)), (float(x), 0.0, 0.0)
