"""Scripted demonstrators: the simulated stand-in for the human in kinesthetic teaching.

A :class:`ScriptedDemonstrator` reads privileged state from a :class:`~robot.sim.scene.Workcell`
(object poses, part grasp points, drawer joints and handles), computes each skill step's
waypoint κ (``T_world_ee``, with the semantics documented in :mod:`robot.skills`) and runs the
skill controller on the robot. It satisfies :class:`robot.sim.episode.Teacher`.

Waypoints per skill:

* pick — top-down grasp at the part's grasp point (``PartSpec.grasp_point``; household objects
  have one part, "body"); yaw = object yaw + ``PartSpec.grasp_yaw`` so the fingers close across
  the part's narrow side.
* place — bowl: the bowl's axis at its rim height; drawer: the middle of the open drawer's
  exposed interior (the part pulled out of the carcass) at the drawer's wall height. The
  controller releases ``place_height`` (5 cm) above; orientation = the current (holding) one.
* open — horizontal grasp on the closed drawer's handle centre, approaching toward the cabinet,
  fingers closing vertically on the bar.
* close — the handle pose *with the drawer closed* (end of the push), same orientation as open.
* semantic_grasp — pick by the named part. **"left"/"right" in a part name are view-relative:**
  of the mirrored pair ("left handle" / "right handle"), "left" is the one whose grasp point
  projects to the smaller image column ``u`` in the grounding camera ("front"), as a person
  looking at that image would say, whatever the object's own frame calls it.

The waypoint is marked when the controller's move that brings the end effector to it (for
place: to the release pose above it) returns, via :class:`ReachWatcher`.

Measured success (seeds 100-109, December 2026): tier 1 — pick 9/10, place 10/10, open 10/10,
close 10/10, pick_place 10/10, semantic_grasp 10/10 (unseen instances 10/10); tier 2 (clutter)
— pick 9/10, place 10/10, open 10/10, close 9/10, pick_place 10/10, semantic_grasp 9/10. The
misses are controller motions that stop short (a screwdriver lying along y, the bottom drawer's
push); failed demos are recorded with success=false.
"""

from __future__ import annotations

import logging
import math
from typing import Callable, Sequence

import numpy as np

from kite_data.geometry import project_world, quat_to_matrix
from kite_data.records import Pose
from kite_data.schema import TASK_SKILLS
from robot.protocols import Robot
from robot.sim import predicates
from robot.sim.episode import PlannedStep
from robot.sim.predicates import Verdict
from robot.skills import SKILL_CONTROLLERS, SkillParams, horizontal_grasp_pose, top_down_grasp_pose

log = logging.getLogger(__name__)

HOLD_CHECK_S = 0.25   # wait after the lift before judging a pick (a slipping object falls)
SETTLE_AFTER_PLACE_S = 0.6


class ReachWatcher:
    """A Robot proxy that calls ``on_reach()`` once, right after the first ``move_to`` whose
    target position is within ``tol`` of ``reach_position`` returns. Everything else is
    forwarded to the wrapped robot, so any controller can run on it unchanged."""

    def __init__(self, robot: Robot, reach_position: np.ndarray, on_reach: Callable[[], None],
                 tol: float = 1e-3) -> None:
        self._robot = robot
        self._reach = np.asarray(reach_position, dtype=np.float64)
        self._on_reach = on_reach
        self._tol = tol
        self.fired = False

    def move_to(self, pose: Pose, *, speed: float = 0.15, linear: bool = True) -> bool:
        ok = self._robot.move_to(pose, speed=speed, linear=linear)
        if not self.fired and np.linalg.norm(pose.position - self._reach) <= self._tol:
            self.fired = True
            self._on_reach()
        return ok

    def __getattr__(self, name: str):
        return getattr(self._robot, name)


def yaw_of(pose: Pose) -> float:
    """Heading (rad) of a pose's x axis in the world xy plane."""
    R = quat_to_matrix(pose.quat_xyzw)
    return float(math.atan2(R[1, 0], R[0, 0]))


CANONICAL_CLOSING = math.pi / 2  # fingers closing along world y: the home pose's wrist yaw


def canonical_closing(closing: float, yaw_symmetry: int) -> float:
    """Among the closing headings equivalent for this part (the gripper's 180° symmetry, plus the
    part's own: 0 = any yaw, 4 = a cube), the one nearest CANONICAL_CLOSING. Without this a
    round object's waypoint yaw would follow its (invisible) spawn yaw and no policy could learn
    it; with it, equal-looking scenes get equal waypoints."""
    if yaw_symmetry == 0:
        return CANONICAL_CLOSING
    period = math.pi if yaw_symmetry <= 2 else min(math.pi, 2 * math.pi / yaw_symmetry)
    return CANONICAL_CLOSING + (closing - CANONICAL_CLOSING + period / 2) % period - period / 2


def mirrored_part(name: str) -> str | None:
    """"left handle" -> "right handle" (and back); None for names without left/right."""
    for a, b in (("left", "right"), ("right", "left")):
        if a in name.split():
            return " ".join(b if w == a else w for w in name.split())
    return None


