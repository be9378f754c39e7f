"""Semantic-grasp objects ("pick up the X by the Y"), one URDF link per named part.

The paper's three categories: rigid tools (hammer, T-tool), deformable-like (shoe,
stuffed animal) and articulated-like (pliers, clamp, scissors, marker with cap). Here all
are rigid multi-link bodies lying flat on the table; what matters for grounding is that
each part is its own link (segmentation) with a top-down grasp (see
:mod:`robot.sim.objects` for frames). Sides: "left" = +y, "right" = -y of the base frame;
for the clamp "top" = +y, "bottom" = -y. Mirror-image parts look alike on purpose (the
paper's symmetry failures); which one a viewer calls "left" after the object is yawed is
decided by the scene from the camera, not here.

Every grasp is laid out so that at full opening (8 cm) the fingers (10 mm thick, 20 mm
wide) and the palm (35 mm above the EE) clear every other link of the object;
tests/robot/test_assets.py checks this with pybullet contact queries.

Instances are deterministic: instance i of a name always has the same sizes and colours;
the last ``NUM_UNSEEN`` instances are held out (``unseen=True``).
"""

from __future__ import annotations

import zlib
from typing import Callable

import numpy as np

from robot.sim.objects import (
    ObjectSpec,
    PartSpec,
    assemble,
    box,
    cyl_lying,
    cyl_up,
    grasp_z,
    rgba,
    ring,
    sphere_resting,
)
from robot.sim.urdf_text import RGBA, Link, Prim

NUM_INSTANCES = 6
NUM_UNSEEN = 2
HALF_PI = float(np.pi / 2)


def _pick(rng: np.random.Generator, words: tuple[str, ...]) -> str:
    return words[int(rng.integers(len(words)))]


def _part(name: str, link: str, xyz, yaw: float, width: float, aliases: tuple[str, ...] = ()) -> PartSpec:
    return PartSpec(name, link, tuple(float(v) for v in xyz), float(yaw), float(width), aliases)


def _bar(p0, p1, width: float, h: float, rgba_: RGBA | None = None) -> tuple[Prim, float, float]:
    """Box of height h lying on the table from p0 to p1 (x, y); returns (prim, length, yaw)."""
    d = np.subtract(p1, p0)
    length, yaw = float(np.hypot(*d)), float(np.arctan2(d[1], d[0]))
    c = (np.add(p0, p1)) / 2
    return box((length, width, h), (c[0], c[1], h / 2), yaw, rgba_), length, yaw


# -- rigid ------------------------------------------------------------------------------


def hammer(rng: np.random.Generator) -> tuple[str, list[Link], list[PartSpec]]:
    r, lh, le = rng.uniform(0.011, 0.015), rng.uniform(0.14, 0.18), rng.uniform(0.06, 0.08)
    hx, hy = rng.uniform(0.026, 0.034), rng.uniform(0.085, 0.105)
    wood, grip, metal = _pick(rng, ("brown", "yellow", "red", "orange")), _pick(rng, ("black", "red", "blue")), \
        _pick(rng, ("grey", "silver", "black"))
    rg = r + 0.0015
    end = Link("end", tuple(cyl_lying(rg, le, le / 2, 0.0)), 0.04, rgba(grip, rng))
    handle = Link("handle", tuple(cyl_lying(r, lh, le + lh / 2 - 0.002, 0.0)), 0.08, rgba(wood, rng))
    xh = le + lh + hx / 2 - 0.004
    head_prims = [box((hx, hy, 2 * r), (xh, 0.0, r)),
                  Prim("cylinder", (min(0.6 * hx, r), 0.012), (xh, -hy / 2 - 0.005, r), (HALF_PI, 0.0, 0.0))]
    head = Link("head", tuple(head_prims), 0.22, rgba(metal, rng))
    parts = [
        # off the handle's axis so the near finger clears the handle
        _part("head", "head", (xh, 0.33 * hy, grasp_z(2 * r)), 0.0, hx, ("hammerhead", "metal", "tip", "tooltip")),
        _part("handle", "handle", (le + lh / 2, 0.0, grasp_z(2 * r)), HALF_PI, 2 * r,
              ("wooden handle", "middle", "center")),
        _part("end", "end", (le / 2, 0.0, grasp_z(2 * rg)), HALF_PI, 2 * rg, ("grip", "bottom")),
    ]
    return wood, [end, handle, head], parts


