"""A storage cabinet with three pull-out drawers (the KITE tabletop organizer), as URDF text.

Cabinet base frame: origin at the bottom centre of the carcass footprint, z up, the
**front faces -x** and the drawers open along **-x** (``opening_axis``); width along y.
Load it with ``fixed=True``. With the recommended placement (``RECOMMENDED_POSITION``
on the table, yaw 0) the front faces the Panda at the world origin and the three
handles are 0.12-0.35 m above the robot base, about 0.47 m in front of it.

Links: ``carcass`` (root: plinth, sides, back, dividers, top), ``drawer_<name>`` (floor,
walls, front panel; prismatic joint ``drawer_<name>_joint``, 0..``max_open``, damping ``DRAWER_DAMPING``)
and ``handle_<name>`` (a 12 cm x 14 mm x 14 mm bar standing 4 cm off the front on two
posts, fixed to its drawer). At q = 0 every link frame coincides with the base frame, so
``handle_center`` and ``interior`` are in the base frame with the drawers closed; add
``q * opening_axis`` for an open drawer.

A 6 cm plinth keeps the hand (which spans +-106 mm along the closing axis) off the table
when the fingers close vertically on the bottom handle.

pybullet's default velocity motors lock prismatic joints: after loading, call
:func:`release_drawers` (VELOCITY_CONTROL with force 2 N, which acts as ~2 N of friction).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pybullet

from robot.sim.objects import rgba
from robot.sim.urdf_text import Joint, Link, Prim, urdf_text

RECOMMENDED_POSITION = (0.68, 0.0, 0.625)  # base position on the table (top at z 0.625)
RECOMMENDED_YAW = 0.0
DRAWER_DAMPING = 30.0  # N s/m: a 20 N pull opens at ~0.6 m/s, so contents ride along
DRAWER_FRICTION_FORCE = 2.0  # N, the velocity-motor force that stands in for slide friction
DRAWERS = ("top", "middle", "bottom")

Box3 = tuple[tuple[float, float, float], tuple[float, float, float]]


@dataclass(frozen=True)
class CabinetSpec:
    urdf: str
    drawers: tuple[str, ...] = DRAWERS
    joint_names: dict[str, str] = field(default_factory=dict)  # drawer -> prismatic joint name
    drawer_link_names: dict[str, str] = field(default_factory=dict)
    handle_link_names: dict[str, str] = field(default_factory=dict)
    handle_center: dict[str, tuple[float, float, float]] = field(default_factory=dict)  # base frame, closed
    opening_axis: tuple[float, float, float] = (-1.0, 0.0, 0.0)  # base frame
    max_open: float = 0.25
    interior: dict[str, Box3] = field(default_factory=dict)  # drawer-link frame (= base frame at q=0)
    height: float = 0.0
    width: float = 0.0
    depth: float = 0.0
    handle_length: float = 0.12
    handle_thickness: float = 0.014  # the bar's extent along z: the fingers close on it vertically
    front_x: float = 0.0  # x of the drawer fronts' outer face in the base frame

    def handle_position(self, drawer: str, q: float) -> np.ndarray:
        """Handle bar centre in the base frame with ``drawer`` opened to ``q`` metres."""
        return np.asarray(self.handle_center[drawer]) + q * np.asarray(self.opening_axis)


def make_cabinet(rng: np.random.Generator | None = None) -> CabinetSpec:
    """The cabinet; with ``rng``, colours and size vary slightly (width 0.38-0.42 m,
    drawer openings 0.095-0.105 m)."""
    if rng is None:
        width, dh = 0.40, 0.10
        body_c, front_c, handle_c = rgba("white"), rgba("grey"), rgba("silver")
    else:
        width, dh = float(rng.uniform(0.38, 0.42)), float(rng.uniform(0.095, 0.105))
        words = ("white", "grey", "brown", "blue", "green")
        body_c = rgba(words[int(rng.integers(len(words)))], rng)
        front_c = rgba(words[int(rng.integers(len(words)))], rng)
        handle_c = rgba(("silver", "black")[int(rng.integers(2))], rng)
    depth, plinth, t, wall, fp = 0.32, 0.06, 0.012, 0.012, 0.015
    height = plinth + 4 * t + 3 * dh
    x0, x1 = -depth / 2, depth / 2  # front, back

    def bx(size, xyz) -> Prim:
        return Prim("box", tuple(float(s) for s in size), tuple(float(v) for v in xyz))

    carcass = [
        bx((depth - 0.03, width - 0.03, plinth), (0.015, 0.0, plinth / 2)),  # recessed plinth
        bx((t, width, height - plinth), (x1 - t / 2, 0.0, (plinth + height) / 2)),  # back
    ]
    for sy in (1, -1):
        carcass.append(bx((depth, wall, height - plinth), (0.0, sy * (width - wall) / 2, (plinth + height) / 2)))
    for k in range(4):  # bottom board, two dividers, top
        z = plinth + k * (dh + t)
        carcass.append(bx((depth, width, t), (0.0, 0.0, z + t / 2)))

    links = [Link("carcass", tuple(carcass), 15.0, body_c)]
    joints, spec = [], dict(joint_names={}, drawer_link_names={}, handle_link_names={}, handle_center={}, interior={})
    inner_w = width - 2 * wall - 0.006  # 3 mm slide clearance on each side
    box_d = depth - t - 0.01  # drawer box depth behind the front panel
    wall_h, dt = 0.065, 0.008
    for k, name in enumerate(reversed(DRAWERS)):  # k = 0 is the bottom drawer
        z_open = plinth + t + k * (dh + t)  # bottom of the opening
        zf = z_open + 0.004  # drawer floor bottom (4 mm clearance)
        xb0, xb1 = x0, x0 + box_d
        prims = [
            bx((box_d, inner_w, dt), ((xb0 + xb1) / 2, 0.0, zf + dt / 2)),  # floor
            bx((dt, inner_w, wall_h), (xb1 - dt / 2, 0.0, zf + wall_h / 2)),  # back wall
            bx((fp, width - 0.004, dh - 0.004), (x0 - fp / 2, 0.0, z_open + dh / 2)),  # front panel
        ]
        for sy in (1, -1):
            prims.append(bx((box_d, dt, wall_h), ((xb0 + xb1) / 2, sy * (inner_w - dt) / 2, zf + wall_h / 2)))
        dname, hname, jname = f"drawer_{name}", f"handle_{name}", f"drawer_{name}_joint"
        links.append(Link(dname, tuple(prims), 0.6, front_c))
        zc = z_open + dh / 2
        hx = x0 - fp - 0.04  # bar centre 4 cm in front of the panel
        post_len = 0.04 - 0.007
        handle = [bx((0.014, 0.12, 0.014), (hx, 0.0, zc))]
        for sy in (1, -1):
            handle.append(bx((post_len, 0.012, 0.012), (x0 - fp - post_len / 2, sy * 0.05, zc)))
        links.append(Link(hname, tuple(handle), 0.05, handle_c))
        joints.append(Joint(jname, "carcass", dname, "prismatic", axis=(-1.0, 0.0, 0.0), lower=0.0, upper=0.25,
                            damping=DRAWER_DAMPING, effort=100.0, velocity=1.0))
        joints.append(Joint(f"{hname}_joint", dname, hname))
        spec["joint_names"][name] = jname
        spec["drawer_link_names"][name] = dname
        spec["handle_link_names"][name] = hname
        spec["handle_center"][name] = (float(hx), 0.0, float(zc))
        iy = inner_w / 2 - dt
        spec["interior"][name] = ((float(xb0), float(-iy), float(zf + dt)), (float(xb1 - dt), float(iy), float(z_open + dh)))
    urdf = urdf_text("kite_cabinet", links, joints, friction=(1.0, 0.0, 0.0))
    return CabinetSpec(urdf=urdf, drawers=DRAWERS, max_open=0.25, height=float(height), width=float(width),
                       depth=float(depth), front_x=float(x0 - fp), **spec)


def drawer_joint_indices(client, body_id: int, spec: CabinetSpec) -> dict[str, int]:
    """Drawer name -> pybullet joint index of a loaded cabinet (``client``: BulletClient)."""
    by_name = {client.getJointInfo(body_id, j)[1].decode(): j for j in range(client.getNumJoints(body_id))}
    return {d: by_name[spec.joint_names[d]] for d in spec.drawers}


def release_drawers(client, body_id: int, spec: CabinetSpec, force: float = DRAWER_FRICTION_FORCE) -> None:
    """Replace pybullet's locking default motors by ~``force`` N of slide friction."""
    for j in drawer_joint_indices(client, body_id, spec).values():
        client.setJointMotorControl2(body_id, j, pybullet.VELOCITY_CONTROL, targetVelocity=0.0, force=force)
