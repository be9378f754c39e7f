"""URDF text from primitive shapes (boxes, cylinders, spheres), generated in code.

pybullet_data has no part-annotated objects or drawers, and ``createVisualShapeArray``
segfaults in pybullet 3.2.7, so every KITE asset is written as URDF text here and
loaded from a temporary file.

Conventions shared by every asset built with this module:

* Geometry is given in the *base frame* (the root link frame). Every child link is
  attached with a joint whose origin is the identity, so at joint position 0 a child
  link's frame coincides with the base frame; grasp points and interiors stated in the
  base frame are therefore also valid in the link frame.
* The root link's inertial origin is the link origin, so pybullet's "base COM frame"
  (``getBasePositionAndOrientation``) equals the base frame. Child links carry their own
  mass at their true volume-weighted centroid, so the body's physical centre of mass is
  right even though the root's is not where the geometry is.
* Inertia tensors are computed from the primitives (uniform density within a link).
"""

from __future__ import annotations

from dataclasses import dataclass
from xml.sax.saxutils import escape

import numpy as np

RGBA = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Prim:
    """One primitive inside a link, posed in the base frame.

    kind: ``"box"`` (size = full extents x, y, z), ``"cylinder"`` (size = radius, length;
    axis along the primitive's z) or ``"sphere"`` (size = radius,).
    rgba: colour of this primitive; ``None`` uses the link colour.
    collide: ``False`` makes it visual-only (it still appears in segmentation).
    visual: ``False`` makes it collision-only (e.g. a hidden flat spot under a round
    shape so fruit and lying cylinders do not roll away).
    """

    kind: str
    size: tuple[float, ...]
    xyz: Vec3 = (0.0, 0.0, 0.0)
    rpy: Vec3 = (0.0, 0.0, 0.0)
    rgba: RGBA | None = None
    collide: bool = True
    visual: bool = True


@dataclass(frozen=True)
class Link:
    """A named rigid link; ``mass`` is spread over its colliding primitives by volume."""

    name: str
    prims: tuple[Prim, ...]
    mass: float
    rgba: RGBA = (0.7, 0.7, 0.7, 1.0)


@dataclass(frozen=True)
class Joint:
    """Joint from ``parent`` to ``child`` with identity origin.

    kind ``"fixed"`` or ``"prismatic"`` (then axis, limits and damping apply).
    """

    name: str
    parent: str
    child: str
    kind: str = "fixed"
    axis: Vec3 = (1.0, 0.0, 0.0)
    lower: float = 0.0
    upper: float = 0.0
    damping: float = 0.0
    effort: float = 100.0
    velocity: float = 1.0


def _rot(rpy: Vec3) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def prim_volume(prim: Prim) -> float:
    if prim.kind == "box":
        return float(np.prod(prim.size))
    if prim.kind == "cylinder":
        return float(np.pi * prim.size[0] ** 2 * prim.size[1])
    if prim.kind == "sphere":
        return float(4.0 / 3.0 * np.pi * prim.size[0] ** 3)
    raise ValueError(f"unknown primitive kind {prim.kind!r}")


def _unit_inertia(prim: Prim) -> np.ndarray:
    """Inertia per unit mass about the primitive's centroid, in its own frame."""
    if prim.kind == "box":
        x, y, z = prim.size
        return np.diag([y * y + z * z, x * x + z * z, x * x + y * y]) / 12.0
    if prim.kind == "cylinder":
        r, h = prim.size
        a = (3 * r * r + h * h) / 12.0
        return np.diag([a, a, r * r / 2.0])
    if prim.kind == "sphere":
        return np.eye(3) * 0.4 * prim.size[0] ** 2
    raise ValueError(f"unknown primitive kind {prim.kind!r}")


def prim_corners(prim: Prim) -> np.ndarray:
    """(8, 3) corners of the primitive's oriented bounding box in the base frame."""
    if prim.kind == "box":
        h = np.asarray(prim.size) / 2.0
    elif prim.kind == "cylinder":
        h = np.array([prim.size[0], prim.size[0], prim.size[1] / 2.0])
    else:
        h = np.full(3, prim.size[0])
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    return (signs * h) @ _rot(prim.rpy).T + np.asarray(prim.xyz)


def links_aabb(links: tuple[Link, ...] | list[Link]) -> tuple[np.ndarray, np.ndarray]:
    """Conservative (lo, hi) AABB of all primitives of ``links`` in the base frame."""
    pts = np.concatenate([prim_corners(p) for ln in links for p in ln.prims])
    return pts.min(axis=0), pts.max(axis=0)


