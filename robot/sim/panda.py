"""The simulated Franka Panda: a :class:`robot.protocols.Robot` on a :class:`SimWorld`.

End effector = ``panda_grasptarget`` (link 11), 0.105 m past the hand flange, between the
finger pads. Its frame (see also :mod:`robot.skills`):

* ``+z`` = approach axis, pointing from the hand out through the fingertips;
* ``±y`` = finger-closing axis (the prismatic finger joints move along it);
* ``+x`` = normal of the finger plane.

The gripper is symmetric, so ``pose`` and ``pose · Rz(π)`` grasp the same way; motions pick
whichever of the two the wrist (q7 limit ±2.967) reaches with less rotation.

Motion (notes/sim_pybullet.md §3): Cartesian lines are lerp/slerp with quintic timing, planned
on the IK shadow (:mod:`robot.sim.panda_ik`) with a solve every ``ik_every`` steps, executed
with POSITION_CONTROL (gain 0.3); joint-space moves interpolate to an IK goal found from
several seeds. Measured: line deviation <= 0.25 mm, final error < 0.01 mm.
"""

from __future__ import annotations

import logging
import math
from typing import Sequence

import numpy as np
import pybullet

from kite_data.geometry import quat_angle, slerp
from kite_data.records import Pose, RobotState
from robot.protocols import TickCallback
from robot.sim.panda_ik import (ARM_JOINTS, EE_LINK, HOME_Q, PANDA_URDF, PandaKinematics,
                                flip_about_approach)
from robot.sim.world import SimWorld

log = logging.getLogger(__name__)

FINGER_JOINTS = (9, 10)
MAX_OPENING = 0.08


def _smoothstep(s: float) -> float:
    """Quintic (min-jerk) time scaling: zero velocity and acceleration at both ends."""
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


