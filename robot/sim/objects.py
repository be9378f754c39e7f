"""Procedural tabletop objects with named, segmentation-visible parts.

Every object is URDF text built from primitives (:mod:`robot.sim.urdf_text`):

* **Base frame**: origin at the object's *bottom centre* (AABB centre in x/y, z = 0 at the
  lowest point), so an object resting upright sits at ``z = table height``. x is the long
  axis, z is up; "left" = +y (standing behind the object looking along +x, +y is on your
  left, as ROS REP 103). The base link ``"base"`` is a tiny geometry-free link whose
  inertial origin is the link origin, so pybullet's base COM frame *is* the base frame
  (no pitfall-2 offset); geometry lives in child links joined by fixed joints, one link per
  part, so ``(seg >> 24) - 1`` identifies the part (map link names to indices with
  :func:`link_index_map`).
* **Grasps** (:class:`PartSpec`): ``grasp_point`` is where ``panda_grasptarget`` goes for a
  top-down grasp (fingertips reach 11.2 mm past it; the palm is 35 mm above it, so the
  point is at most 30 mm below the top of what lies under the hand), ``grasp_yaw`` is
  the finger-closing direction about base z, ``width`` the part's extent along it.
  World yaw of the closing axis = object yaw + ``grasp_yaw`` (mod pi: the gripper is
  symmetric).
* Lateral friction 1.0 on every link (grasps hold when 2*mu*F > m*g).

Sides: a part called "left ..." lies at +y, "right ..." at -y (clamp: "top" +y, "bottom"
-y). With the object at world yaw psi its left part lies towards world (-sin psi, cos psi);
mirror-image pairs look alike, so which one a *viewer* calls left is for the scene to
decide from the grounding camera (e.g. compare the parts' projected u).

Household objects (``make_household``, builders in :mod:`robot.sim.household_objects`) are
randomised per call; semantic-grasp objects (``make_semantic``, builders in
:mod:`robot.sim.semantic_objects`) are deterministic per instance index.

pybullet caches a URDF by *path* within a client: rewriting a file and loading it again
gives the old model, so write each text to a fresh file name (``SimWorld.load_urdf_text``
does). Ray tests miss a freshly loaded multi-link body's child links until the next
``stepSimulation``/``performCollisionDetection``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Callable

import numpy as np

from robot.sim.urdf_text import RGBA, Link, Prim, links_aabb, urdf_text

FLAT_SPOT_H = 0.002  # hidden collision sliver under round shapes so they do not roll
BASE_MASS = 0.005  # the geometry-free root link


@dataclass(frozen=True)
class PartSpec:
    """A graspable named part. Coordinates in the object's base frame (metres, radians)."""

    name: str  # paper part name: "handle", "head", "ear", "cap", ...
    link_name: str  # URDF link holding this part's geometry
    grasp_point: tuple[float, float, float]  # where panda_grasptarget goes (top-down grasp)
    grasp_yaw: float  # finger-closing axis direction about base z (the part is narrow along it)
    width: float  # part extent along the closing axis at the grasp point (<= 0.07)
    aliases: tuple[str, ...] = ()  # other instruction-facing names ("hammerhead", "tummy")
    # Order of the part's rotational symmetry about base z at the grasp: 0 = any yaw (sphere,
    # upright cylinder), 4 = a cube, 2 = none beyond the gripper's own 180° symmetry. The
    # demonstrator picks a canonical yaw among equivalent grasps, so a waypoint's orientation
    # is a function of what the camera can see.
    yaw_symmetry: int = 2


@dataclass(frozen=True)
class ObjectSpec:
    """One object instance ready to load.

    ``half_extents``: conservative half sizes of the base-frame AABB at rest; the object
    occupies about ``[-hx, hx] x [-hy, hy] x [0, 2 hz]`` (origin at the bottom centre).
    ``links``: every geometry link (parts plus structural links such as a shoe's sole).
    ``interior``: for containers, the (lo, hi) base-frame box an object must be in to
    count as "in" it.
    """

    name: str
    instance: str  # "lemon", "hammer/2"
    category: str  # "household" | "rigid" | "deformable" | "articulated"
    color: str  # colour word for instructions
    urdf: str
    parts: tuple[PartSpec, ...]
    half_extents: tuple[float, float, float]
    mass: float
    is_container: bool = False
    unseen: bool = False
    links: tuple[str, ...] = ()
    interior: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    aliases: tuple[str, ...] = ()  # other names for the object ("lego", "expo marker")

    def part(self, name: str) -> PartSpec:
        """The part called ``name`` (or with that alias)."""
        for p in self.parts:
            if p.name == name or name in p.aliases:
                return p
        raise KeyError(f"{self.instance} has no part {name!r}; parts: {[p.name for p in self.parts]}")


