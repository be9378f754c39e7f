"""The simulated KITE workcell: table, Panda, three-drawer cabinet, household/semantic objects
and three calibrated RGB-D cameras, all sampled from one seed.

Layout (world frame = PyBullet world, z up, metres; the Panda base stands on the table at
(0, 0, 0.625) facing +x):

* table top at z = 0.625, spanning x in [-0.30, 1.20], y in [-0.48, 0.52];
* the cabinet stands on the robot's left (+y) with its drawers opening toward -y, i.e. into
  the workspace in front of the robot, so every handle is reached with a horizontal grasp
  pointing +y and a pulled drawer stays clear of the objects;
* objects are placed by rejection sampling on oriented-rectangle footprints in
  x in [0.24, 0.74], y in [-0.46, -0.03] within 0.74 m of the base (the strip a pulled drawer never
  sweeps); open/close scenes also keep a corridor in front of the handles free for the hand;
* camera "front" (the grounding camera) looks from the far end of the table back at the robot,
  so the arm at home is *behind* the objects and the cabinet fronts face the camera; "left" and
  "right" add views for point-cloud fusion.

Everything is drawn from ``np.random.default_rng(seed)`` in a fixed order, and PyBullet runs
deterministically, so the same :class:`SceneConfig` gives a bit-identical world and images.
"""

from __future__ import annotations

import functools
import logging
import math
from dataclasses import dataclass

import numpy as np

from kite_data.geometry import quat_to_matrix
from kite_data.records import Pose
from robot.sim import cabinet as cabinet_mod
from robot.sim import objects as objects_mod
from robot.sim.camera import SimCamera
from robot.sim.panda import SimPanda
from robot.sim.scene_layout import ClothSpec, Footprint, cloth_urdf, sample_layout
from robot.sim.world import SimConfig, SimWorld

log = logging.getLogger(__name__)

TABLE_TOP_Z = 0.625
TABLE_POSITION = (0.45, 0.02, 0.0)
ROBOT_BASE = (0.0, 0.0, TABLE_TOP_Z)
GROUNDING_CAMERA = "front"
CAMERA_NAMES = ("front", "left", "right")
#: Object sampling region (world x/y bounds) and keep-out circle around the robot base.
OBJECT_REGION = ((0.24, 0.74), (-0.46, -0.03))
ROBOT_KEEPOUT_M = 0.22
REACH_M = 0.74  # top-down grasps stay within this xy distance of the robot base
#: Cabinet: centre of its front face, and its yaw jitter.
CABINET_FRONT_XY = (0.50, 0.22)
DRAWER_FRICTION_N = 2.0  # velocity motor force: ~2 N of friction (default motors lock drawers)
TASKS_WITH_PLACE = ("place", "pick_place")
#: open/close scenes keep objects out of this box in front of the handles (world-axis aligned).
DRAWER_CORRIDOR_HALF_WIDTH_M = 0.14
DRAWER_CORRIDOR_LENGTH_M = 0.40
_CAMERA_VIEWS = {
    # name: (eye, target)
    "front": ((0.98, -0.52, 1.15), (0.46, -0.04, 0.72)),
    "left": ((1.15, 0.05, 1.30), (0.45, -0.22, 0.64)),
    "right": ((0.30, -0.90, 1.15), (0.48, -0.15, 0.66)),
}


@dataclass(frozen=True)
class SceneConfig:
    """What to build. Only ``seed`` drives randomness.

    task: one of kite_data.schema.TASKS; tier: 1 (few objects), 2 (clutter), 3 (clutter,
    free-form language); resolution: (width, height) of every camera; unseen: semantic scenes
    use held-out object instances; fov_deg: vertical field of view; settle_steps: physics steps
    after placement; use_egl: try the EGL renderer.
    """

    seed: int
    task: str = "pick"
    tier: int = 1
    resolution: tuple[int, int] = (640, 480)
    unseen: bool = False
    fov_deg: float = 60.0
    settle_steps: int = 120
    use_egl: bool = True

    def __post_init__(self) -> None:
        from kite_data.schema import TASKS

        if self.task not in TASKS:
            raise ValueError(f"SceneConfig.task must be one of {TASKS}, got {self.task!r}")
        if self.tier not in (1, 2, 3):
            raise ValueError(f"SceneConfig.tier must be 1, 2 or 3, got {self.tier!r}")
        w, h = self.resolution
        if w < 16 or h < 16:
            raise ValueError(f"SceneConfig.resolution too small: {self.resolution}")


