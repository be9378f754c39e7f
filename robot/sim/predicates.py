"""Success predicates for the tabletop skills, explicit and testable.

Pure functions over measured quantities (numbers and arrays, world frame, metres) return a
:class:`Verdict` that says what was measured and why it passed or failed; the ``check_*``
functions read those quantities from a :class:`robot.sim.scene.Workcell` (privileged sim state).

Thresholds (after the paper's skills):

* pick: the object's lowest point is >= ``LIFT_MIN_M`` (3 cm) above where it rested, and the
  gripper holds it (it is in ``robot.grasped_bodies()``), checked after the lift;
* open: drawer joint q >= ``OPEN_MIN_M`` (0.10 m); close: q <= ``CLOSED_MAX_M`` (0.02 m);
* place: after release, the object's centre lies inside the target — the bowl's footprint
  (radius from its AABB) above its floor, or the open drawer's interior AABB.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LIFT_MIN_M = 0.03
OPEN_MIN_M = 0.10
CLOSED_MAX_M = 0.02
PLACE_MARGIN_M = 0.01


@dataclass(frozen=True)
class Verdict:
    """A predicate's outcome. value: the measured quantity (m); detail: human-readable why."""

    success: bool
    value: float
    detail: str


def lifted_and_held(rest_bottom_z: float, bottom_z: float, held: bool,
                    min_lift: float = LIFT_MIN_M) -> Verdict:
    """Pick success: lifted by >= min_lift and still in the gripper."""
    lift = float(bottom_z - rest_bottom_z)
    ok = lift >= min_lift and held
    return Verdict(ok, lift, f"lift {lift * 100:.1f} cm (need {min_lift * 100:.0f}), "
                             f"{'held' if held else 'not held'}")


def drawer_opened(q: float, threshold: float = OPEN_MIN_M) -> Verdict:
    return Verdict(q >= threshold, float(q), f"drawer q {q:.3f} m (open needs >= {threshold})")


def drawer_closed(q: float, threshold: float = CLOSED_MAX_M) -> Verdict:
    return Verdict(q <= threshold, float(q), f"drawer q {q:.3f} m (closed needs <= {threshold})")


def inside_aabb(point: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                margin: float = PLACE_MARGIN_M) -> Verdict:
    """Point inside [lo - margin, hi + margin] on every axis; value = worst axis violation."""
    p, lo, hi = (np.asarray(a, dtype=np.float64) for a in (point, lo, hi))
    viol = float(np.max(np.maximum(lo - margin - p, p - hi - margin)))
    return Verdict(viol <= 0.0, viol, f"point {np.round(p, 3).tolist()} vs box "
                                      f"{np.round(lo, 3).tolist()}..{np.round(hi, 3).tolist()}")


def inside_bowl(center: np.ndarray, bowl_center_xy: np.ndarray, bowl_radius: float,
                bowl_floor_z: float, bowl_top_z: float) -> Verdict:
    """Object centre within the bowl's footprint circle, above its floor and below rim + 5 cm
    (resting in it, not stacked on something beside it)."""
    c = np.asarray(center, dtype=np.float64)
    d = float(np.linalg.norm(c[:2] - np.asarray(bowl_center_xy, dtype=np.float64)[:2]))
    ok = d <= bowl_radius and bowl_floor_z <= c[2] <= bowl_top_z + 0.05
    return Verdict(ok, d, f"{d * 100:.1f} cm from bowl axis (radius {bowl_radius * 100:.1f}), "
                          f"z {c[2]:.3f} in [{bowl_floor_z:.3f}, {bowl_top_z + 0.05:.3f}]")


# -- readers over a Workcell (privileged sim state) ------------------------------------------

def check_pick(cell, key: str, rest_bottom_z: float) -> Verdict:
    lo, _ = cell.object_aabb(key)
    held = cell.objects[key].body in cell.robot.grasped_bodies()
    return lifted_and_held(rest_bottom_z, float(lo[2]), held)


def check_open(cell, drawer: str) -> Verdict:
    return drawer_opened(cell.drawer_joint(drawer))


def check_close(cell, drawer: str) -> Verdict:
    return drawer_closed(cell.drawer_joint(drawer))


def check_place(cell, key: str, place: str) -> Verdict:
    """``place`` = "bowl" (the scene's container) or "drawer:<name>"."""
    lo, hi = cell.object_aabb(key)
    center = (lo + hi) / 2
    if place.startswith("drawer:"):
        dlo, dhi = cell.drawer_interior_world(place.split(":", 1)[1])
        return inside_aabb(center, dlo, dhi)
    bowl = cell.container_key()
    blo, bhi = cell.object_aabb(bowl)
    radius = float(min(bhi[0] - blo[0], bhi[1] - blo[1]) / 2)
    return inside_bowl(center, (blo + bhi)[:2] / 2, radius, float(blo[2]), float(bhi[2]))