def t_tool(rng: np.random.Generator) -> tuple[str, list[Link], list[PartSpec]]:
    h, ls, ws = rng.uniform(0.02, 0.028), rng.uniform(0.12, 0.16), rng.uniform(0.018, 0.024)
    wc, s, arm = rng.uniform(0.02, 0.026), rng.uniform(0.042, 0.05), rng.uniform(0.035, 0.05)
    bar_c, stem_c = _pick(rng, ("red", "blue", "green", "orange")), _pick(rng, ("grey", "black", "yellow"))
    cb = rgba(bar_c, rng)
    xc = wc / 2
    stem = Link("bottom_handle", (box((ls, ws, h), (-ls / 2 + 0.002, 0.0, h / 2)),), 0.08, rgba(stem_c, rng))
    top = Link("top_handle", (box((wc, 2 * s, h), (xc, 0.0, h / 2)),), 0.05, cb)
    left = Link("left_t", (box((wc, arm, h), (xc, s + arm / 2, h / 2)),), 0.03, cb)
    right = Link("right_t", (box((wc, arm, h), (xc, -s - arm / 2, h / 2)),), 0.03, cb)
    z = grasp_z(h)
    parts = [
        _part("top handle", "top_handle", (xc, s * 0.62, z), 0.0, wc, ("top", "crossbar")),
        _part("left T", "left_t", (xc, s + arm / 2, z), 0.0, wc, ("left side", "left end")),
        _part("right T", "right_t", (xc, -s - arm / 2, z), 0.0, wc, ("right side", "right end")),
        _part("bottom handle", "bottom_handle", (-ls / 2, 0.0, z), HALF_PI, ws, ("stem", "bottom", "shaft")),
    ]
    return bar_c, [stem, top, left, right], parts


# -- deformable-like --------------------------------------------------------------------


def shoe(rng: np.random.Generator) -> tuple[str, list[Link], list[PartSpec]]:
    length, w, hs = rng.uniform(0.22, 0.27), rng.uniform(0.075, 0.09), 0.02
    hx, hh = rng.uniform(0.035, 0.045), rng.uniform(0.05, 0.065)
    tx, th = rng.uniform(0.05, 0.062), rng.uniform(0.035, 0.045)
    lw, lh = rng.uniform(0.04, 0.05), rng.uniform(0.035, 0.045)
    upper, sole_c = _pick(rng, ("blue", "red", "black", "white", "grey", "brown")), _pick(rng, ("white", "black", "brown"))
    cu = rgba(upper, rng)
    x0, x1 = -length / 2, length / 2
    lace_x0, lace_x1 = x0 + hx + 0.04, x1 - tx - 0.04  # room for the heel's and toe's inner fingers
    sole = Link("sole", (box((length, w, hs), (0.0, 0.0, hs / 2)),), 0.12, rgba(sole_c, rng))
    heel = Link("heel", (box((hx, w * 0.85, hh), (x0 + hx / 2, 0.0, hs + hh / 2)),), 0.05, cu)
    toe = Link("toe", (box((tx, w * 0.9, th), (x1 - tx / 2, 0.0, hs + th / 2)),), 0.04, cu)
    laces = Link("laces", (
        box((lace_x1 - lace_x0, lw, lh), ((lace_x0 + lace_x1) / 2, 0.0, hs + lh / 2)),
        *[box((0.004, lw + 0.002, 0.004), (lace_x0 + (i + 0.5) * (lace_x1 - lace_x0) / 4, 0.0, hs + lh - 0.0015),
              0.0, rgba("white")) for i in range(4)],
    ), 0.03, cu)
    parts = [
        _part("heel", "heel", (x0 + hx / 2, 0.0, grasp_z(hs + hh, hs)), 0.0, hx, ("back",)),
        _part("toe", "toe", (x1 - tx / 2, 0.0, grasp_z(hs + th, hs)), 0.0, tx, ("front", "tip")),
        _part("lace-up area", "laces", ((lace_x0 + lace_x1) / 2, 0.0, grasp_z(hs + lh, hs)), HALF_PI, lw + 0.002,
              ("laces", "shoelaces", "tongue")),
    ]
    return upper, [sole, heel, toe, laces], parts


