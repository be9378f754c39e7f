"""Typed records that cross package boundaries.

Conventions (fixed once, here):

* Units: metres, radians; timestamps are integer nanoseconds (MCAP ``log_time``).
* Quaternions are ``xyzw`` (PyBullet/scipy order) everywhere in our records.
* Poses: ``T_a_b`` maps points expressed in frame ``b`` into frame ``a``; a :class:`Pose`
  stored under the name ``T_world_camera`` is the camera's pose in the world.
* Camera frame: OpenCV (x right, y down, z forward).
* Pixels ``(u, v)`` = (column, row), continuous; the *centre* of array element
  ``[row i, col j]`` is ``(u, v) = (j, i)`` (integer-centre convention, as OpenCV).
* Depth: float32 metres in memory (0 = invalid), uint16 millimetres on disk.

Arrays inside the records are treated as immutable; construct new records rather than
writing into them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Pose:
    """A rigid transform ``T_a_b``: position (3,) float64 metres, quat_xyzw (4,) float64 unit."""

    position: np.ndarray
    quat_xyzw: np.ndarray

    def __post_init__(self) -> None:
        p = np.asarray(self.position, dtype=np.float64).reshape(3)
        q = np.asarray(self.quat_xyzw, dtype=np.float64).reshape(4)
        n = float(np.linalg.norm(q))
        if not np.all(np.isfinite(p)) or not np.all(np.isfinite(q)) or n < 1e-9:
            raise ValueError(f"invalid pose: position={p.tolist()} quat_xyzw={q.tolist()}")
        object.__setattr__(self, "position", p)
        object.__setattr__(self, "quat_xyzw", q / n)

    @staticmethod
    def identity() -> "Pose":
        return Pose(np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]))

    @staticmethod
    def from_matrix(T: np.ndarray) -> "Pose":
        from kite_data.geometry import matrix_to_quat

        T = np.asarray(T, dtype=np.float64)
        return Pose(T[:3, 3].copy(), matrix_to_quat(T[:3, :3]))

    def matrix(self) -> np.ndarray:
        """4x4 homogeneous float64 matrix."""
        from kite_data.geometry import quat_to_matrix

        T = np.eye(4)
        T[:3, :3] = quat_to_matrix(self.quat_xyzw)
        T[:3, 3] = self.position
        return T

    def inverse(self) -> "Pose":
        return Pose.from_matrix(np.linalg.inv(self.matrix()))

    def __matmul__(self, other: "Pose") -> "Pose":
        """Composition: ``T_a_b @ T_b_c = T_a_c``."""
        return Pose.from_matrix(self.matrix() @ other.matrix())

    def transform_points(self, pts: np.ndarray) -> np.ndarray:
        """Apply to (N, 3) points; returns (N, 3) float64."""
        T = self.matrix()
        return np.asarray(pts, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics (OpenCV model). ``distortion`` = (k1, k2, p1, p2, k3), zero in sim."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"invalid image size {self.width}x{self.height}")
        for name in ("fx", "fy", "cx", "cy"):
            val = float(getattr(self, name))
            if not np.isfinite(val) or (name in ("fx", "fy") and val <= 0):
                raise ValueError(f"invalid intrinsics: {name}={val}")

    @property
    def K(self) -> np.ndarray:
        """3x3 float64 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @staticmethod
    def from_K(K: np.ndarray, width: int, height: int, distortion=(0.0,) * 5) -> "CameraIntrinsics":
        K = np.asarray(K, dtype=np.float64).reshape(3, 3)
        return CameraIntrinsics(int(width), int(height), float(K[0, 0]), float(K[1, 1]),
                                float(K[0, 2]), float(K[1, 2]), tuple(float(d) for d in distortion))


@dataclass(frozen=True)
class CameraCalibration:
    """A calibrated camera: intrinsics plus its pose in the world (``T_world_camera``)."""

    name: str
    intrinsics: CameraIntrinsics
    T_world_camera: Pose


@dataclass(frozen=True)
class RGBDFrame:
    """One RGB-D capture.

    rgb: (H, W, 3) uint8; depth_m: (H, W) float32 metres along the optical axis, 0 = invalid.
    """

    camera: str
    stamp_ns: int
    rgb: np.ndarray
    depth_m: np.ndarray

    def __post_init__(self) -> None:
        if self.rgb.ndim != 3 or self.rgb.shape[2] != 3 or self.rgb.dtype != np.uint8:
            raise ValueError(f"camera {self.camera}: rgb must be (H,W,3) uint8, got "
                             f"{self.rgb.shape} {self.rgb.dtype}")
        if self.depth_m.shape != self.rgb.shape[:2]:
            raise ValueError(f"camera {self.camera}: depth shape {self.depth_m.shape} != "
                             f"rgb shape {self.rgb.shape[:2]}")


@dataclass(frozen=True)
class RobotState:
    """Proprioception at one instant.

    joint_positions: (n,) float64 rad (arm joints, then finger joints in metres);
    ee_pose: ``T_world_ee``; gripper_width: finger opening in metres.
    """

    stamp_ns: int
    joint_positions: np.ndarray
    ee_pose: Pose
    gripper_width: float
    gripper_closed: bool
    joint_names: tuple[str, ...] = ()


@dataclass(frozen=True)
class WaypointMark:
    """A waypoint the demonstrator marked during teaching.

    ``pose`` is the end-effector pose ``T_world_ee`` at the mark. ``step`` is the skill
    segment (0 = first skill of the task), ``skill`` its label. ``observation_ns`` is the log
    time of the camera frames that form this step's observation (the frames the models see
    before the step executes). ``target`` names the object/part/drawer the waypoint acts on
    (e.g. "lemon", "hammer:handle", "drawer:top") — privileged sim info, "" on real robots.
    """

    index: int
    step: int
    skill: str
    stamp_ns: int
    pose: Pose
    gripper_width: float
    gripper_closed: bool
    observation_ns: int
    target: str = ""


@dataclass(frozen=True)
class Instruction:
    """The language instruction of an episode and the skill labels it decomposes into."""

    stamp_ns: int
    text: str
    skills: tuple[str, ...]
    task: str


@dataclass(frozen=True)
class EpisodeMeta:
    """Episode-level metadata (MCAP metadata record ``kite.episode``).

    success is None when the recording never finished (killed recorder).
    """

    episode_id: str
    schema_version: str
    robot: str
    cameras: tuple[str, ...]
    grounding_camera: str
    task: str
    skills: tuple[str, ...]
    instruction: str
    seed: int
    tier: int
    scene: str = "{}"
    success: bool | None = None
    finished: bool = False
    extra: dict[str, str] = field(default_factory=dict)
