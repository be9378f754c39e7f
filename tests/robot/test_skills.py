"""Skill controllers: pose helpers (property tests), the motion sequence on a kinematic robot
double (controllers use only the Robot protocol), and real pick/place/open/close in PyBullet."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kite_data.geometry import quat_to_matrix
from kite_data.records import Pose, RobotState
from robot.protocols import Robot
from robot.sim.panda import SimPanda
from robot.skills import (SKILL_CONTROLLERS, SkillParams, along_approach, approach_axis,
                          execute_close, execute_open, execute_pick, execute_place, grasp_angle,
                          horizontal_grasp_pose, top_down_grasp_pose)
from tests.robot.conftest import HANDLE_STANDOFF, TABLE_TOP_Z, add_table, box_urdf, drawer_urdf

angles = st.floats(-math.pi, math.pi, allow_nan=False)


# -- helpers -----------------------------------------------------------------------------------
@given(angles)
def test_top_down_pose_points_down_and_closes_along_yawed_y(yaw):
    R = quat_to_matrix(top_down_grasp_pose((0.1, 0.2, 0.3), yaw).quat_xyzw)
    np.testing.assert_allclose(R[:, 2], [0, 0, -1], atol=1e-9)
    # Closing axis (ee y) is world y turned by yaw (up to the sign the symmetry allows).
    assert abs(np.dot(R[:, 1], [-math.sin(yaw), math.cos(yaw), 0.0])) == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(R) == pytest.approx(1.0)


@given(angles, st.booleans())
def test_horizontal_pose_approaches_along_direction(theta, vertical):
    d = (2.0 * math.cos(theta), 2.0 * math.sin(theta))
    pose = horizontal_grasp_pose((0.5, 0.2, 0.8), d, fingers_vertical=vertical)
    R = quat_to_matrix(pose.quat_xyzw)
    np.testing.assert_allclose(approach_axis(pose), [math.cos(theta), math.sin(theta), 0], atol=1e-9)
    assert abs(R[2, 1]) == pytest.approx(1.0 if vertical else 0.0, abs=1e-9)
    assert np.linalg.det(R) == pytest.approx(1.0)


@settings(max_examples=50)
@given(angles, st.floats(-0.3, 0.3))
def test_along_approach_and_symmetric_angle(yaw, dist):
    pose = top_down_grasp_pose((0.4, 0.0, 0.7), yaw)
    moved = along_approach(pose, dist)
    np.testing.assert_allclose(moved.position, [0.4, 0.0, 0.7 - dist], atol=1e-12)
    assert grasp_angle(pose, top_down_grasp_pose((0, 0, 0), yaw + math.pi)) < 1e-6
    assert grasp_angle(pose, top_down_grasp_pose((0, 0, 0), yaw + math.pi / 2)) == pytest.approx(
        math.pi / 2, abs=1e-6)


def test_horizontal_pose_rejects_zero_direction():
    with pytest.raises(ValueError, match="approach_dir_xy"):
        horizontal_grasp_pose((0, 0, 0), (0.0, 0.0))


# -- controller logic on a kinematic double ----------------------------------------------------
class KinematicRobot:
    """An ideal robot that teleports to every commanded pose and logs the commands."""

    name = "kinematic"

    def __init__(self, pose: Pose) -> None:
        self.pose, self.width, self.closed = pose, 0.08, False
        self.log: list[tuple] = []

    def now_ns(self) -> int:
        return len(self.log)

    def state(self) -> RobotState:
        return RobotState(self.now_ns(), np.zeros(9), self.pose, self.width, self.closed)

    def move_to(self, pose: Pose, *, speed: float = 0.15, linear: bool = True) -> bool:
        self.log.append(("move", pose.position.copy(), linear))
        self.pose = pose
        return True

    def set_gripper(self, *, close: bool, width: float | None = None) -> float:
        self.closed = close
        self.width = 0.0 if close else (0.08 if width is None else width)
        self.log.append(("close" if close else "open",))
        return self.width

    def home(self) -> None:
        pass

    def set_tick_callback(self, callback) -> None:
        pass


def test_pick_sequence_pregrasp_along_approach_then_lift():
    robot = KinematicRobot(top_down_grasp_pose((0.3, 0.0, 1.1), 0.0))
    assert isinstance(robot, Robot)
    wp = top_down_grasp_pose((0.5, -0.1, 0.66), 0.5)
    out = execute_pick(robot, wp)
    assert out.reached and out.skill == "pick"
    kinds = [e[0] for e in robot.log]
    assert kinds[0] == "open" and "close" in kinds
    moves = [e[1] for e in robot.log if e[0] == "move"]
    i_close = kinds.index("close")
    before = [e[1] for e in robot.log[:i_close] if e[0] == "move"]
    np.testing.assert_allclose(before[-2], [0.5, -0.1, 0.71], atol=1e-9)  # pre-grasp 5 cm above
    np.testing.assert_allclose(before[-1], wp.position, atol=1e-9)
    np.testing.assert_allclose(moves[-1], [0.5, -0.1, 0.71], atol=1e-9)  # lifted 5 cm
    # Hover 10 cm above the pre-grasp, then descend: no low sweep across the table.
    np.testing.assert_allclose(before[-3], [0.5, -0.1, 0.81], atol=1e-9)
    assert all(m[2] >= 0.71 - 1e-9 for m in before[:-1])


def test_open_and_close_sequences_follow_the_approach_axis():
    wp = horizontal_grasp_pose((0.5, 0.26, 0.78), (0.0, 1.0))
    robot = KinematicRobot(top_down_grasp_pose((0.3, 0.0, 1.1), 0.0))
    p = SkillParams()
    execute_open(robot, wp, p)
    moves = [e for e in robot.log if e[0] == "move"]
    # Top-down -> horizontal: a joint-space move to hover above the pre-grasp, then descend.
    assert moves[0][2] is False and moves[1][2] is True
    np.testing.assert_allclose(moves[0][1], [0.5, 0.21, 0.88], atol=1e-9)
    ys = [m[1][1] for m in moves[1:]]
    np.testing.assert_allclose(ys[:3], [0.21, 0.26, 0.26 - p.pull_distance], atol=1e-9)
    robot = KinematicRobot(top_down_grasp_pose((0.3, 0.0, 1.1), 0.0))
    execute_close(robot, wp, p)
    assert robot.log[0] == ("close",)
    ys = [e[1][1] for e in robot.log if e[0] == "move"]
    np.testing.assert_allclose(ys[1:3], [0.26 - p.push_distance, 0.26], atol=1e-9)
    assert set(SKILL_CONTROLLERS) == {"pick", "place", "open", "close"}


# -- real physics ------------------------------------------------------------------------------
def test_pick_lifts_box_and_place_releases_it_at_target(tiny_world):
    add_table(tiny_world)
    robot = SimPanda(tiny_world)
    box = tiny_world.load_urdf_text(box_urdf((0.04, 0.04, 0.05)), (0.5, -0.1, TABLE_TOP_Z + 0.025))
    tiny_world.step(60)
    z0 = tiny_world.base_pose(box).position[2]
    out = execute_pick(robot, top_down_grasp_pose((0.5, -0.1, TABLE_TOP_Z + 0.03), 0.3))
    assert out.reached and 0.035 < out.gripper_width < 0.045
    assert tiny_world.base_pose(box).position[2] - z0 >= 0.04
    assert box in robot.grasped_bodies()
    target = np.array([0.4, 0.15, TABLE_TOP_Z + 0.03])
    out = execute_place(robot, top_down_grasp_pose(target, 0.0))
    tiny_world.step(120)
    assert out.reached and box not in robot.grasped_bodies()
    rest = tiny_world.base_pose(box).position
    assert np.linalg.norm(rest[:2] - target[:2]) < 0.01 and abs(rest[2] - z0) < 0.005


def test_open_pulls_drawer_and_close_pushes_it_shut(tiny_world):
    add_table(tiny_world)
    robot = SimPanda(tiny_world)
    handle_z = TABLE_TOP_Z + 0.15
    # Front face at y = 0.30, drawer opening toward -y; the handle bar sits 4 cm in front.
    cab = tiny_world.load_urdf_text(drawer_urdf(), (0.5, 0.305, handle_z), fixed=True)
    tiny_world.p.setJointMotorControl2(cab, 0, tiny_world.p.VELOCITY_CONTROL, force=2.0)
    handle = np.array([0.5, 0.30 - HANDLE_STANDOFF, handle_z])
    out = execute_open(robot, horizontal_grasp_pose(handle, (0.0, 1.0)))
    opened = tiny_world.p.getJointState(cab, 0)[0]
    assert out.reached and opened >= 0.10
    # Close waypoint: the handle pose of the closed drawer; the fingertips stall the push short.
    out = execute_close(robot, horizontal_grasp_pose(handle, (0.0, 1.0)))
    assert out.reached, out.detail
    assert tiny_world.p.getJointState(cab, 0)[0] < 0.005
    assert not robot.grasped_bodies()


def test_open_close_every_drawer_of_the_generated_cabinet(tiny_world):
    """H2's 3-drawer cabinet, placed as the workcell does (front toward -y at y 0.3)."""
    from robot.sim import cabinet

    add_table(tiny_world)
    robot = SimPanda(tiny_world)
    spec = cabinet.make_cabinet(np.random.default_rng(0))
    axis_b = np.asarray(spec.opening_axis, dtype=np.float64)
    yaw = -math.pi / 2 - math.atan2(axis_b[1], axis_b[0])
    base = Pose(np.zeros(3), np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)]))
    centre = base.transform_points(np.array([spec.handle_center[d] for d in spec.drawers]).mean(0)[None])[0]
    base = Pose(np.array([0.5 - centre[0], 0.3 - centre[1], TABLE_TOP_Z]), base.quat_xyzw)
    cab = tiny_world.load_urdf_text(spec.urdf, base.position, base.quat_xyzw, fixed=True)
    cabinet.release_drawers(tiny_world.p, cab, spec)
    joints = cabinet.drawer_joint_indices(tiny_world.p, cab, spec)
    opening = base.matrix()[:3, :3] @ axis_b
    for d in spec.drawers:
        handle = base.transform_points(np.array(spec.handle_center[d])[None])[0]
        grasp = horizontal_grasp_pose(handle, -opening[:2])
        out = execute_open(robot, grasp)
        assert out.reached, (d, out.detail)
        assert tiny_world.p.getJointState(cab, joints[d])[0] >= 0.10, d
        others = [tiny_world.p.getJointState(cab, joints[e])[0] for e in spec.drawers if e != d]
        assert max(others) < 0.01, (d, others)
        out = execute_close(robot, grasp)
        assert out.reached, (d, out.detail)
        assert tiny_world.p.getJointState(cab, joints[d])[0] < 0.005, d
