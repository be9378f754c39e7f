"""Pure scene-layout pieces of the workcell: oriented-rectangle footprints, rejection sampling
of object placements on the table, and the flat "cloth" clutter of tiers 2-3.

No PyBullet here: placements are decided from specs and a seeded generator, then
:class:`robot.sim.scene.Workcell` loads the bodies.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

log = logging.getLogger(__name__)

FOOTPRINT_MARGIN_M = 0.007  # added to every half extent so neighbours never touch


def cloth_urdf(rng: np.random.Generator) -> tuple[str, np.ndarray, tuple[float, float, float, float]]:
    """A flat box standing in for strewn clothes (tier-2 clutter)."""
    he = np.array([rng.uniform(0.05, 0.09), rng.uniform(0.04, 0.07), 0.004])
    rgba = (*rng.uniform(0.2, 0.9, 3).round(3).tolist(), 1.0)
    box = f'<box size="{2 * he[0]:.4f} {2 * he[1]:.4f} {2 * he[2]:.4f}"/>'
    urdf = (f'<?xml version="1.0"?><robot name="cloth"><link name="base">'
            f'<inertial><mass value="0.05"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" '
            f'iyz="0" izz="1e-4"/></inertial>'
            f'<visual><geometry>{box}</geometry><material name="c"><color rgba="'
            f'{rgba[0]} {rgba[1]} {rgba[2]} 1"/></material></visual>'
            f'<collision><geometry>{box}</geometry></collision></link></robot>')
    return urdf, he, rgba


@dataclass(frozen=True)
class ClothSpec:
    """Minimal ObjectSpec look-alike for cloth clutter (no parts, not graspable by name)."""

    name: str
    urdf: str
    half_extents: np.ndarray
    color: str = "cloth"
    category: str = "clutter"
    instance: str = "cloth"
    parts: tuple = ()
    mass: float = 0.05
    is_container: bool = False
    unseen: bool = False


@dataclass(frozen=True)
class Footprint:
    """An object's table footprint: centre (2,), yaw, half extents (2,) in its own frame."""

    center: np.ndarray
    yaw: float
    half: np.ndarray

    def axes(self) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([[c, s], [-s, c]])

    def corners(self) -> np.ndarray:
        ax = self.axes()
        return np.array([self.center + sx * self.half[0] * ax[0] + sy * self.half[1] * ax[1]
                         for sx in (-1, 1) for sy in (-1, 1)])

    def overlaps(self, other: "Footprint") -> bool:
        """Separating-axis test of two oriented rectangles."""
        a, b = self.corners(), other.corners()
        for axis in np.concatenate([self.axes(), other.axes()]):
            pa, pb = a @ axis, b @ axis
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
        return True


def sample_layout(rng: np.random.Generator, specs: Sequence[tuple[object, str]], *,
                  region: tuple[tuple[float, float], tuple[float, float]], keepout_m: float, reach_m: float,
                  blocked: Sequence[Footprint] = (), required: Callable[[str], bool] = lambda role: False,
                  label: str = "", tries: int = 300) -> list[tuple[object, str, np.ndarray, float]] | None:
    """Rejection-sample ``(spec, role, xy, yaw)`` for each ``(spec, role)`` in order: footprints
    (the spec's half extents + a margin) inside ``region`` ((x0, x1), (y0, y1)), between
    ``keepout_m`` (+ the footprint radius) and ``reach_m`` of the robot base at the origin, not
    overlapping ``blocked`` or each other. An object with no room after ``tries`` is skipped,
    unless ``required(role)``, in which case the whole layout fails (None)."""
    (x0, x1), (y0, y1) = region
    placed = list(blocked)
    out = []
    for spec, role in specs:
        he = np.asarray(spec.half_extents, dtype=np.float64)[:2] + FOOTPRINT_MARGIN_M
        radius = float(np.hypot(*he))
        for _ in range(tries):
            xy = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
            fp = Footprint(xy, float(rng.uniform(-math.pi, math.pi)), he)
            corners = fp.corners()
            if not (np.all(corners[:, 0] >= x0) and np.all(corners[:, 0] <= x1)
                    and np.all(corners[:, 1] >= y0) and np.all(corners[:, 1] <= y1)):
                continue
            if not keepout_m + radius <= np.linalg.norm(xy) <= reach_m:
                continue
            if not any(fp.overlaps(o) for o in placed):
                break
        else:
            if required(role):
                return None
            log.debug("%s: no room for %s, skipped", label, spec.name)
            continue
        placed.append(fp)
        out.append((spec, role, xy, fp.yaw))
    return out
