"""Do the semantic objects' part grasp annotations work on the simulated Panda?

For every semantic-grasp object instance and part, a top-down pick (``robot.skills.execute_pick``
on ``SimPanda``) at the annotated ``PartSpec`` grasp (point + closing yaw) is compared side
by side with a detector-centroid baseline that grasps the object's AABB centre across its
narrow axis (what the paper's RobotMoo baseline does with a mask centre). The object lies
on the floor plane in front of the robot at a random yaw. A trial succeeds when the object
is lifted >= 3 cm and a finger touches the named part's link.

Usage::

    python bench/bench_part_grasps.py                       # instances 0 (seen) and 5 (unseen)
    python bench/bench_part_grasps.py --names hammer,pliers --instances 0,1,2,3,4,5
    python bench/bench_part_grasps.py --household           # household objects, "body" grasp only
"""

from __future__ import annotations

import os

os.environ["OMP_NUM_THREADS"] = "1"

import argparse
import math
import time
from collections import defaultdict

import numpy as np

from kite_data.records import Pose
from robot.sim.objects import ObjectSpec, grasp_z, household_names, link_index_map, make_household, make_semantic
from robot.sim.objects import semantic_names
from robot.sim.panda import SimPanda
from robot.sim.world import SimConfig, SimWorld
from robot.skills import execute_pick, top_down_grasp_pose

FINGER_LINKS = (9, 10)


def _yaw_quat(yaw: float) -> np.ndarray:
    return np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])


def trial(spec: ObjectSpec, part_name: str, method: str, rng: np.random.Generator) -> tuple[bool, bool]:
    """(lifted, touched_part) for one pick."""
    with SimWorld(SimConfig(use_egl=False)) as world:
        robot = SimPanda(world, base_position=(0.0, 0.0, 0.0))
        yaw = float(rng.uniform(-math.pi, math.pi))
        pos = np.array([0.5, rng.uniform(-0.1, 0.1), 0.0])
        body = world.load_urdf_text(spec.urdf, pos, _yaw_quat(yaw), name=spec.instance)
        world.step(60)
        pose = world.base_pose(body)
        part = spec.part(part_name)
        if method == "annotated":
            point = pose.transform_points(np.asarray(part.grasp_point)[None])[0]
            closing = yaw + part.grasp_yaw
        else:  # centroid of the object's footprint, closing across its narrow axis
            hx, hy, hz = spec.half_extents
            point = pose.transform_points(np.array([[0.0, 0.0, grasp_z(2 * hz)]]))[0]
            closing = yaw + (0.0 if hx < hy else math.pi / 2)
        z0 = pose.position[2]
        execute_pick(robot, top_down_grasp_pose(point, closing + math.pi / 2))
        world.step(60)
        lifted = world.base_pose(body).position[2] - z0 >= 0.03
        link = link_index_map(world.p, body)[part.link_name]
        touched = any(c[3] in FINGER_LINKS and c[4] == link
                      for c in world.p.getContactPoints(bodyA=robot.body, bodyB=body))
        return bool(lifted), bool(touched)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--names", default="", help="comma-separated semantic object names (default: all)")
    ap.add_argument("--instances", default="0,5")
    ap.add_argument("--household", action="store_true", help="bench household objects instead")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    jobs: list[tuple[str, ObjectSpec]] = []
    if args.household:
        jobs = [("household", make_household(n, np.random.default_rng(k))) for k, n in enumerate(household_names())]
    else:
        names = [n for v in semantic_names().values() for n in v]
        if args.names:
            names = [n for n in names if n in args.names.split(",")]
        for n in names:
            for i in map(int, args.instances.split(",")):
                spec = make_semantic(n, i)
                jobs.append((spec.category, spec))
    stats: dict[tuple[str, str], list[int]] = defaultdict(lambda: [0, 0, 0])  # lifted, on part, n
    t0 = time.perf_counter()
    for cat, spec in jobs:
        for part in spec.parts:
            for method in ("annotated", "centroid"):
                lifted, touched = trial(spec, part.name, method, rng)
                s = stats[(cat, method)]
                s[0] += lifted
                s[1] += lifted and touched
                s[2] += 1
                print(f"{spec.instance:20s} {part.name:14s} {method:9s} lifted={int(lifted)} on_part={int(touched)}",
                      flush=True)
    print(f"\n{'category':12s} {'method':9s} {'lifted':>7s} {'on part':>8s} {'n':>4s}")
    for cat in sorted({c for c, _ in stats}):
        for method in ("annotated", "centroid"):
            lifted, ok, n = stats[(cat, method)]
            print(f"{cat:12s} {method:9s} {lifted / n:7.2f} {ok / n:8.2f} {n:4d}")
        a, b = stats[(cat, "annotated")][1], stats[(cat, "centroid")][1]
        print(f"{cat:12s} ratio annotated/centroid on-part success: {a / max(b, 1):.2f}")
    print(f"total {time.perf_counter() - t0:.1f} s wall")


if __name__ == "__main__":
    main()