# -- colours ---------------------------------------------------------------------------

COLORS: dict[str, RGBA] = {
    "yellow": (0.95, 0.83, 0.15, 1.0),
    "green": (0.22, 0.62, 0.2, 1.0),
    "red": (0.82, 0.13, 0.12, 1.0),
    "blue": (0.15, 0.3, 0.82, 1.0),
    "orange": (0.95, 0.5, 0.1, 1.0),
    "purple": (0.42, 0.15, 0.52, 1.0),
    "brown": (0.45, 0.28, 0.13, 1.0),
    "black": (0.08, 0.08, 0.09, 1.0),
    "white": (0.93, 0.93, 0.92, 1.0),
    "grey": (0.55, 0.55, 0.57, 1.0),
    "pink": (0.95, 0.52, 0.7, 1.0),
    "silver": (0.76, 0.77, 0.8, 1.0),
}


def rgba(word: str, rng: np.random.Generator | None = None, jitter: float = 0.04) -> RGBA:
    """Palette colour, optionally jittered so instances are not pixel-identical."""
    base = np.array(COLORS[word][:3])
    if rng is not None:
        base = np.clip(base + rng.uniform(-jitter, jitter, 3), 0.0, 1.0)
    return (float(base[0]), float(base[1]), float(base[2]), 1.0)


# -- primitive helpers (all in the base frame) ------------------------------------------


def box(size, xyz, yaw: float = 0.0, rgba_: RGBA | None = None) -> Prim:
    return Prim("box", tuple(float(s) for s in size), tuple(float(v) for v in xyz), (0.0, 0.0, float(yaw)), rgba_)


def cyl_up(r: float, h: float, x: float, y: float, z0: float, rgba_: RGBA | None = None) -> Prim:
    """Vertical cylinder standing on z0."""
    return Prim("cylinder", (r, h), (x, y, z0 + h / 2), (0.0, 0.0, 0.0), rgba_)


def cyl_lying(r: float, length: float, x: float, y: float, yaw: float = 0.0, z: float | None = None,
              rgba_: RGBA | None = None) -> list[Prim]:
    """Cylinder lying on the table along direction ``yaw``, plus a hidden flat spot."""
    zc = r if z is None else z
    prims = [Prim("cylinder", (r, length), (x, y, zc), (0.0, np.pi / 2, yaw), rgba_)]
    if zc - r < 1e-9:
        prims.append(Prim("box", (length * 0.8, r * 0.8, FLAT_SPOT_H), (x, y, FLAT_SPOT_H / 2),
                          (0.0, 0.0, yaw), visual=False))
    return prims


def sphere_resting(r: float, x: float, y: float, rgba_: RGBA | None = None) -> list[Prim]:
    """Sphere resting on the table, plus a hidden flat spot."""
    return [Prim("sphere", (r,), (x, y, r), rgba=rgba_),
            Prim("box", (0.6 * r, 0.6 * r, FLAT_SPOT_H), (x, y, FLAT_SPOT_H / 2), visual=False)]


def ring(r_out: float, t: float, z0: float, h: float, n: int = 16, cx: float = 0.0, cy: float = 0.0,
         rgba_: RGBA | None = None) -> list[Prim]:
    """A hollow ring of ``n`` wall boxes (outer radius r_out, thickness t) from z0 to z0+h.
    One box is centred on the +x axis."""
    r_mid = r_out - t / 2
    seg = 2 * r_mid * np.tan(np.pi / n) * 1.04
    out = []
    for i in range(n):
        a = 2 * np.pi * i / n
        out.append(box((t, seg, h), (cx + r_mid * np.cos(a), cy + r_mid * np.sin(a), z0 + h / 2), a, rgba_))
    return out


def grasp_z(top: float, floor: float = 0.0) -> float:
    """EE height for a top-down grasp of something whose top is ``top``: 30 mm down (the
    palm is 35 mm above the EE) but keeping the fingertips >= 7 mm above ``floor``."""
    return float(max(floor + 0.018, top - 0.03))


# -- assembly ---------------------------------------------------------------------------