class ScriptedDemonstrator:
    """Privileged teacher for one workcell; ``waypoint_offset`` (3,) m shifts every waypoint
    (to produce deliberately bad demos in tests)."""

    def __init__(self, cell, *, params: SkillParams = SkillParams(),
                 waypoint_offset: Sequence[float] | None = None) -> None:
        self.cell = cell
        self.params = params
        self.task = cell.config.task
        self.skills: tuple[str, ...] = tuple(TASK_SKILLS[self.task])
        self.offset = np.zeros(3) if waypoint_offset is None else np.asarray(waypoint_offset, float)
        self._rest_bottom_z: float | None = None

    # -- planning ----------------------------------------------------------------------------
    def grasp_part(self):
        """The PartSpec the demo grasps (view-relative left/right resolved, see module doc)."""
        t = self.cell.target
        spec = self.cell.objects[t.object].spec
        if t.part is None:
            return spec.parts[0]
        part = spec.part(t.part)
        other = mirrored_part(part.name)
        if other is None or other not in {p.name for p in spec.parts}:
            return part
        calib = self.cell.cameras[self.cell.grounding_camera].calibration()
        pts = np.array([self.cell.part_world_position(t.object, n) for n in (part.name, other)])
        u = project_world(pts, calib)[0][:, 0]
        wants_left = "left" in part.name.split()
        first_is_left = u[0] <= u[1]
        return part if first_is_left == wants_left else spec.part(other)

    def plan(self, step: int) -> PlannedStep:
        skill = self.skills[step]
        t, cell = self.cell.target, self.cell
        if skill == "pick":
            part = self.grasp_part()
            pos = cell.part_world_position(t.object, part.name)
            # grasp_yaw is the closing-axis heading in the object frame; top_down_grasp_pose's
            # yaw = 0 closes along world y, so its yaw is the closing heading + pi/2.
            closing = canonical_closing(yaw_of(cell.object_pose(t.object)) + float(part.grasp_yaw),
                                        part.yaw_symmetry)
            wp, target = top_down_grasp_pose(pos + self.offset, closing + math.pi / 2), t.object
            if t.part is not None:
                target = f"{t.object}:{t.part}"
        elif skill == "place":
            pos, target = self._place_position(t.place)
            wp = Pose(pos + self.offset, cell.robot.ee_pose().quat_xyzw)
        elif skill == "open":
            pos = cell.handle_world_position(t.drawer)
            wp = horizontal_grasp_pose(pos + self.offset, -cell.opening_direction()[:2])
            target = f"drawer:{t.drawer}"
        elif skill == "close":
            closed = cell.handle_world_position(t.drawer) - cell.opening_direction() * cell.drawer_joint(t.drawer)
            wp = horizontal_grasp_pose(closed + self.offset, -cell.opening_direction()[:2])
            target = f"drawer:{t.drawer}"
        else:
            raise ValueError(f"no scripted demonstrator for skill {skill!r} (task {self.task!r})")
        return PlannedStep(step=step, skill=skill, waypoint=wp, target=target)

    def _place_position(self, place: str) -> tuple[np.ndarray, str]:
        cell = self.cell
        if place == "bowl":
            key = cell.container_key()
            lo, hi = cell.object_aabb(key)
            return np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, hi[2]]), key
        drawer = place.split(":", 1)[1]
        d = cell.opening_direction()
        lo, hi = cell.drawer_interior_world(drawer)
        q = cell.drawer_joint(drawer)
        center = (lo + hi) / 2
        # Along the opening direction: the exposed span [closed front, current front].
        proj = lambda p: float(np.dot(p, d))  # noqa: E731
        corners = np.array([[x, y, 0.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])])
        front = max(proj(c) for c in corners)
        back = min(proj(c) for c in corners)
        exposed_back = max(back, front - q)
        along = (front + exposed_back) / 2
        pos = center - d * proj(center) + d * along
        pos[2] = hi[2]
        return pos, place

    # -- execution ---------------------------------------------------------------------------
    def execute(self, robot: Robot, planned: PlannedStep, on_reach: Callable[[], None]) -> Verdict:
        cell, t = self.cell, self.cell.target
        reach = planned.waypoint.position.copy()
        if planned.skill == "place":
            reach = reach + np.array([0.0, 0.0, self.params.place_height])
        if planned.skill == "pick":
            self._rest_bottom_z = float(cell.object_aabb(t.object)[0][2])
        watcher = ReachWatcher(robot, reach, on_reach)
        outcome = SKILL_CONTROLLERS[planned.skill](watcher, planned.waypoint, self.params)
        if planned.skill == "pick":
            cell.world.step(int(HOLD_CHECK_S / cell.world.timestep))
            v = predicates.check_pick(cell, t.object, self._rest_bottom_z)
        elif planned.skill == "place":
            cell.world.step(int(SETTLE_AFTER_PLACE_S / cell.world.timestep))
            v = predicates.check_place(cell, t.object, t.place)
        elif planned.skill == "open":
            v = predicates.check_open(cell, t.drawer)
        else:
            v = predicates.check_close(cell, t.drawer)
        if not outcome.reached:
            v = Verdict(v.success, v.value, f"{v.detail}; controller missed: {outcome.detail}")
        return Verdict(v.success, v.value, f"{planned.skill} {planned.target}: {v.detail}")