class SimPanda:
    """Franka Panda in a :class:`SimWorld`; satisfies :class:`robot.protocols.Robot`."""

    name = "panda_sim"
    EE_LINK = EE_LINK
    POS_TOL = 0.005            # move_to "reached": metres
    ANG_TOL = math.radians(3)  # and radians

    def __init__(self, world: SimWorld, base_position: Sequence[float] = (0.0, 0.0, 0.625), *,
                 base_quat_xyzw: Sequence[float] = (0.0, 0.0, 0.0, 1.0), finger_force: float = 40.0,
                 finger_friction: float = 1.0, position_gain: float = 0.3, ik_every: int = 4,
                 max_joint_speed: float = 1.0, max_ang_speed: float = 1.0) -> None:
        self.world = world
        self.p = world.p
        self.finger_force = float(finger_force)
        self.position_gain = float(position_gain)
        self.ik_every = int(ik_every)
        self.max_joint_speed = float(max_joint_speed)
        self.max_ang_speed = float(max_ang_speed)
        flags = pybullet.URDF_USE_SELF_COLLISION | pybullet.URDF_USE_SELF_COLLISION_EXCLUDE_ALL_PARENTS
        self.base_position = tuple(float(x) for x in base_position)
        self.base_quat = tuple(float(x) for x in base_quat_xyzw)
        self.body = self.p.loadURDF(PANDA_URDF, self.base_position, self.base_quat,
                                    useFixedBase=True, flags=flags)
        infos = [self.p.getJointInfo(self.body, j) for j in ARM_JOINTS]
        self.lower = np.array([i[8] for i in infos])
        self.upper = np.array([i[9] for i in infos])
        self.max_force = np.array([i[10] for i in infos])
        self.joint_names = tuple(self.p.getJointInfo(self.body, j)[1].decode()
                                 for j in ARM_JOINTS + FINGER_JOINTS)
        for j in FINGER_JOINTS:
            # Stock URDF values, made explicit: a grasp holds while 2·mu·F > m·g.
            self.p.changeDynamics(self.body, j, lateralFriction=finger_friction,
                                  spinningFriction=0.1, frictionAnchor=True)
        # The URDF <mimic> is ignored; without a coupling, two force-saturated finger motors
        # leave a held object free to slide along the closing axis. A gear constraint keeps the
        # fingers symmetric (as the real gripper's mechanism does).
        gear = self.p.createConstraint(self.body, FINGER_JOINTS[0], self.body, FINGER_JOINTS[1],
                                       jointType=pybullet.JOINT_GEAR, jointAxis=[1, 0, 0],
                                       parentFramePosition=[0, 0, 0], childFramePosition=[0, 0, 0])
        self.p.changeConstraint(gear, gearRatio=-1, erp=0.1, maxForce=50)
        self.kin = PandaKinematics(self.base_position, self.base_quat)
        world.add_close_callback(self.kin.close)
        self._gripper_closed = False
        self._tick_cb: TickCallback | None = None
        world.add_tick_callback(self._on_tick)
        self.reset_joints(HOME_Q, gripper_width=MAX_OPENING)

    def close(self) -> None:
        """Disconnect the IK shadow (also done when the world closes)."""
        self.kin.close()

    # -- state -------------------------------------------------------------------------------
    def now_ns(self) -> int:
        return self.world.now_ns()

    def q(self) -> np.ndarray:
        """(7,) arm joint positions, rad."""
        return np.array([s[0] for s in self.p.getJointStates(self.body, ARM_JOINTS)])

    def ee_pose(self) -> Pose:
        return self.world.link_pose(self.body, self.EE_LINK)

    def gripper_width(self) -> float:
        return float(sum(s[0] for s in self.p.getJointStates(self.body, FINGER_JOINTS)))

    def state(self) -> RobotState:
        js = self.p.getJointStates(self.body, ARM_JOINTS + FINGER_JOINTS)
        q = np.array([s[0] for s in js])
        return RobotState(stamp_ns=self.now_ns(), joint_positions=q, ee_pose=self.ee_pose(),
                          gripper_width=float(q[7] + q[8]), gripper_closed=self._gripper_closed,
                          joint_names=self.joint_names)

    def set_tick_callback(self, callback: TickCallback | None) -> None:
        """``callback(state)`` fires at the world's control rate whenever the world steps."""
        self._tick_cb = callback

    def _on_tick(self) -> None:
        if self._tick_cb is not None:
            self._tick_cb(self.state())

    def grasped_bodies(self) -> set[int]:
        """Bodies touching both fingers."""
        touch = []
        for j in FINGER_JOINTS:
            pts = self.p.getContactPoints(bodyA=self.body, linkIndexA=j)
            touch.append({c[2] for c in pts if c[2] != self.body})
        return touch[0] & touch[1]

    # -- kinematics (on the shadow; physics untouched) ------------------------------------------
    def fk(self, q: np.ndarray) -> Pose:
        """EE pose for arm joints ``q`` (7,)."""
        return self.kin.fk(q)

    def solve_ik(self, pose: Pose, q_seed: np.ndarray | None = None, *, tol: float = 0.005,
                 null_space: bool = False) -> np.ndarray | None:
        """(7,) arm joints reaching ``pose`` as given (no twin), seeded by ``q_seed`` (default:
        the current joints); None if off by more than ``tol`` m / 3° (see :mod:`panda_ik`)."""
        seed = self.q() if q_seed is None else q_seed
        return self.kin.solve_ik(pose, seed, tol=tol, null_space=null_space)

    def solve_ik_robust(self, pose: Pose, q_seed: np.ndarray | None = None, *,
                        allow_flip: bool = True) -> np.ndarray | None:
        """Multi-seed IK (and the Rz(π) twin); the valid solution nearest ``q_seed``."""
        seed = self.q() if q_seed is None else q_seed
        return self.kin.solve_ik_robust(pose, seed, allow_flip=allow_flip)

    # -- motion ------------------------------------------------------------------------------
    def _command_arm(self, q: np.ndarray) -> None:
        self.p.setJointMotorControlArray(self.body, ARM_JOINTS, pybullet.POSITION_CONTROL,
                                         targetPositions=list(map(float, q)),
                                         forces=self.max_force.tolist(),
                                         positionGains=[self.position_gain] * 7)

    def reset_joints(self, q: np.ndarray, gripper_width: float | None = None) -> None:
        """Teleport the arm (and optionally the fingers) and hold there (scene setup only)."""
        q = np.asarray(q, dtype=np.float64).reshape(7)
        for j, v in zip(ARM_JOINTS, q):
            self.p.resetJointState(self.body, j, float(v))
        self._command_arm(q)
        if gripper_width is not None:
            half = float(np.clip(gripper_width, 0.0, MAX_OPENING)) / 2
            for j in FINGER_JOINTS:
                self.p.resetJointState(self.body, j, half)
            self._command_fingers(half)
            self._gripper_closed = False

    def _reached(self, pos: np.ndarray, orn: np.ndarray, symmetric: bool = True) -> tuple[float, float]:
        ee = self.ee_pose()
        dp = float(np.linalg.norm(ee.position - pos))
        da = quat_angle(ee.quat_xyzw, orn)
        if symmetric:
            da = min(da, quat_angle(ee.quat_xyzw, flip_about_approach(orn)))
        return dp, da

    def _settle(self, pos: np.ndarray, orn: np.ndarray, max_s: float = 0.6) -> None:
        for _ in range(int(max_s / self.world.timestep / 4)):
            dp, da = self._reached(pos, orn)
            if dp < 5e-4 and da < math.radians(0.3):
                return
            self.world.step(4)

    def move_to(self, pose: Pose, *, speed: float = 0.15, linear: bool = True) -> bool:
        """Move the EE to ``pose`` (or its symmetric twin ``pose·Rz(π)``); blocking.

        linear: straight Cartesian line at mean ``speed`` m/s (orientation slerped at most
        ``max_ang_speed`` rad/s), planned on the IK shadow first; the twin nearer the current
        orientation is tried first, then the other, and if neither line stays inside the
        joint limits the move falls back to joint space (logged). Else (``linear=False``) a
        joint-space move to the IK goal nearest the current joints. Returns whether the EE
        ended within 5 mm / 3° of the target.
        """
        start = self.ee_pose()
        q0 = self.q()
        twins = [pose.quat_xyzw, flip_about_approach(pose.quat_xyzw)]
        twins.sort(key=lambda o: quat_angle(start.quat_xyzw, o))
        target = Pose(pose.position, twins[0])
        plan = None
        if linear:
            for orn in twins:
                target = Pose(pose.position, orn)
                plan = self._plan_line(start, target, speed, q0)
                if plan is not None:
                    break
            if plan is None:
                log.info("move_to: no Cartesian line to %s inside the joint limits; "
                         "moving in joint space", np.round(pose.position, 3))
        if plan is not None:
            self._run_plan(plan)
            self._settle(target.position, target.quat_xyzw)
        else:
            q_goal = self.solve_ik_robust(target, q0)
            if q_goal is None:
                log.warning("move_to: no IK solution for %s", pose)
                return False
            self.move_joints(q_goal)
            target = self.fk(q_goal)
        dp, da = self._reached(target.position, target.quat_xyzw)
        ok = dp < self.POS_TOL and da < self.ANG_TOL
        if not ok:
            log.info("move_to missed target by %.1f mm / %.1f deg", dp * 1e3, math.degrees(da))
        return ok

    def _plan_line(self, start: Pose, target: Pose, speed: float,
                   q0: np.ndarray) -> list[tuple[int, np.ndarray]] | None:
        """[(step index, arm joints)] along the line, IK every ``ik_every`` steps, each solve
        seeded by the previous one; None if the line leaves the limits or the IK branch."""
        dist = float(np.linalg.norm(target.position - start.position))
        ang = quat_angle(start.quat_xyzw, target.quat_xyzw)
        duration = max(dist / max(speed, 1e-3), ang / self.max_ang_speed, 0.1)
        n = int(math.ceil(duration / self.world.timestep))
        q = q0
        plan = []
        for k in range(1, n + 1):
            if k % self.ik_every and k != n:
                continue
            s = _smoothstep(k / n)
            pos = start.position + s * (target.position - start.position)
            orn = slerp(start.quat_xyzw, target.quat_xyzw, s)
            sol = self.solve_ik(Pose(pos, orn), q, tol=0.002)
            if sol is not None and float(np.max(np.abs(sol - q))) > 0.35:
                # A jump this big in 1/60 s is a branch switch (or a 2π wrap), not motion:
                # follow the current branch with the limit-respecting solver instead.
                sol = self.kin.dls(pos, orn, q, iters=30)
                if not self.kin.within(sol, pos, orn, 0.002):
                    sol = None
            if sol is None:
                return None
            q = sol
            plan.append((k, q))
        return plan

    def _run_plan(self, plan: list[tuple[int, np.ndarray]]) -> None:
        k_prev = 0
        for k, q in plan:
            self._command_arm(q)
            self.world.step(k - k_prev)
            k_prev = k

    def move_joints(self, q: np.ndarray, *, duration: float | None = None) -> bool:
        """Joint-space move with min-jerk timing; returns whether joints ended within 0.01 rad."""
        goal = np.asarray(q, dtype=np.float64).reshape(7)
        if np.any(goal < self.lower - 1e-3) or np.any(goal > self.upper + 1e-3):
            raise ValueError(f"move_joints: target {np.round(goal, 3).tolist()} outside joint "
                             f"limits {self.lower.tolist()}..{self.upper.tolist()}")
        q0 = self.q()
        if duration is None:
            duration = max(float(np.max(np.abs(goal - q0))) / self.max_joint_speed, 0.2)
        n = max(1, int(math.ceil(duration / self.world.timestep)))
        for k in range(1, n + 1):
            s = _smoothstep(k / n)
            self._command_arm(q0 + s * (goal - q0))
            self.world.step(1)
        for _ in range(int(0.6 / self.world.timestep / 4)):
            if float(np.max(np.abs(self.q() - goal))) < 1e-3:
                break
            self.world.step(4)
        return float(np.max(np.abs(self.q() - goal))) < 0.01

    def home(self) -> None:
        """Open the gripper and go to :data:`HOME_Q` (top-down, above the table)."""
        self.set_gripper(close=False)
        self.move_joints(HOME_Q)

    # -- gripper -----------------------------------------------------------------------------
    def _command_fingers(self, half: float) -> None:
        self.p.setJointMotorControlArray(self.body, FINGER_JOINTS, pybullet.POSITION_CONTROL,
                                         targetPositions=[half, half],
                                         forces=[self.finger_force] * 2)

    def set_gripper(self, *, close: bool, width: float | None = None) -> float:
        """Close with ``finger_force`` per finger, or open to ``width`` (default fully);
        steps until the fingers stop (or 1.5 s) and returns the opening in metres."""
        if close:
            half = 0.0
        else:
            half = float(np.clip(MAX_OPENING if width is None else width, 0.0, MAX_OPENING)) / 2
        self._gripper_closed = bool(close)
        self._command_fingers(half)
        still = 0
        dt = self.world.timestep
        for k in range(int(1.5 / dt)):
            self.world.step(1)
            js = self.p.getJointStates(self.body, FINGER_JOINTS)
            moving = max(abs(s[1]) for s in js) > 2e-3
            at_goal = all(abs(s[0] - half) < 5e-4 for s in js)
            still = 0 if moving else still + 1
            if k * dt > 0.1 and (at_goal or still >= 12):
                break
        return self.gripper_width()
