"""Panda inverse kinematics on a kinematic *shadow* robot in its own DIRECT client.

Probing joint configurations there never disturbs the physics world. ``solve_ik`` is plain
``calculateInverseKinematics`` re-solved from its own answer until the forward-kinematics
error is below 1e-5 m (notes/sim_pybullet.md §3: median 0.02 mm, where null-space IK keeps a
2 mm bias). Plain IK ignores joint limits, so a solution outside them is shifted by 2π where
possible, else re-solved with damped least squares clamped to the limits. ``solve_ik_robust``
adds preset seeds (top-down and horizontal-grasp postures) and the gripper's Rz(π) twin.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import pybullet
import pybullet_data
from pybullet_utils.bullet_client import BulletClient

from kite_data.geometry import quat_angle, quat_multiply
from kite_data.records import Pose
from robot.sim.world import quiet_c_output

PANDA_URDF = "franka_panda/panda.urdf"
ARM_JOINTS = (0, 1, 2, 3, 4, 5, 6)
EE_LINK = 11  # panda_grasptarget
#: Franka "ready" pose: EE 0.485 m above the base, pointing down, fingers closing along world y.
HOME_Q = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
_RZ_PI = np.array([0.0, 0.0, 1.0, 0.0])  # xyzw quaternion of a half turn about z
_IK_SEEDS = (HOME_Q,
             np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785]),
             np.array([0.0, 0.2, 0.0, -1.8, 0.0, 1.8, -0.785]),
             np.array([0.0, -0.5, 0.0, -2.0, -1.57, 1.57, 0.0]),
             np.array([0.0, -0.5, 0.0, -2.0, 1.57, 1.57, 0.0]))


def flip_about_approach(q_xyzw: np.ndarray) -> np.ndarray:
    """``q · Rz(π)``: the same grasp with the fingers swapped (parallel-gripper symmetry)."""
    return quat_multiply(np.asarray(q_xyzw, dtype=np.float64), _RZ_PI)


class PandaKinematics:
    """FK/IK for a fixed-base Panda at ``base_position``/``base_quat_xyzw``; ``close()`` it."""

    EE_LINK = EE_LINK
    ANG_TOL = math.radians(3)

    def __init__(self, base_position: Sequence[float], base_quat_xyzw: Sequence[float]) -> None:
        with quiet_c_output((1,)):  # connect prints "argv[0]="
            self._shadow = BulletClient(connection_mode=pybullet.DIRECT)
        if self._shadow._client < 0:
            raise RuntimeError("could not connect the IK shadow client")
        self._shadow.setAdditionalSearchPath(pybullet_data.getDataPath())
        self._shadow_body = self._shadow.loadURDF(PANDA_URDF, list(base_position),
                                                  list(base_quat_xyzw), useFixedBase=True)
        infos = [self._shadow.getJointInfo(self._shadow_body, j) for j in ARM_JOINTS]
        self.lower = np.array([i[8] for i in infos])
        self.upper = np.array([i[9] for i in infos])
        self._closed = False

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._shadow.disconnect()

    def _fk_arrays(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        for j, v in zip(ARM_JOINTS, q):
            self._shadow.resetJointState(self._shadow_body, j, float(v))
        st = self._shadow.getLinkState(self._shadow_body, self.EE_LINK, computeForwardKinematics=1)
        return np.array(st[4]), np.array(st[5])

    def fk(self, q: np.ndarray) -> Pose:
        """EE pose for arm joints ``q`` (7,), computed on the shadow (physics untouched)."""
        pos, orn = self._fk_arrays(np.asarray(q, dtype=np.float64))
        return Pose(pos, orn)

    def _pose_error(self, q: np.ndarray, pos: np.ndarray, orn: np.ndarray) -> tuple[float, float]:
        p, o = self._fk_arrays(q)
        return float(np.linalg.norm(p - pos)), quat_angle(o, orn)

    def _refine(self, pos: np.ndarray, orn: np.ndarray, q0: np.ndarray, iters: int = 10,
                null_space: bool = False) -> np.ndarray:
        """Plain IK re-solved from its own answer: each call starts at the previous solution."""
        q = np.asarray(q0, dtype=np.float64).copy()
        for k in range(iters):
            self._fk_arrays(q)  # sets the shadow's joints: pybullet IK seeds from current state
            kw = {}
            if null_space and k == 0:
                kw = dict(lowerLimits=self.lower.tolist(), upperLimits=self.upper.tolist(),
                          jointRanges=(self.upper - self.lower).tolist(), restPoses=q.tolist())
            sol = self._shadow.calculateInverseKinematics(
                self._shadow_body, self.EE_LINK, pos.tolist(), orn.tolist(),
                maxNumIterations=100, residualThreshold=1e-6, **kw)
            q = np.array(sol[:7])
            dp, da = self._pose_error(q, pos, orn)
            if dp < 1e-5 and da < 1e-4:
                break
        return q

    def dls(self, pos: np.ndarray, orn: np.ndarray, q0: np.ndarray, iters: int = 150,
             damping: float = 0.05) -> np.ndarray:
        """Damped least squares clamped to the joint limits, with a null-space pull toward
        ``q0``: slower than pybullet's IK but it never leaves the limits (wrist, q6)."""
        lo, hi = self.lower + 1e-3, self.upper - 1e-3
        q = np.clip(np.asarray(q0, dtype=np.float64), lo, hi)
        rest = q.copy()
        zeros = [0.0] * 9
        for _ in range(iters):
            p, o = self._fk_arrays(q)
            e_pos = pos - p
            dq_rot = quat_multiply(orn, np.array([-o[0], -o[1], -o[2], o[3]]))
            if dq_rot[3] < 0:
                dq_rot = -dq_rot
            e_rot = 2.0 * dq_rot[:3]  # small-angle rotation vector
            if np.linalg.norm(e_pos) < 1e-6 and np.linalg.norm(e_rot) < 1e-5:
                break
            lin, ang = self._shadow.calculateJacobian(self._shadow_body, self.EE_LINK, [0, 0, 0],
                                                      list(q) + [0.0, 0.0], zeros, zeros)
            J = np.vstack([np.array(lin)[:, :7], np.array(ang)[:, :7]])
            e = np.concatenate([e_pos, e_rot])
            JJt = J @ J.T + damping ** 2 * np.eye(6)
            J_pinv = J.T @ np.linalg.inv(JJt)
            dq = J_pinv @ e + (np.eye(7) - J_pinv @ J) @ (0.1 * (rest - q))
            step = float(np.max(np.abs(dq)))
            if step > 0.3:
                dq *= 0.3 / step
            q = np.clip(q + dq, lo, hi)
        return q

    def _wrap_into_limits(self, q: np.ndarray) -> np.ndarray | None:
        """Shift revolute joints by ±2π into their limits; None if impossible."""
        q = q.copy()
        for i in range(7):
            for shift in (0.0, -2 * np.pi, 2 * np.pi):
                if self.lower[i] - 1e-4 <= q[i] + shift <= self.upper[i] + 1e-4:
                    q[i] += shift
                    break
            else:
                return None
        return np.clip(q, self.lower, self.upper)

    def solve_ik(self, pose: Pose, q_seed: np.ndarray | None = None, *, tol: float = 0.005,
                 null_space: bool = False) -> np.ndarray | None:
        """(7,) arm joints reaching ``pose`` exactly as given (no symmetry flip), or None if
        the best solution is off by more than ``tol`` m / 3° or violates joint limits."""
        seed = HOME_Q if q_seed is None else np.asarray(q_seed, dtype=np.float64)
        pos, orn = pose.position, pose.quat_xyzw
        q = self._wrap_into_limits(self._refine(pos, orn, seed, null_space=null_space))
        if q is None or not self.within(q, pos, orn, tol):
            # Plain IK ignores joint limits; the clamped solver stays inside them.
            q = self.dls(pos, orn, seed)
            if not self.within(q, pos, orn, 1e-4):
                q = self._refine(pos, orn, q, iters=3)  # polish to pybullet's accuracy
                q = self._wrap_into_limits(q)
            if q is None or not self.within(q, pos, orn, tol):
                return None
        return q

    def within(self, q: np.ndarray, pos: np.ndarray, orn: np.ndarray, tol: float) -> bool:
        dp, da = self._pose_error(q, pos, orn)
        return dp <= tol and da <= self.ANG_TOL

    def solve_ik_robust(self, pose: Pose, q_seed: np.ndarray | None = None, *,
                        allow_flip: bool = True) -> np.ndarray | None:
        """IK from several seeds (current q, home, preset postures; plain then null-space) and
        both symmetric orientations; returns the valid solution closest to the seed."""
        seed = HOME_Q if q_seed is None else np.asarray(q_seed, dtype=np.float64)
        poses = [pose]
        if allow_flip:
            poses.append(Pose(pose.position, flip_about_approach(pose.quat_xyzw)))
        best, best_cost = None, np.inf
        for cand in poses:
            for s in (seed,) + _IK_SEEDS:
                for ns in (False, True):
                    q = self.solve_ik(cand, s, null_space=ns)
                    if q is None:
                        continue
                    cost = float(np.sum(np.abs(q - seed)))
                    if cost < best_cost:
                        best, best_cost = q, cost
                    break
                if best_cost < 0.5:
                    return best  # near the seed: no farther branch can be better by much
        return best