@dataclass(frozen=True)
class PlacedObject:
    """An object in the scene. key: unique scene name (the spec name, "_2" etc. if repeated);
    role: "target" | "distractor" | "container" | "clutter"; body: PyBullet body id."""

    key: str
    spec: object  # robot.sim.objects.ObjectSpec
    body: int
    role: str


@dataclass(frozen=True)
class TaskTarget:
    """What the episode's task acts on (privileged).

    object: key of the object to pick (pick/place/pick_place/semantic_grasp); part: the named
    part as the instruction says it (semantic_grasp); drawer: "top" | "middle" | "bottom"
    (open/close); place: "bowl" or "drawer:<name>" (place/pick_place).
    """

    task: str
    object: str | None = None
    part: str | None = None
    drawer: str | None = None
    place: str | None = None


@functools.lru_cache(maxsize=None)
def _is_container(name: str) -> bool:
    return bool(objects_mod.make_household(name, np.random.default_rng(0)).is_container)


def _yaw_quat(yaw: float) -> np.ndarray:
    return np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])


class Workcell:
    """A built scene; use as a context manager (closes the world).

    Attributes: ``config``, ``world`` (SimWorld), ``robot`` (SimPanda), ``cameras``
    (name -> SimCamera, "front" first), ``cabinet`` (CabinetSpec), ``cabinet_id``, ``table_id``,
    ``objects`` (key -> PlacedObject, insertion order = sampling order), ``target`` (TaskTarget),
    ``rest_poses`` (key -> Pose after settling).
    """

    grounding_camera = GROUNDING_CAMERA

    def __init__(self, config: SceneConfig, sim_config: SimConfig | None = None) -> None:
        self.config = config
        rng = np.random.default_rng(config.seed)
        self.world = SimWorld(sim_config or SimConfig(use_egl=config.use_egl))
        try:
            self._build(rng)
        except BaseException:
            self.world.close()
            raise

    # -- construction ------------------------------------------------------------------------
    def _build(self, rng: np.random.Generator) -> None:
        p = self.world.p
        self.table_id = p.loadURDF("table/table.urdf", list(TABLE_POSITION), useFixedBase=True)
        self.robot = SimPanda(self.world, base_position=ROBOT_BASE)
        self._build_cabinet(rng)
        self.target = self._choose_target(rng)
        self.objects: dict[str, PlacedObject] = {}
        self._place_objects(rng)
        self._init_drawers(rng)
        self.world.step(self.config.settle_steps)
        self.rest_poses = {k: self.object_pose(k) for k in self.objects}
        w, h = self.config.resolution
        self.cameras: dict[str, SimCamera] = {
            name: SimCamera(self.world, name, eye, target, (0.0, 0.0, 1.0), width=w, height=h,
                            fov_deg=self.config.fov_deg)
            for name, (eye, target) in _CAMERA_VIEWS.items()}

    def _build_cabinet(self, rng: np.random.Generator) -> None:
        spec = cabinet_mod.make_cabinet(rng)
        self.cabinet = spec
        yaw_jitter = float(rng.uniform(-0.08, 0.08))
        # Rotate the cabinet so its opening axis (base frame) points along world -y.
        ax = np.asarray(spec.opening_axis, dtype=np.float64)
        yaw = math.atan2(-1.0, 0.0) - math.atan2(ax[1], ax[0]) + yaw_jitter
        q = _yaw_quat(yaw)
        R = quat_to_matrix(q)
        # The front face centre in the base frame: the handles' mean, minus the handle standoff
        # along the opening axis; put it at CABINET_FRONT_XY.
        centers = np.array([np.asarray(spec.handle_center[d], dtype=np.float64)
                            for d in spec.drawers])
        front_xy = np.array(CABINET_FRONT_XY) + rng.uniform(-0.02, 0.02, 2)
        offset = R @ centers.mean(axis=0)
        pos = np.array([front_xy[0] - offset[0], front_xy[1] - offset[1], TABLE_TOP_Z])
        self.cabinet_id = self.world.load_urdf_text(spec.urdf, pos, q, fixed=True, name="cabinet")
        self._cabinet_pose = Pose(pos, q)
        n = self.world.p.getNumJoints(self.cabinet_id)
        self._joint_index: dict[str, int] = {}
        self._link_index: dict[str, int] = {}
        for j in range(n):
            info = self.world.p.getJointInfo(self.cabinet_id, j)
            self._joint_index[info[1].decode()] = j
            self._link_index[info[12].decode()] = j
        cabinet_mod.release_drawers(self.world.p, self.cabinet_id, spec, force=DRAWER_FRICTION_N)

    def _choose_target(self, rng: np.random.Generator) -> TaskTarget:
        task = self.config.task
        drawers = tuple(self.cabinet.drawers)
        if task in ("open", "close"):
            return TaskTarget(task, drawer=str(rng.choice(drawers)))
        place = None
        if task in TASKS_WITH_PLACE:
            place = "bowl" if rng.uniform() < 0.5 else f"drawer:{rng.choice(drawers)}"
        return TaskTarget(task, place=place)  # object/part filled in by _place_objects

    def _sample_specs(self, rng: np.random.Generator) -> list[tuple[object, str]]:
        """(spec, role) in placement order: the bowl (if any), the target, cloths, distractors."""
        cfg = self.config
        out: list[tuple[object, str]] = []
        household = [n for n in objects_mod.household_names()]
        if cfg.task == "semantic_grasp":
            names = [n for group in objects_mod.semantic_names().values() for n in group]
            name = str(rng.choice(names))
            insts = [i for i in range(objects_mod.num_instances(name))
                     if bool(objects_mod.make_semantic(name, i).unseen) == cfg.unseen]
            if not insts:
                raise ValueError(f"semantic object {name!r} has no "
                                 f"{'unseen' if cfg.unseen else 'seen'} instance")
            spec = objects_mod.make_semantic(name, int(rng.choice(insts)))
            out.append((spec, "target"))
            n_extra = int(rng.integers(1, 3)) if cfg.tier == 1 else int(rng.integers(3, 6))
        else:
            n_extra = int(rng.integers(2, 5)) if cfg.tier == 1 else int(rng.integers(5, 8))
        containers = [n for n in household if _is_container(n)]
        # No distractor shares the target's name, so the instruction stays unambiguous.
        taken = {out[0][0].name} if out else set()
        pool = [n for n in household if n not in containers and n not in taken]
        chosen = [str(n) for n in rng.choice(pool, size=min(n_extra, len(pool)), replace=False)]
        specs = [objects_mod.make_household(n, rng) for n in chosen]
        if cfg.task not in ("semantic_grasp", "open", "close"):
            out.append((specs.pop(0), "target"))
        # The bowl (the largest footprint) goes down first so there is always room for it.
        if self.target.place == "bowl" or (cfg.tier > 1 and rng.uniform() < 0.5):
            if not containers:
                raise ValueError("robot.sim.objects offers no container (bowl) object")
            out.insert(0, (objects_mod.make_household(str(containers[0]), rng), "container"))
        if cfg.tier > 1:  # cloths before the distractors, so clutter scenes always have some
            for _ in range(int(rng.integers(1, 4))):
                urdf, he, _ = cloth_urdf(rng)
                out.append((ClothSpec("cloth", urdf, he), "clutter"))
        out.extend((s, "distractor") for s in specs)
        return out

    def _layout(self, rng: np.random.Generator, specs) -> list[tuple[object, str, np.ndarray, float]] | None:
        """(spec, role, xy, yaw) per placed object, or None when a required object (the target,
        or the bowl of a bowl task) finds no room; see :func:`scene_layout.sample_layout`."""
        blocked = []
        if self.config.task in ("open", "close"):
            # Keep the corridor the hand sweeps in front of the drawers clear (the hand spans
            # +-106 mm vertically, so at the bottom handle it reaches down to the table).
            h = np.array([self.handle_world_position(d) for d in self.cabinet.drawers]).mean(axis=0)
            half = np.array([DRAWER_CORRIDOR_HALF_WIDTH_M, DRAWER_CORRIDOR_LENGTH_M / 2])
            blocked.append(Footprint(np.array([h[0], h[1] - half[1]]), 0.0, half))
        return sample_layout(
            rng, specs, region=OBJECT_REGION, keepout_m=ROBOT_KEEPOUT_M, reach_m=REACH_M, blocked=blocked,
            required=lambda role: role == "target" or (role == "container" and self.target.place == "bowl"),
            label=f"seed {self.config.seed}")

    def _place_objects(self, rng: np.random.Generator) -> None:
        specs = self._sample_specs(rng)
        want = min(2 if self.config.tier == 1 else 6, len(specs))
        layout = None
        for _attempt in range(20):  # retry until the tier's minimum count fits; keep the best
            cand = self._layout(rng, specs)
            if cand is not None and (layout is None or len(cand) > len(layout)):
                layout = cand
            if layout is not None and len(layout) >= want:
                break
        if layout is None:
            raise RuntimeError(f"seed {self.config.seed}: no room for the task's objects "
                               f"{[s.name for s, r in specs if r in ('target', 'container')]}")
        target_key = None
        for spec, role, xy, yaw in layout:
            key = self._unique_key(spec.name)
            body = self.world.load_urdf_text(spec.urdf, (xy[0], xy[1], TABLE_TOP_Z + 0.3),
                                             _yaw_quat(yaw), name=key)
            # Drop onto the table: shift so the collision AABB bottom sits 1 mm above the top.
            lo, _ = self._body_aabb(body)
            pose = self.world.base_pose(body)
            pos = pose.position + np.array([0.0, 0.0, TABLE_TOP_Z + 0.001 - lo[2]])
            self.world.set_base_pose(body, Pose(pos, pose.quat_xyzw))
            self.objects[key] = PlacedObject(key, spec, body, role)
            if role == "target":
                target_key = key
        if self.target.task not in ("open", "close"):
            part = None
            if self.target.task == "semantic_grasp":
                parts = [pt.name for pt in self.objects[target_key].spec.parts]
                part = str(rng.choice(parts))
            self.target = TaskTarget(self.target.task, object=target_key, part=part,
                                     place=self.target.place)

    def _init_drawers(self, rng: np.random.Generator) -> None:
        """Close tasks start with their drawer open; drawer place targets start open."""
        for d in self.cabinet.drawers:
            self.set_drawer(d, 0.0)
        t = self.target
        if t.task == "close":
            self.set_drawer(t.drawer, float(rng.uniform(0.14, 0.20)))
        elif t.place and t.place.startswith("drawer:"):
            self.set_drawer(t.place.split(":", 1)[1], float(rng.uniform(0.17, 0.21)))

    def _unique_key(self, name: str) -> str:
        if name not in self.objects:
            return name
        i = 2
        while f"{name}_{i}" in self.objects:
            i += 1
        return f"{name}_{i}"

    def _body_aabb(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        p = self.world.p
        lo, hi = (np.array(v) for v in p.getAABB(body, -1))
        for j in range(p.getNumJoints(body)):
            a, b = (np.array(v) for v in p.getAABB(body, j))
            lo, hi = np.minimum(lo, a), np.maximum(hi, b)
        return lo, hi

    # -- lifecycle ---------------------------------------------------------------------------
    def __enter__(self) -> "Workcell":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self.world.close()

    # -- privileged queries ------------------------------------------------------------------
    @property
    def object_ids(self) -> dict[str, int]:
        """key -> PyBullet body id."""
        return {k: o.body for k, o in self.objects.items()}

    def object_pose(self, key: str) -> Pose:
        """World pose of the object's base link frame."""
        return self.world.base_pose(self._obj(key).body)

    def object_aabb(self, key: str) -> tuple[np.ndarray, np.ndarray]:
        """World AABB (min (3,), max (3,)) over all the object's links."""
        return self._body_aabb(self._obj(key).body)

    def container_key(self) -> str:
        """Key of the scene's bowl (KeyError if the scene has none)."""
        for k, o in self.objects.items():
            if o.role == "container":
                return k
        raise KeyError(f"seed {self.config.seed}: the scene has no container (bowl)")

    def part(self, key: str, part: str):
        """The PartSpec named ``part`` of object ``key`` (ValueError lists the valid names)."""
        parts = {pt.name: pt for pt in self._obj(key).spec.parts}
        if part not in parts:
            raise ValueError(f"object {key!r} has no part {part!r}; parts: {sorted(parts)}")
        return parts[part]

    def part_world_position(self, key: str, part: str) -> np.ndarray:
        """(3,) world position of the part's grasp point."""
        pt = self.part(key, part)
        return self.object_pose(key).transform_points(np.asarray(pt.grasp_point)[None])[0]

    def part_link_index(self, key: str, part: str) -> int:
        """PyBullet link index of the part's link (-1 = base)."""
        name = self.part(key, part).link_name
        p, body = self.world.p, self._obj(key).body
        if name == p.getBodyInfo(body)[0].decode():
            return -1
        for j in range(p.getNumJoints(body)):
            if p.getJointInfo(body, j)[12].decode() == name:
                return j
        raise ValueError(f"object {key!r}: part link {name!r} not in its URDF")

    def drawer_joint(self, drawer: str) -> float:
        """Opening of a drawer in metres (0 = closed)."""
        return float(self.world.p.getJointState(self.cabinet_id, self._drawer_joint_index(drawer))[0])

    def set_drawer(self, drawer: str, q: float) -> None:
        """Teleport a drawer to opening ``q`` (m), at rest."""
        j = self._drawer_joint_index(drawer)
        self.world.p.resetJointState(self.cabinet_id, j, float(q), 0.0)

    def opening_direction(self) -> np.ndarray:
        """(3,) unit world vector a drawer moves along when it opens."""
        R = quat_to_matrix(self._cabinet_pose.quat_xyzw)
        ax = R @ np.asarray(self.cabinet.opening_axis, dtype=np.float64)
        return ax / np.linalg.norm(ax)

    def handle_world_position(self, drawer: str) -> np.ndarray:
        """(3,) world position of the handle bar centre at the drawer's current opening."""
        c = np.asarray(self.cabinet.handle_center[drawer], dtype=np.float64)
        base = self._cabinet_pose.transform_points(c[None])[0]
        return base + self.opening_direction() * self.drawer_joint(drawer)

    def drawer_interior_world(self, drawer: str) -> tuple[np.ndarray, np.ndarray]:
        """World AABB (min, max) of the drawer's interior at its current opening."""
        lo, hi = (np.asarray(v, dtype=np.float64) for v in self.cabinet.interior[drawer])
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                            for z in (lo[2], hi[2])])
        w = self._cabinet_pose.transform_points(corners) + self.opening_direction() * self.drawer_joint(drawer)
        return w.min(axis=0), w.max(axis=0)

    def drawer_link_index(self, drawer: str) -> int:
        self._drawer_joint_index(drawer)
        return self._link_index[self.cabinet.drawer_link_names[drawer]]

    def handle_link_index(self, drawer: str) -> int:
        self._drawer_joint_index(drawer)
        return self._link_index[self.cabinet.handle_link_names[drawer]]

    def scene_description(self) -> dict:
        """JSON-able summary: seed, task, target, objects (pose at call time), drawers, cameras."""
        objs = []
        for k, o in self.objects.items():
            pose = self.object_pose(k)
            objs.append({"key": k, "name": o.spec.name, "instance": str(o.spec.instance),
                         "category": str(o.spec.category), "color": str(o.spec.color),
                         "role": o.role, "unseen": bool(o.spec.unseen),
                         "parts": [pt.name for pt in o.spec.parts],
                         "position": [round(float(v), 5) for v in pose.position],
                         "quat_xyzw": [round(float(v), 6) for v in pose.quat_xyzw]})
        t = self.target
        return {"seed": self.config.seed, "task": self.config.task, "tier": self.config.tier,
                "target": {"object": t.object, "part": t.part, "drawer": t.drawer, "place": t.place},
                "objects": objs,
                "drawers": {d: round(self.drawer_joint(d), 5) for d in self.cabinet.drawers},
                "cameras": list(self.cameras), "grounding_camera": GROUNDING_CAMERA,
                "renderer": self.world.renderer}

    def state_digest(self) -> str:
        return self.world.state_digest()

    def _obj(self, key: str) -> PlacedObject:
        if key not in self.objects:
            raise KeyError(f"no object {key!r} in the scene; objects: {list(self.objects)}")
        return self.objects[key]

    def _drawer_joint_index(self, drawer: str) -> int:
        drawers = list(self.cabinet.drawers)
        if drawer not in drawers:
            raise ValueError(f"unknown drawer {drawer!r}; drawers: {drawers}")
        return self._joint_index[self.cabinet.joint_names[drawer]]


__all__ = ["SceneConfig", "Workcell", "PlacedObject", "TaskTarget", "GROUNDING_CAMERA",
           "CAMERA_NAMES", "TABLE_TOP_Z"]