def assemble(name: str, instance: str, category: str, color: str, links: list[Link], parts: list[PartSpec], *,
             is_container: bool = False, unseen: bool = False,
             interior: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None,
             aliases: tuple[str, ...] = ()) -> ObjectSpec:
    """Recentre x/y on the AABB centre, put z = 0 at the bottom, and write the URDF."""
    lo, hi = links_aabb(links)
    shift = np.array([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])

    def mv(v) -> tuple[float, float, float]:
        w = np.asarray(v, dtype=float) + shift
        return (float(w[0]), float(w[1]), float(w[2]))

    links = [dataclasses.replace(ln, prims=tuple(dataclasses.replace(p, xyz=mv(p.xyz)) for p in ln.prims))
             for ln in links]
    parts = [dataclasses.replace(p, grasp_point=mv(p.grasp_point)) for p in parts]
    if interior is not None:
        interior = (mv(interior[0]), mv(interior[1]))
    for p in parts:
        if p.width > 0.07:
            raise ValueError(f"{instance}: part {p.name!r} is {p.width:.3f} m wide, more than the 0.07 m the Panda grasps")
    lo, hi = links_aabb(links)
    half = (float(max(-lo[0], hi[0])), float(max(-lo[1], hi[1])), float(hi[2] / 2))
    root = Link("base", (), BASE_MASS)
    mass = BASE_MASS + sum(ln.mass for ln in links)
    robot_name = instance.replace("/", "_").replace(" ", "_")
    return ObjectSpec(name=name, instance=instance, category=category, color=color,
                      urdf=urdf_text(robot_name, [root, *links]), parts=tuple(parts),
                      half_extents=half, mass=float(mass), is_container=is_container, unseen=unseen,
                      links=tuple(ln.name for ln in links), interior=interior, aliases=aliases)


def body_part(grasp_point, grasp_yaw: float, width: float, link: str = "body", yaw_symmetry: int = 2) -> PartSpec:
    return PartSpec("body", link, tuple(float(v) for v in grasp_point), float(grasp_yaw), float(width),
                    yaw_symmetry=yaw_symmetry)


def link_index_map(client, body_id: int) -> dict[str, int]:
    """Link name -> pybullet link index (-1 for the base) for a loaded body.
    ``client`` is a ``BulletClient`` (or the ``pybullet`` module)."""
    out = {client.getBodyInfo(body_id)[0].decode(): -1}
    for j in range(client.getNumJoints(body_id)):
        out[client.getJointInfo(body_id, j)[12].decode()] = j
    return out


# -- public catalogue (household objects are in robot.sim.household_objects) -------------


def household_names() -> tuple[str, ...]:
    """Instruction-facing household object names (spaces, lower case)."""
    from robot.sim.household_objects import HOUSEHOLD  # lazy: that module imports this one

    return tuple(HOUSEHOLD)


def make_household(name: str, rng: np.random.Generator) -> ObjectSpec:
    """A random instance (size, proportions, colour) of household object ``name``."""
    from robot.sim.household_objects import HOUSEHOLD

    try:
        builder: Callable[[np.random.Generator], ObjectSpec] = HOUSEHOLD[name]
    except KeyError as e:
        raise KeyError(f"unknown household object {name!r}; known: {sorted(HOUSEHOLD)}") from e
    return builder(rng)


def semantic_names() -> dict[str, tuple[str, ...]]:
    """Semantic-grasp objects by category: "rigid", "deformable", "articulated"."""
    from robot.sim.semantic_objects import CATEGORIES

    return {k: tuple(v) for k, v in CATEGORIES.items()}


def num_instances(name: str) -> int:
    """How many instances ``make_semantic(name, i)`` has (the last ones are unseen)."""
    from robot.sim.semantic_objects import NUM_INSTANCES, builder_for

    builder_for(name)
    return NUM_INSTANCES


def make_semantic(name: str, instance: int) -> ObjectSpec:
    """Deterministic instance ``instance`` (0-based) of semantic-grasp object ``name``."""
    from robot.sim.semantic_objects import make

    return make(name, instance)


def part_names(name: str, *, semantic: bool | None = None) -> tuple[str, ...]:
    """Part names of object ``name``. Names that are both household and semantic objects
    ("scissors", "marker") give the semantic parts unless ``semantic=False``."""
    from robot.sim.semantic_objects import BUILDERS

    if name in BUILDERS and semantic is not False:
        return tuple(p.name for p in make_semantic(name, 0).parts)
    return tuple(p.name for p in make_household(name, np.random.default_rng(0)).parts)