def mass_properties(link: Link) -> tuple[np.ndarray, np.ndarray]:
    """(centroid (3,), inertia (3, 3) about the centroid) of the colliding primitives."""
    # hidden flat spots are thin slivers: leave them out of the mass
    prims = [p for p in link.prims if p.collide and p.visual] or list(link.prims)
    vols = np.array([prim_volume(p) for p in prims])
    masses = link.mass * vols / vols.sum()
    centres = np.array([p.xyz for p in prims], dtype=float)
    com = (masses[:, None] * centres).sum(axis=0) / link.mass
    inertia = np.zeros((3, 3))
    for m, p, c in zip(masses, prims, centres):
        R = _rot(p.rpy)
        d = c - com
        inertia += m * (R @ _unit_inertia(p) @ R.T) + m * (np.dot(d, d) * np.eye(3) - np.outer(d, d))
    return com, inertia


def _f(v: float) -> str:
    return f"{float(v):.6g}"


def _v(vs) -> str:
    return " ".join(_f(v) for v in vs)


def _geometry(prim: Prim) -> str:
    if prim.kind == "box":
        return f'<box size="{_v(prim.size)}"/>'
    if prim.kind == "cylinder":
        return f'<cylinder radius="{_f(prim.size[0])}" length="{_f(prim.size[1])}"/>'
    if prim.kind == "sphere":
        return f'<sphere radius="{_f(prim.size[0])}"/>'
    raise ValueError(f"unknown primitive kind {prim.kind!r}")


def _link_xml(link: Link, *, root: bool, friction: Vec3) -> str:
    out = [f'  <link name="{escape(link.name)}">']
    lat, roll, spin = friction
    out.append(
        f'    <contact><lateral_friction value="{_f(lat)}"/><rolling_friction value="{_f(roll)}"/>'
        f'<spinning_friction value="{_f(spin)}"/></contact>'
    )
    if root and not link.prims:
        com, inertia = np.zeros(3), np.eye(3) * 1e-6
    else:
        com, inertia = mass_properties(link)
        if root:  # keep pybullet's base COM frame == base frame (see module doc)
            d = com
            inertia = inertia + link.mass * (np.dot(d, d) * np.eye(3) - np.outer(d, d))
            com = np.zeros(3)
    out.append(
        f'    <inertial><origin xyz="{_v(com)}" rpy="0 0 0"/><mass value="{_f(link.mass)}"/>'
        f'<inertia ixx="{_f(inertia[0, 0])}" ixy="{_f(inertia[0, 1])}" ixz="{_f(inertia[0, 2])}" '
        f'iyy="{_f(inertia[1, 1])}" iyz="{_f(inertia[1, 2])}" izz="{_f(inertia[2, 2])}"/></inertial>'
    )
    for i, prim in enumerate(link.prims):
        rgba = prim.rgba or link.rgba
        origin = f'<origin xyz="{_v(prim.xyz)}" rpy="{_v(prim.rpy)}"/>'
        geom = _geometry(prim)
        if prim.visual:
            out.append(
                f'    <visual>{origin}<geometry>{geom}</geometry>'
                f'<material name="{escape(link.name)}_{i}"><color rgba="{_v(rgba)}"/></material></visual>'
            )
        if prim.collide:
            out.append(f"    <collision>{origin}<geometry>{geom}</geometry></collision>")
    out.append("  </link>")
    return "\n".join(out)


def _joint_xml(j: Joint) -> str:
    out = [f'  <joint name="{escape(j.name)}" type="{j.kind}">']
    out.append(f'    <parent link="{escape(j.parent)}"/><child link="{escape(j.child)}"/>')
    out.append('    <origin xyz="0 0 0" rpy="0 0 0"/>')
    if j.kind == "prismatic":
        out.append(f'    <axis xyz="{_v(j.axis)}"/>')
        out.append(
            f'    <limit lower="{_f(j.lower)}" upper="{_f(j.upper)}" effort="{_f(j.effort)}" '
            f'velocity="{_f(j.velocity)}"/>'
        )
        out.append(f'    <dynamics damping="{_f(j.damping)}" friction="0"/>')
    out.append("  </joint>")
    return "\n".join(out)


def urdf_text(
    robot_name: str,
    links: list[Link] | tuple[Link, ...],
    joints: list[Joint] | tuple[Joint, ...] | None = None,
    *,
    friction: Vec3 = (1.0, 0.0005, 0.001),
) -> str:
    """URDF for ``links`` (the first is the root). Without ``joints`` every other link is
    fixed to the root. ``friction`` = (lateral, rolling, spinning) for every link."""
    if not links:
        raise ValueError("urdf_text needs at least one link")
    names = [ln.name for ln in links]
    if len(set(names)) != len(names):
        raise ValueError(f"duplicate link names in {robot_name!r}: {names}")
    if joints is None:
        joints = [Joint(f"{ln.name}_joint", links[0].name, ln.name) for ln in links[1:]]
    parts = [f'<?xml version="1.0"?>\n<robot name="{escape(robot_name)}">']
    parts += [_link_xml(ln, root=(i == 0), friction=friction) for i, ln in enumerate(links)]
    parts += [_joint_xml(j) for j in joints]
    parts.append("</robot>\n")
    return "\n".join(parts)