def stuffed_animal(rng: np.random.Generator) -> tuple[str, list[Link], list[PartSpec]]:
    lb, wb, hb = rng.uniform(0.09, 0.12), rng.uniform(0.055, 0.064), rng.uniform(0.04, 0.046)
    rh, rt = rng.uniform(0.027, 0.031), rng.uniform(0.009, 0.011)
    color = _pick(rng, ("grey", "brown", "pink", "blue"))
    c = rgba(color, rng)
    xh, zh = lb / 2 + 0.4 * rh, hb + 0.7 * rh  # head overhangs the belly so the rear finger clears it
    belly = Link("belly", (box((lb, wb, hb), (0.0, 0.0, hb / 2)),), 0.08, c)
    head = Link("head", (Prim("sphere", (rh,), (xh, 0.0, zh)),), 0.04, c)
    ear_z0, ear_z1 = zh - 0.015, zh + rh
    ear_y = rh + 0.004
    ears = Link("ears", tuple(box((0.028, 0.01, ear_z1 - ear_z0), (xh, sy * ear_y, (ear_z0 + ear_z1) / 2))
                              for sy in (1, -1)), 0.01, rgba("pink") if color != "pink" else rgba("white"))
    t_len = 0.095
    trunk = Link("trunk", tuple(cyl_lying(rt, t_len, xh + t_len / 2, 0.0)) + (
        cyl_up(0.007, zh - rh * 0.5, xh + 0.012, 0.0, rt),), 0.015, c)
    tail = Link("tail", tuple(cyl_lying(0.01, 0.04, -lb / 2 - 0.018, 0.0)), 0.005, c)
    legs = Link("legs", tuple(box((0.024, 0.022, 0.024), (sx * 0.42 * lb, sy * (wb / 2 + 0.01), 0.012))
                              for sx in (1, -1) for sy in (1, -1)), 0.02, c)
    parts = [
        _part("head", "head", (xh, 0.0, grasp_z(zh + rh)), 0.0, 2 * rh),
        _part("ear", "ears", (xh, ear_y, grasp_z(ear_z1)), 0.0, 0.028, ("ears", "left ear")),
        _part("trunk", "trunk", (xh + t_len - 0.02, 0.0, grasp_z(2 * rt)), HALF_PI, 2 * rt,
              ("nose", "elephant trunk", "snout")),
        _part("tail", "tail", (-lb / 2 - 0.018, 0.0, grasp_z(0.02)), HALF_PI, 0.02),
        _part("belly", "belly", (-0.1 * lb, 0.0, grasp_z(hb)), HALF_PI, wb, ("tummy", "body", "stomach")),
    ]
    return color, [belly, head, ears, trunk, tail, legs], parts


# -- articulated-like -------------------------------------------------------------------


