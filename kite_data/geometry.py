"""Pure geometry: quaternions (xyzw), rigid transforms, pinhole projection/deprojection.

Camera frame is OpenCV (x right, y down, z forward). Pixel (u, v) = (column, row) with the
centre of array element ``[i, j]`` at ``(u, v) = (j, i)``; see :mod:`kite_data.records`.
No I/O here, so everything is unit- and property-tested.
"""

from __future__ import annotations

import numpy as np

from kite_data.records import CameraCalibration, CameraIntrinsics


def quat_to_matrix(q_xyzw: np.ndarray) -> np.ndarray:
    """(4,) or (N, 4) xyzw quaternion -> (3, 3) or (N, 3, 3) rotation matrix."""
    q = np.asarray(q_xyzw, dtype=np.float64)
    single = q.ndim == 1
    q = np.atleast_2d(q)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    R = np.empty((len(q), 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - z * w)
    R[:, 0, 2] = 2 * (x * z + y * w)
    R[:, 1, 0] = 2 * (x * y + z * w)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - x * w)
    R[:, 2, 0] = 2 * (x * z - y * w)
    R[:, 2, 1] = 2 * (y * z + x * w)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R[0] if single else R


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix -> (4,) xyzw unit quaternion with w >= 0.

    Shepperd's method: picks the largest diagonal term, so it is stable at 180° rotations
    (a copysign formula is not; see notes/sim_pybullet.md pitfall 4).
    """
    R = np.asarray(R, dtype=np.float64)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    diag = (tr, R[0, 0], R[1, 1], R[2, 2])
    k = int(np.argmax(diag))
    if k == 0:
        s = 2.0 * np.sqrt(max(1.0 + tr, 0.0))
        q = np.array([(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, s / 4])
    elif k == 1:
        s = 2.0 * np.sqrt(max(1.0 + R[0, 0] - R[1, 1] - R[2, 2], 0.0))
        q = np.array([s / 4, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s])
    elif k == 2:
        s = 2.0 * np.sqrt(max(1.0 - R[0, 0] + R[1, 1] - R[2, 2], 0.0))
        q = np.array([(R[0, 1] + R[1, 0]) / s, s / 4, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s])
    else:
        s = 2.0 * np.sqrt(max(1.0 - R[0, 0] - R[1, 1] + R[2, 2], 0.0))
        q = np.array([(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, s / 4, (R[1, 0] - R[0, 1]) / s])
    q = q / np.linalg.norm(q)
    return -q if q[3] < 0 else q


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b of xyzw quaternions (rotation b first, then a)."""
    ax, ay, az, aw = np.asarray(a, dtype=np.float64)
    bx, by, bz, bw = np.asarray(b, dtype=np.float64)
    return np.array([
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ])


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    return np.array([-q[0], -q[1], -q[2], q[3]])


def quat_angle(a: np.ndarray, b: np.ndarray) -> float:
    """Angle in radians between two orientations, sign-invariant (q and -q are equal)."""
    a = np.asarray(a, dtype=np.float64) / np.linalg.norm(a)
    b = np.asarray(b, dtype=np.float64) / np.linalg.norm(b)
    d = min(1.0, abs(float(np.dot(a, b))))
    return 2.0 * float(np.arccos(d))


def slerp(a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray:
    """Spherical interpolation between xyzw quaternions along the short arc."""
    a = np.asarray(a, dtype=np.float64) / np.linalg.norm(a)
    b = np.asarray(b, dtype=np.float64) / np.linalg.norm(b)
    d = float(np.dot(a, b))
    if d < 0:
        b, d = -b, -d
    if d > 0.9995:
        q = a + t * (b - a)
        return q / np.linalg.norm(q)
    th = np.arccos(d)
    return (np.sin((1 - t) * th) * a + np.sin(t * th) * b) / np.sin(th)


def transform_points(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to (N, 3) points."""
    pts = np.asarray(pts, dtype=np.float64)
    return pts @ T[:3, :3].T + T[:3, 3]


def project(points_cam: np.ndarray, intr: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Project (N, 3) camera-frame points -> ((N, 2) uv pixels, (N,) depth z in metres).

    Points with z <= 0 get uv = NaN. Distortion is not applied (sim cameras have none;
    undistort real images before labeling).
    """
    p = np.atleast_2d(np.asarray(points_cam, dtype=np.float64))
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # tiny |z| -> inf, not a warning
        u = intr.fx * p[:, 0] / z + intr.cx
        v = intr.fy * p[:, 1] / z + intr.cy
    uv = np.stack([u, v], axis=1)
    uv[z <= 0] = np.nan
    return uv, z


def deproject(uv: np.ndarray, depth_m: np.ndarray, intr: CameraIntrinsics) -> np.ndarray:
    """Lift (N, 2) pixels with (N,) depths (metres along z) to (N, 3) camera-frame points."""
    uv = np.atleast_2d(np.asarray(uv, dtype=np.float64))
    z = np.asarray(depth_m, dtype=np.float64).reshape(-1)
    x = (uv[:, 0] - intr.cx) / intr.fx * z
    y = (uv[:, 1] - intr.cy) / intr.fy * z
    return np.stack([x, y, z], axis=1)


def project_world(points_world: np.ndarray, calib: CameraCalibration) -> tuple[np.ndarray, np.ndarray]:
    """Project world points through a calibrated camera -> (uv (N, 2), depth z (N,))."""
    T_cam_world = np.linalg.inv(calib.T_world_camera.matrix())
    return project(transform_points(T_cam_world, points_world), calib.intrinsics)


def in_frame(uv: np.ndarray, intr: CameraIntrinsics) -> np.ndarray:
    """(N,) bool: pixel centre lies inside the image (rounded pixel index is valid)."""
    uv = np.atleast_2d(uv)
    ok = np.all(np.isfinite(uv), axis=1)
    j = np.where(ok, np.round(uv[:, 0]), -1)
    i = np.where(ok, np.round(uv[:, 1]), -1)
    return ok & (j >= 0) & (j < intr.width) & (i >= 0) & (i < intr.height)


def depth_to_points(depth_m: np.ndarray, intr: CameraIntrinsics, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Deproject every valid depth pixel -> ((M, 3) camera-frame points, (M, 2) int (row, col)).

    stride subsamples the pixel grid (1 = every pixel).
    """
    d = np.asarray(depth_m, dtype=np.float32)[::stride, ::stride]
    rows, cols = np.nonzero(d > 0)
    z = d[rows, cols].astype(np.float64)
    rows, cols = rows * stride, cols * stride
    uv = np.stack([cols, rows], axis=1).astype(np.float64)
    return deproject(uv, z, intr), np.stack([rows, cols], axis=1)


def pixels_within_radius(u: float, v: float, radius_px: float, width: int, height: int) -> np.ndarray:
    """(M, 2) int (row, col) of pixels whose centre lies within radius_px of (u, v)."""
    r = int(np.ceil(radius_px))
    j0, j1 = max(0, int(np.floor(u)) - r), min(width - 1, int(np.ceil(u)) + r)
    i0, i1 = max(0, int(np.floor(v)) - r), min(height - 1, int(np.ceil(v)) + r)
    if j1 < j0 or i1 < i0:
        return np.zeros((0, 2), dtype=np.int64)
    ii, jj = np.mgrid[i0:i1 + 1, j0:j1 + 1]
    keep = (jj - u) ** 2 + (ii - v) ** 2 <= radius_px ** 2
    return np.stack([ii[keep], jj[keep]], axis=1)
