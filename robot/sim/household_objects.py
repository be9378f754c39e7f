"""Household objects of the KITE tabletop tiers (lemon, screwdriver, lego, bowl, ...).

Each builder draws sizes, proportions and colour from ``rng`` within plausible ranges that
a Panda (8 cm max opening) can grasp. Round and lying shapes get a hidden flat spot so
they rest where they are placed. Conventions: :mod:`robot.sim.objects`.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from robot.sim.objects import (
    ObjectSpec,
    PartSpec,
    assemble,
    body_part,
    box,
    cyl_lying,
    cyl_up,
    grasp_z,
    rgba,
    ring,
    sphere_resting,
)
from robot.sim.urdf_text import Link, Prim

HALF_PI = float(np.pi / 2)


def _pick(rng: np.random.Generator, words: tuple[str, ...]) -> str:
    return words[int(rng.integers(len(words)))]


def _simple(name: str, color: str, prims: list[Prim], mass: float, grasp, yaw: float, width: float,
            aliases: tuple[str, ...] = (), rgba_=None, rng=None, yaw_symmetry: int = 2) -> ObjectSpec:
    link = Link("body", tuple(prims), mass, rgba_ or rgba(color, rng))
    return assemble(name, name, "household", color, [link], [body_part(grasp, yaw, width, yaw_symmetry=yaw_symmetry)],
                    aliases=aliases)


def _citrus(name: str, color: str, r_range, elong_range, mass: float):
    def build(rng: np.random.Generator) -> ObjectSpec:
        r = rng.uniform(*r_range)
        tip_r = 0.55 * r
        tip_x = rng.uniform(*elong_range) * r - tip_r
        prims = sphere_resting(r, 0.0, 0.0)
        # tips: smaller spheres on the axis, not touching the table
        prims += [Prim("sphere", (tip_r,), (sx * tip_x, 0.0, r)) for sx in (-1, 1)]
        return _simple(name, color, prims, mass, (0.0, 0.0, grasp_z(2 * r)), HALF_PI, 2 * r, rng=rng)
    return build


def _round_fruit(name: str, colors: tuple[str, ...], r_range, mass: float, stem: bool):
    def build(rng: np.random.Generator) -> ObjectSpec:
        color = _pick(rng, colors)
        r = rng.uniform(*r_range)
        prims = sphere_resting(r, 0.0, 0.0)
        top = 2 * r
        if stem:  # the palm must clear the stem too
            prims.append(cyl_up(0.003, 0.012, 0.0, 0.0, 2 * r - 0.003, rgba("brown")))
            top += 0.009
        return _simple(name, color, prims, mass, (0.0, 0.0, grasp_z(top)), HALF_PI, 2 * r, rng=rng, yaw_symmetry=0)
    return build


def screwdriver(rng: np.random.Generator) -> ObjectSpec:
    color = _pick(rng, ("red", "yellow", "blue", "green", "black"))
    rh, lh, ls = rng.uniform(0.011, 0.014), rng.uniform(0.08, 0.1), rng.uniform(0.07, 0.1)
    prims = cyl_lying(rh, lh, -lh / 2, 0.0, rgba_=rgba(color, rng))
    prims += [Prim("cylinder", (0.0032, ls), (ls / 2, 0.0, rh), (0.0, HALF_PI, 0.0), rgba("silver"))]
    prims.append(box((0.008, 0.006, 0.0015), (ls + 0.002, 0.0, rh), 0.0, rgba("silver")))
    return _simple("screwdriver", color, prims, 0.1, (-lh / 2, 0.0, grasp_z(2 * rh)), HALF_PI, 2 * rh)


def lego_brick(rng: np.random.Generator) -> ObjectSpec:
    color = _pick(rng, ("red", "blue", "yellow", "green"))
    nx, u, h = int(rng.integers(2, 5)), 0.016, 0.0192
    prims = [box((nx * u, 2 * u, h), (0.0, 0.0, h / 2))]
    for i in range(nx):
        for j in range(2):
            prims.append(cyl_up(0.0048, 0.0034, (i - (nx - 1) / 2) * u, (j - 0.5) * u, h))
    return _simple("lego brick", color, prims, 0.03, (0.0, 0.0, grasp_z(h)), HALF_PI, 2 * u,
                   aliases=("lego", "lego block"), rng=rng)


def bowl(rng: np.random.Generator) -> ObjectSpec:
    color = _pick(rng, ("green", "blue", "red", "white", "yellow", "orange"))
    r_out, h, t, floor, rim_h = rng.uniform(0.06, 0.075), rng.uniform(0.048, 0.06), 0.006, 0.008, 0.015
    c = rgba(color, rng)
    body = Link("body", tuple([cyl_up(r_out - 0.004, floor, 0, 0, 0)] + ring(r_out, t, floor, h - rim_h - floor)),
                0.12, c)
    rim = Link("rim", tuple(ring(r_out, t, h - rim_h, rim_h)), 0.03, c)
    wall_x = r_out - t / 2
    parts = [
        PartSpec("body", "body", (wall_x, 0.0, max(h - 0.03, floor + 0.016)), 0.0, t),
        PartSpec("rim", "rim", (-wall_x, 0.0, h - 0.005), 0.0, t, aliases=("edge", "lip")),
    ]
    inner = (r_out - t) * 0.75
    interior = ((-inner, -inner, floor - 0.002), (inner, inner, h + 0.01))
    return assemble("bowl", "bowl", "household", color, [body, rim], parts, is_container=True, interior=interior)


def marker(rng: np.random.Generator) -> ObjectSpec:
    color = _pick(rng, ("black", "blue", "red", "green"))
    r, length, lc = rng.uniform(0.008, 0.0105), rng.uniform(0.11, 0.135), 0.035
    rc = r + 0.0015
    prims = cyl_lying(r, length - lc, -lc / 2, 0.0, rgba_=rgba("white"))
    prims += cyl_lying(rc, lc, (length - lc) / 2, 0.0, rgba_=rgba(color, rng))
    return _simple("marker", color, prims, 0.02, (0.0, 0.0, grasp_z(2 * rc)), HALF_PI, 2 * rc,
                   aliases=("expo marker", "dry-erase marker", "pen"))


def _tapered(segments: list[tuple[float, float]], color: str, rng) -> list[Prim]:
    """Lying cylinders along +x (radius, length), bottoms on the table."""
    prims, x = [], 0.0
    for r, length in segments:
        prims += cyl_lying(r, length, x + length / 2, 0.0, rgba_=rgba(color, rng))
        x += length * 0.95
    return prims


def eggplant(rng: np.random.Generator) -> ObjectSpec:
    r1 = rng.uniform(0.027, 0.032)
    segs = [(r1, rng.uniform(0.05, 0.07)), (0.8 * r1, rng.uniform(0.04, 0.05)), (0.6 * r1, 0.03)]
    prims = _tapered(segs, "purple", rng)
    x_end = sum(s[1] for s in segs) * 0.95
    prims += cyl_lying(0.006, 0.025, x_end + 0.01, 0.0, z=0.6 * r1, rgba_=rgba("green"))
    return _simple("eggplant", "purple", prims, 0.2, (segs[0][1] / 2, 0.0, grasp_z(2 * r1)), HALF_PI, 2 * r1)


def carrot(rng: np.random.Generator) -> ObjectSpec:
    r0, length = rng.uniform(0.013, 0.017), rng.uniform(0.13, 0.17)
    segs = [(r0, length * 0.4), (0.75 * r0, length * 0.35), (0.45 * r0, length * 0.25)]
    prims = _tapered(segs, "orange", rng)
    prims.append(box((0.03, 0.012, 0.008), (-0.013, 0.0, r0), 0.0, rgba("green")))
    return _simple("carrot", "orange", prims, 0.07, (segs[0][1] / 2, 0.0, grasp_z(2 * r0)), HALF_PI, 2 * r0)


def corn(rng: np.random.Generator) -> ObjectSpec:
    r, length = rng.uniform(0.02, 0.025), rng.uniform(0.14, 0.18)
    prims = cyl_lying(r, length, 0.0, 0.0, rgba_=rgba("yellow", rng))
    prims += cyl_lying(r * 0.7, 0.035, -length / 2 - 0.016, 0.0, z=r, rgba_=rgba("green"))
    return _simple("corn", "yellow", prims, 0.2, (0.0, 0.0, grasp_z(2 * r)), HALF_PI, 2 * r, aliases=("corn cob",))


def banana(rng: np.random.Generator) -> ObjectSpec:
    r, arc_r, n = rng.uniform(0.016, 0.019), rng.uniform(0.1, 0.13), 5
    span = rng.uniform(1.0, 1.3)
    prims, seg_len = [], arc_r * span / n * 1.1
    angles = [(i - (n - 1) / 2) * span / n for i in range(n)]
    for a in angles:  # arc bending towards +y; each segment tangent to the arc
        prims += cyl_lying(r, seg_len, arc_r * np.sin(a), arc_r * (1 - np.cos(a)), yaw=a, rgba_=rgba("yellow", rng))
    return _simple("banana", "yellow", prims, 0.12, (0.0, 0.0, grasp_z(2 * r)), HALF_PI, 2 * r)


def scissors(rng: np.random.Generator) -> ObjectSpec:
    from robot.sim.semantic_objects import scissors_links  # shares the semantic geometry

    color = _pick(rng, ("red", "blue", "black", "orange", "green"))
    links, parts = scissors_links(rng, rgba(color, rng))
    merged = Link("body", tuple(p for ln in links for p in ln.prims), sum(ln.mass for ln in links), rgba(color))
    joint = next(p for p in parts if p.name == "joint")
    return assemble("scissors", "scissors", "household", color, [merged],
                    [body_part(joint.grasp_point, joint.grasp_yaw, joint.width)])


def ketchup_bottle(rng: np.random.Generator) -> ObjectSpec:
    r, h = rng.uniform(0.024, 0.03), rng.uniform(0.13, 0.16)
    prims = [cyl_up(r, h, 0, 0, 0, rgba("red", rng)), cyl_up(0.6 * r, 0.02, 0, 0, h, rgba("white"))]
    return _simple("ketchup bottle", "red", prims, 0.3, (0.0, 0.0, grasp_z(h + 0.02)), 0.0, 2 * r,
                   aliases=("ketchup", "sauce bottle"), yaw_symmetry=0)


def coffee_pod(rng: np.random.Generator) -> ObjectSpec:
    color = _pick(rng, ("red", "blue", "green", "brown"))
    r, h = rng.uniform(0.021, 0.024), rng.uniform(0.04, 0.045)
    prims = [cyl_up(r, h, 0, 0, 0, rgba(color, rng)), cyl_up(r + 0.002, 0.003, 0, 0, h, rgba("silver"))]
    return _simple("coffee pod", color, prims, 0.015, (0.0, 0.0, grasp_z(h + 0.003)), 0.0, 2 * (r + 0.002),
                   aliases=("pod", "k-cup"), yaw_symmetry=0)


def mug(rng: np.random.Generator) -> ObjectSpec:
    color = _pick(rng, ("white", "blue", "red", "green", "yellow"))
    r_out, h, t, floor = rng.uniform(0.037, 0.042), rng.uniform(0.08, 0.095), 0.006, 0.008
    c = rgba(color, rng)
    body = Link("body", tuple([cyl_up(r_out - 0.003, floor, 0, 0, 0)] + ring(r_out, t, floor, h - floor)), 0.25, c)
    hx, bar_t, bar_w = -(r_out + 0.022), 0.008, 0.012
    z_lo, z_hi = h - 0.062, h - 0.01  # vertical grip covers the finger pads at grasp height
    handle = Link("handle", (
        box((bar_t, bar_w, z_hi - z_lo), (hx, 0.0, (z_lo + z_hi) / 2)),
        box((0.026, bar_w, 0.008), (hx + 0.013, 0.0, z_hi - 0.004)),
        box((0.026, bar_w, 0.008), (hx + 0.013, 0.0, z_lo + 0.004)),
    ), 0.05, c)
    parts = [
        PartSpec("body", "body", (r_out - t / 2, 0.0, h - 0.03), 0.0, t, aliases=("rim",)),
        PartSpec("handle", "handle", (hx, 0.0, h - 0.03), HALF_PI, bar_w),
    ]
    inner = (r_out - t) * 0.75
    return assemble("mug", "mug", "household", color, [body, handle], parts, is_container=True,
                    interior=((-inner, -inner, floor - 0.002), (inner, inner, h + 0.01)), aliases=("cup",))


def block(rng: np.random.Generator) -> ObjectSpec:
    color = _pick(rng, ("red", "blue", "green", "yellow", "orange", "purple"))
    s = rng.uniform(0.035, 0.055)
    return _simple("block", color, [box((s, s, s), (0, 0, s / 2))], 0.08, (0.0, 0.0, grasp_z(s)), 0.0, s,
                   aliases=("cube", "wooden block"), rng=rng, yaw_symmetry=4)


def sponge(rng: np.random.Generator) -> ObjectSpec:
    color = _pick(rng, ("yellow", "green", "blue", "pink"))
    sx, sy, sz = rng.uniform(0.085, 0.1), rng.uniform(0.055, 0.065), rng.uniform(0.025, 0.035)
    return _simple("sponge", color, [box((sx, sy, sz), (0, 0, sz / 2))], 0.03, (0.0, 0.0, grasp_z(sz)), HALF_PI, sy,
                   rng=rng)


def soda_can(rng: np.random.Generator) -> ObjectSpec:
    color = _pick(rng, ("red", "blue", "silver", "green"))
    r, h = rng.uniform(0.03, 0.033), rng.uniform(0.11, 0.123)
    return _simple("soda can", color, [cyl_up(r, h, 0, 0, 0)], 0.2, (0.0, 0.0, grasp_z(h)), 0.0, 2 * r,
                   aliases=("can",), rng=rng, yaw_symmetry=0)


HOUSEHOLD: dict[str, Callable[[np.random.Generator], ObjectSpec]] = {
    "lemon": _citrus("lemon", "yellow", (0.024, 0.029), (1.15, 1.3), 0.1),
    "lime": _citrus("lime", "green", (0.02, 0.024), (1.05, 1.15), 0.07),
    "orange": _round_fruit("orange", ("orange",), (0.03, 0.034), 0.15, stem=False),
    "apple": _round_fruit("apple", ("red", "green"), (0.029, 0.034), 0.15, stem=True),
    "screwdriver": screwdriver,
    "lego brick": lego_brick,
    "bowl": bowl,
    "marker": marker,
    "eggplant": eggplant,
    "carrot": carrot,
    "corn": corn,
    "banana": banana,
    "scissors": scissors,
    "ketchup bottle": ketchup_bottle,
    "coffee pod": coffee_pod,
    "mug": mug,
    "block": block,
    "sponge": sponge,
    "soda can": soda_can,
}