def _two_handled(rng: np.random.Generator, *, clamp: bool) -> tuple[str, list[Link], list[PartSpec]]:
    h = rng.uniform(0.018, 0.022)
    # the pivot is the widest thing within the finger pads' 2 cm footprint, so a grasp
    # there touches the joint link, not the handle roots or the jaw
    rj = rng.uniform(0.017, 0.02)
    lh, s_end = rng.uniform(0.1, 0.12), rng.uniform(0.04, 0.05)
    wh = rng.uniform(0.014, 0.018) if not clamp else rng.uniform(0.018, 0.022)
    lj = rng.uniform(0.04, 0.05) if not clamp else rng.uniform(0.05, 0.065)
    grip = _pick(rng, ("red", "blue", "yellow", "orange") if not clamp else ("orange", "red", "black", "green"))
    metal = rgba(_pick(rng, ("grey", "silver")), rng)
    cg = rgba(grip, rng)
    names = ("left handle", "right handle") if not clamp else ("top handle", "bottom handle")
    links, parts = [], []
    for side, pname in zip((1, -1), names):
        p0, p1 = (-(rj - 0.004), side * 0.006), (-lh, side * s_end)
        bar, length, yaw = _bar(p0, p1, wh, h)
        links.append(Link(pname.replace(" ", "_"), (bar,), 0.04, cg))
        g = np.add(p0, 0.85 * np.subtract(p1, p0))
        parts.append(_part(pname, pname.replace(" ", "_"), (g[0], g[1], grasp_z(h)), yaw + HALF_PI, wh))
    joint = Link("joint", (cyl_up(rj, h + 0.003, 0.0, 0.0, 0.0),), 0.03, metal)
    if clamp:  # two jaws with black pads at the tips
        jaw_prims = []
        for side in (1, -1):
            jaw_prims.append(_bar((rj - 0.004, side * 0.008), (rj + lj, side * 0.005), 0.008, h)[0])
            jaw_prims.append(box((0.012, 0.006, h + 0.002), (rj + lj, side * 0.004, h / 2 + 0.001), 0.0, rgba("black")))
        jaw_w = 0.024
    else:
        x0 = rj - 0.004
        jaw_prims = [box((lj * 0.6, 0.02, h), (x0 + lj * 0.3, 0.0, h / 2)),
                     box((lj * 0.45, 0.013, h), (x0 + lj * 0.78, 0.0, h / 2))]
        jaw_w = 0.02
    links += [joint, Link("jaw", tuple(jaw_prims), 0.05, metal)]
    parts += [
        _part("joint", "joint", (0.0, 0.0, grasp_z(h + 0.003)), HALF_PI, 2 * rj, ("pivot", "hinge", "center")),
        _part("jaw", "jaw", (rj + lj * 0.75 if clamp else rj + 0.006 + lj * 0.3, 0.0, grasp_z(h)), HALF_PI, jaw_w,
              ("jaws", "tip", "mouth")),
    ]
    return grip, links, parts


def pliers(rng):
    return _two_handled(rng, clamp=False)


def clamp(rng):
    return _two_handled(rng, clamp=True)


def scissors_links(rng: np.random.Generator, color: RGBA, h: float | None = None) -> tuple[list[Link], list[PartSpec]]:
    """Closed scissors: blade along +x from the joint, finger holes at -x (left = +y)."""
    h = rng.uniform(0.016, 0.02) if h is None else h
    t = 0.006
    r_small, r_big = rng.uniform(0.015, 0.018), rng.uniform(0.021, 0.026)
    big_left = bool(rng.integers(2))
    lb, d = rng.uniform(0.08, 0.11), rng.uniform(0.045, 0.055)
    metal = rgba("silver", rng)
    links, parts = [], []
    for side, pname in ((1, "left hole"), (-1, "right hole")):
        r = r_big if (side == 1) == big_left else r_small
        o = r + 0.004
        cx = -d - r
        prims = ring(r, t, 0.0, h, n=12, cx=cx, cy=side * o)
        # shank from the ring's centre-line side to the joint, beside its twin
        prims.append(_bar((cx, side * 0.004), (0.0, side * 0.004), 0.008, h)[0])
        links.append(Link(pname.replace(" ", "_"), tuple(prims), 0.02, color))
        size_alias = "bigger hole" if r == r_big else "smaller hole"
        aliases = (size_alias, "larger hole") if r == r_big else (size_alias,)
        parts.append(_part(pname, pname.replace(" ", "_"), (cx, side * o, grasp_z(h)), 0.0, 2 * r, aliases))
    links.append(Link("joint", (cyl_up(0.009, h + 0.003, 0.0, 0.0, 0.0),), 0.01, metal))
    links.append(Link("blade", (box((lb * 0.6, 0.018, h * 0.9), (lb * 0.3, 0.0, h * 0.45)),
                                box((lb * 0.45, 0.01, h * 0.9), (lb * 0.78, 0.0, h * 0.45))), 0.03, metal))
    parts += [
        _part("joint", "joint", (0.0, 0.0, grasp_z(h + 0.003)), HALF_PI, 0.018, ("pivot", "screw", "center")),
        _part("blade", "blade", (lb * 0.35, 0.0, grasp_z(h * 0.9)), HALF_PI, 0.018, ("blades", "tip")),
    ]
    return links, parts


