"""Hardware interfaces. The PyBullet workcell and real backends both satisfy these.

Everything crossing this boundary is a typed record from :mod:`kite_data.records`.
"""

from __future__ import annotations

from typing import Callable, Protocol, runtime_checkable

from kite_data.records import CameraCalibration, Pose, RGBDFrame, RobotState

TickCallback = Callable[[RobotState], None]


@runtime_checkable
class Camera(Protocol):
    """A calibrated RGB-D camera."""

    name: str

    def calibration(self) -> CameraCalibration:
        """Intrinsics and ``T_world_camera`` (OpenCV optical frame)."""
        ...

    def capture(self) -> RGBDFrame:
        """Grab one frame now (blocking); stamped with the robot clock."""
        ...


@runtime_checkable
class Robot(Protocol):
    """A 7-DoF arm with a parallel gripper, commanded in end-effector space (world frame)."""

    name: str

    def now_ns(self) -> int:
        """The clock every record is stamped with (sim time in sim, wall time on hardware)."""
        ...

    def state(self) -> RobotState:
        ...

    def move_to(self, pose: Pose, *, speed: float = 0.15, linear: bool = True) -> bool:
        """Move the end effector to ``pose`` (``T_world_ee``); blocking. Returns whether the
        target was reached within tolerance. ``linear`` = straight Cartesian line, else a
        joint-space move (for large reorientations)."""
        ...

    def set_gripper(self, *, close: bool, width: float | None = None) -> float:
        """Open (to ``width`` or fully) or close with grasp force; blocking. Returns the
        finger opening in metres once settled."""
        ...

    def home(self) -> None:
        """Go to the home configuration, gripper open."""
        ...

    def set_tick_callback(self, callback: TickCallback | None) -> None:
        """Called from the control loop with the current state at the control rate, so a
        recorder can log proprioception while a blocking motion runs."""
        ...
