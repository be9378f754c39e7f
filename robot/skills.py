"""Skill controllers: turn one predicted waypoint (K = 1, as in the KITE paper's tabletop skills)
into a blocking motion sequence on any :class:`robot.protocols.Robot` (sim or real).

End-effector frame convention (``T_world_ee``, the Panda's ``panda_grasptarget``, the point
between the finger pads):

* ``+z`` — **approach axis**: from the hand out through the fingertips, i.e. the direction the
  gripper moves to reach what it grasps. A pre-grasp is the waypoint moved back along ``-z``.
* ``±y`` — **finger-closing axis**: the fingers slide along it.
* ``+x`` = ``y × z``, the normal of the finger plane.

A parallel gripper is symmetric, so ``pose`` and ``pose · Rz(π)`` are the same grasp; robots
may reach either (:class:`robot.sim.panda.SimPanda` picks the one nearer its wrist limits).

Waypoint semantics per skill (what a demonstrator must mark):

* ``pick``  — the grasp pose (fingers open around the object, closing there).
* ``place`` — the pose where the held object should be released, minus ``place_height``:
  the controller releases ``place_height`` above the waypoint.
* ``open``  — the grasp pose on the closed drawer's handle (horizontal approach, fingers
  closing vertically on the bar); the controller pulls ``pull_distance`` back along ``-z``.
* ``close`` — the handle pose *with the drawer closed* (the end of the push); the push starts
  ``push_distance`` back along ``-z`` (about 5 cm in front of a drawer opened 20 cm). The
  closed fingertips (11 mm past the EE) meet the bar first, so the push may stall up to
  ``push_stall`` short of the waypoint and still count as reached.

Success of the task is judged by explicit predicates elsewhere; :class:`SkillOutcome` only says
whether every commanded motion reached its target.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from kite_data.geometry import matrix_to_quat, quat_angle, quat_multiply, quat_to_matrix
from kite_data.records import Pose
from robot.protocols import Robot

log = logging.getLogger(__name__)

_RZ_PI = np.array([0.0, 0.0, 1.0, 0.0])


@dataclass(frozen=True)
class SkillParams:
    """Controller parameters (metres, m/s, radians).

    approach_offset: pre-grasp / retreat distance along the approach axis; lift: rise after a
    pick; place_height: release height above a place waypoint; speed: mean Cartesian speed;
    transit_clearance: moves between distant xy locations rise to (if lower) and traverse to
    this height above the goal before descending onto it; joint_move_angle: reorientations larger than this use a joint-space move;
    pull_distance: drawer pull length (open); push_distance: push length (close);
    push_stall: a push that stops at most this short of its waypoint along the approach axis
    (and within 5 mm across it) still counts as reached: the closed drawer blocked it.
    """

    approach_offset: float = 0.05
    lift: float = 0.05
    place_height: float = 0.05
    speed: float = 0.15
    transit_clearance: float = 0.10
    joint_move_angle: float = math.radians(30.0)
    pull_distance: float = 0.15
    push_distance: float = 0.25
    push_stall: float = 0.03


@dataclass(frozen=True)
class SkillOutcome:
    """skill: label; reached: every commanded motion reached its target; gripper_width:
    opening (m) after the grasp (pick/open) or at the end (place/close); detail: which motion
    failed, "" if none."""

    skill: str
    reached: bool
    gripper_width: float
    detail: str = ""


# -- pose helpers ------------------------------------------------------------------------------
def _pose_from_axes(position: Sequence[float], x: np.ndarray, y: np.ndarray, z: np.ndarray) -> Pose:
    return Pose(np.asarray(position, dtype=np.float64), matrix_to_quat(np.stack([x, y, z], axis=1)))


def top_down_grasp_pose(position: Sequence[float], yaw: float) -> Pose:
    """Approach straight down (ee z = world -z). ``R = Rz(yaw) · Rx(π)``: at ``yaw = 0`` the
    ee x axis is world +x and the fingers close along world y; ``yaw`` turns the closing axis
    about world z (defined modulo π by the gripper's symmetry)."""
    c, s = math.cos(yaw), math.sin(yaw)
    x = np.array([c, s, 0.0])
    y = np.array([s, -c, 0.0])
    z = np.array([0.0, 0.0, -1.0])
    return _pose_from_axes(position, x, y, z)


def horizontal_grasp_pose(position: Sequence[float], approach_dir_xy: Sequence[float],
                          fingers_vertical: bool = True) -> Pose:
    """Approach horizontally along ``approach_dir_xy`` (world xy, need not be unit).
    fingers_vertical: the fingers close along world z (grasping a horizontal bar such as a
    drawer handle); else they close horizontally (a vertical bar)."""
    d = np.array([approach_dir_xy[0], approach_dir_xy[1], 0.0], dtype=np.float64)
    n = float(np.linalg.norm(d))
    if n < 1e-9:
        raise ValueError(f"horizontal_grasp_pose: approach_dir_xy={list(approach_dir_xy)} is zero")
    z = d / n
    up = np.array([0.0, 0.0, 1.0])
    y = up if fingers_vertical else np.cross(up, z)
    return _pose_from_axes(position, np.cross(y, z), y, z)


def approach_axis(pose: Pose) -> np.ndarray:
    """(3,) unit approach direction (ee +z) of a pose in the world."""
    return quat_to_matrix(pose.quat_xyzw)[:, 2]


def along_approach(pose: Pose, distance: float) -> Pose:
    """``pose`` moved ``distance`` along its approach axis (negative = backed off)."""
    return Pose(pose.position + distance * approach_axis(pose), pose.quat_xyzw)


def _with_position(pose: Pose, position: np.ndarray) -> Pose:
    return Pose(np.asarray(position, dtype=np.float64), pose.quat_xyzw)


def grasp_angle(a: Pose, b: Pose) -> float:
    """Rotation between two grasp orientations, modulo the gripper's Rz(π) symmetry."""
    return min(quat_angle(a.quat_xyzw, b.quat_xyzw),
               quat_angle(a.quat_xyzw, quat_multiply(b.quat_xyzw, _RZ_PI)))


# -- controllers -------------------------------------------------------------------------------
class _Run:
    """Collects which motions missed, so an outcome can say what failed."""

    def __init__(self, robot: Robot, skill: str, p: SkillParams) -> None:
        self.robot, self.skill, self.p = robot, skill, p
        self.missed: list[str] = []

    def move(self, label: str, pose: Pose, linear: bool = True) -> bool:
        ok = self.robot.move_to(pose, speed=self.p.speed, linear=linear)
        if not ok:
            self.missed.append(label)
            log.info("%s: %s did not reach %s", self.skill, label, np.round(pose.position, 3))
        return ok

    def push(self, label: str, pose: Pose) -> bool:
        """A move that contact may legitimately stop short of ``pose`` along its approach."""
        if self.robot.move_to(pose, speed=self.p.speed, linear=True):
            return True
        d = self.robot.state().ee_pose.position - pose.position
        along = float(np.dot(d, approach_axis(pose)))
        across = float(np.linalg.norm(d - along * approach_axis(pose)))
        if -self.p.push_stall <= along <= 0.005 and across < 0.005:
            return True
        self.missed.append(label)
        log.info("%s: %s stopped %.1f mm along / %.1f mm across from the target", self.skill,
                 label, along * 1e3, across * 1e3)
        return False

    def transit(self, goal: Pose) -> bool:
        """Reach ``goal`` from wherever the arm is without sweeping low across the table:
        rise (if lower) to ``transit_clearance`` above the goal, go over the goal at that
        height (a joint-space move when the grasp reorients by more than
        ``joint_move_angle``, so large reorientations happen up there), descend onto it."""
        cur = self.robot.state().ee_pose
        z_t = goal.position[2] + self.p.transit_clearance
        hover = _with_position(goal, [*goal.position[:2], z_t])
        big_turn = grasp_angle(cur, goal) > self.p.joint_move_angle
        if not big_turn and np.linalg.norm(goal.position[:2] - cur.position[:2]) < 0.02:
            return self.move("transit", goal)
        ok = True
        if z_t - cur.position[2] > 0.01:
            ok &= self.move("rise", _with_position(cur, [*cur.position[:2], z_t]))
        ok &= self.move("traverse", hover, linear=not big_turn)
        return self.move("descend", goal) and ok

    def outcome(self, width: float) -> SkillOutcome:
        return SkillOutcome(self.skill, not self.missed, float(width), ",".join(self.missed))


def execute_pick(robot: Robot, waypoint: Pose, p: SkillParams = SkillParams()) -> SkillOutcome:
    """Open, go to the pre-grasp ``approach_offset`` back along the approach axis, move in to
    the waypoint, close, lift ``lift`` straight up (world z)."""
    run = _Run(robot, "pick", p)
    robot.set_gripper(close=False)
    run.transit(along_approach(waypoint, -p.approach_offset))
    run.move("approach", waypoint)
    width = robot.set_gripper(close=True)
    up = robot.state().ee_pose
    run.move("lift", _with_position(up, up.position + [0.0, 0.0, p.lift]))
    return run.outcome(width)


def execute_place(robot: Robot, waypoint: Pose, p: SkillParams = SkillParams()) -> SkillOutcome:
    """Carry the held object to ``place_height`` above the waypoint (waypoint orientation),
    open fully, retreat straight up."""
    run = _Run(robot, "place", p)
    release = _with_position(waypoint, waypoint.position + [0.0, 0.0, p.place_height])
    run.transit(release)
    width = robot.set_gripper(close=False)
    up = robot.state().ee_pose
    run.move("retreat", _with_position(up, up.position + [0.0, 0.0, p.lift]))
    return run.outcome(width)


def execute_open(robot: Robot, waypoint: Pose, p: SkillParams = SkillParams()) -> SkillOutcome:
    """Open the gripper, approach to ``approach_offset`` in front of the handle, move in, close
    on the handle, pull ``pull_distance`` straight back, release, retreat."""
    run = _Run(robot, "open", p)
    robot.set_gripper(close=False)
    run.transit(along_approach(waypoint, -p.approach_offset))
    run.move("approach", waypoint)
    width = robot.set_gripper(close=True)
    run.move("pull", along_approach(waypoint, -p.pull_distance))
    robot.set_gripper(close=False)
    end = robot.state().ee_pose
    run.move("retreat", along_approach(end, -p.approach_offset))
    return run.outcome(width)


def execute_close(robot: Robot, waypoint: Pose, p: SkillParams = SkillParams()) -> SkillOutcome:
    """Close the fingers into a pusher, go to ``push_distance`` in front of the closed-drawer
    handle pose, push straight in to the waypoint, retreat ``approach_offset``."""
    run = _Run(robot, "close", p)
    robot.set_gripper(close=True)
    run.transit(along_approach(waypoint, -p.push_distance))
    run.push("push", waypoint)
    end = robot.state().ee_pose
    run.move("retreat", along_approach(end, -p.approach_offset))
    return run.outcome(robot.state().gripper_width)


SkillController = Callable[[Robot, Pose, SkillParams], SkillOutcome]
SKILL_CONTROLLERS: dict[str, SkillController] = {
    "pick": execute_pick,
    "place": execute_place,
    "open": execute_open,
    "close": execute_close,
}