def scissors(rng):
    color = _pick(rng, ("red", "blue", "black", "orange", "green"))
    links, parts = scissors_links(rng, rgba(color, rng))
    return color, links, parts


def marker(rng: np.random.Generator) -> tuple[str, list[Link], list[PartSpec]]:
    r, lc, ll, le = rng.uniform(0.009, 0.012), rng.uniform(0.035, 0.045), rng.uniform(0.06, 0.08), rng.uniform(0.025, 0.035)
    color = _pick(rng, ("black", "blue", "red", "green", "purple"))
    c, rc = rgba(color, rng), r + 0.0015
    end = Link("end", tuple(cyl_lying(r, le, le / 2, 0.0)), 0.012, c)
    label_prims = cyl_lying(r, ll, le + ll / 2, 0.0, rgba_=rgba("white"))
    label_prims.append(Prim("cylinder", (r + 0.0004, ll * 0.5), (le + ll / 2, 0.0, r), (0.0, HALF_PI, 0.0), c,
                            collide=False))
    label = Link("label", tuple(label_prims), 0.03, rgba("white"))
    cap = Link("cap", tuple(cyl_lying(rc, lc, le + ll + lc / 2 - 0.003, 0.0)), 0.012, c)
    parts = [
        _part("cap", "cap", (le + ll + lc / 2, 0.0, grasp_z(2 * rc)), HALF_PI, 2 * rc, ("lid", "top")),
        _part("label", "label", (le + ll / 2, 0.0, grasp_z(2 * r)), HALF_PI, 2 * r, ("center", "middle", "barrel")),
        _part("end", "end", (le / 2, 0.0, grasp_z(2 * r)), HALF_PI, 2 * r, ("bottom", "back", "butt")),
    ]
    return color, [end, label, cap], parts


Builder = Callable[[np.random.Generator], tuple[str, list[Link], list[PartSpec]]]
CATEGORIES: dict[str, tuple[str, ...]] = {
    "rigid": ("hammer", "T-tool"),
    "deformable": ("shoe", "stuffed animal"),
    "articulated": ("pliers", "clamp", "scissors", "marker"),
}
BUILDERS: dict[str, Builder] = {
    "hammer": hammer, "T-tool": t_tool, "shoe": shoe, "stuffed animal": stuffed_animal,
    "pliers": pliers, "clamp": clamp, "scissors": scissors, "marker": marker,
}
ALIASES: dict[str, tuple[str, ...]] = {
    "T-tool": ("T-shaped tool", "tee tool"), "stuffed animal": ("plush toy", "stuffed elephant", "toy elephant"),
    "marker": ("marker with the cap", "expo marker"), "shoe": ("sneaker",), "clamp": ("spring clamp",),
}


def builder_for(name: str) -> Builder:
    try:
        return BUILDERS[name]
    except KeyError as e:
        raise KeyError(f"unknown semantic object {name!r}; known: {sorted(BUILDERS)}") from e


def make(name: str, instance: int) -> ObjectSpec:
    """Instance ``instance`` of ``name``: same sizes and colours every call and process."""
    builder = builder_for(name)
    if not 0 <= instance < NUM_INSTANCES:
        raise ValueError(f"{name}: instance {instance} out of range 0..{NUM_INSTANCES - 1}")
    rng = np.random.default_rng([zlib.crc32(name.encode()), instance])
    color, links, parts = builder(rng)
    category = next(k for k, v in CATEGORIES.items() if name in v)
    return assemble(name, f"{name}/{instance}", category, color, links, parts,
                    unseen=instance >= NUM_INSTANCES - NUM_UNSEEN, aliases=ALIASES.get(name, ()))
