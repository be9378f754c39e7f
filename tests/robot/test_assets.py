"""Procedural assets in real PyBullet (DIRECT, plain client): every household object and
semantic instance loads, rests still, exposes its part links to segmentation, and its
grasp annotations are geometrically sound; the cabinet's drawers slide under 20 N and
its handles are within the Panda's reach at the recommended placement."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet as p
import pybullet_data
import pytest
from pybullet_utils.bullet_client import BulletClient

from robot.sim.cabinet import RECOMMENDED_POSITION, drawer_joint_indices, make_cabinet, release_drawers
from robot.sim.objects import (
    ObjectSpec,
    household_names,
    link_index_map,
    make_household,
    make_semantic,
    num_instances,
    part_names,
    semantic_names,
)
from robot.sim.semantic_objects import NUM_UNSEEN

SEMANTIC = [n for names in semantic_names().values() for n in names]
ALL_SPECS = [("household", n, i) for i, n in enumerate(household_names())] + [
    ("semantic", n, i) for n in SEMANTIC for i in range(num_instances(n))]

# Panda finger/palm envelope relative to panda_grasptarget (notes/sim_pybullet.md):
TIP_BELOW_EE = 0.0112
FINGER = (0.01, 0.02, 0.056)  # along the closing axis, across, height (from the tip up)
PALM_ABOVE_EE, PALM = 0.035, (0.212, 0.06, 0.10)


def _spec(kind: str, name: str, i: int) -> ObjectSpec:
    return make_household(name, np.random.default_rng(i)) if kind == "household" else make_semantic(name, i)


@pytest.fixture(scope="module")
def world():
    c = BulletClient(p.DIRECT)
    c.setGravity(0, 0, -9.81)
    c.setPhysicsEngineParameter(fixedTimeStep=1 / 240, numSolverIterations=50, deterministicOverlappingPairs=1)
    plane = c.createMultiBody(0, c.createCollisionShape(p.GEOM_PLANE))
    c.changeDynamics(plane, -1, lateralFriction=1.0)
    yield c
    c.disconnect()


def _load(c: BulletClient, spec_urdf: str, path: Path, pos=(0, 0, 0), fixed=False) -> int:
    path.write_text(spec_urdf)
    return c.loadURDF(str(path), list(pos), useFixedBase=fixed)


def _probe(c: BulletClient, size, pos, yaw: float) -> int:
    shape = c.createCollisionShape(p.GEOM_BOX, halfExtents=[s / 2 for s in size])
    return c.createMultiBody(0, shape, basePosition=list(pos), baseOrientation=c.getQuaternionFromEuler([0, 0, yaw]))


def _penetrations(c: BulletClient, body: int, probe: int) -> list[tuple[int, float]]:
    return [(pt[3], pt[8]) for pt in c.getClosestPoints(body, probe, distance=0.0) if pt[8] < -5e-4]


@pytest.mark.parametrize("kind,name,i", ALL_SPECS, ids=[f"{k}-{n}-{i}" for k, n, i in ALL_SPECS])
def test_object_loads_rests_and_parts_are_sound(world, tmp_path, kind, name, i):
    c = world
    spec = _spec(kind, name, i)
    body = _load(c, spec.urdf, tmp_path / "obj.urdf")
    c.performCollisionDetection()  # child-link AABBs reach the broadphase only now (rays miss before)
    try:
        links = link_index_map(c, body)
        assert set(links) == {"base", *spec.links}
        assert {pt.link_name for pt in spec.parts} <= set(spec.links)
        assert [pt.name for pt in spec.parts] == list(part_names(name, semantic=kind == "semantic"))
        # base COM frame == base frame (no pitfall-2 offset)
        assert np.allclose(c.getDynamicsInfo(body, -1)[3], 0.0, atol=1e-9)
        lo = np.min([c.getAABB(body, j)[0] for j in links.values() if j >= 0], axis=0)
        hi = np.max([c.getAABB(body, j)[1] for j in links.values() if j >= 0], axis=0)
        assert lo[2] == pytest.approx(0.0, abs=0.006) and hi[2] == pytest.approx(2 * spec.half_extents[2], abs=0.006)
        assert np.all(np.abs([lo[0], hi[0]]) <= spec.half_extents[0] + 0.006)
        assert np.all(np.abs([lo[1], hi[1]]) <= spec.half_extents[1] + 0.006)
        if kind == "semantic":
            assert 0.05 <= spec.mass <= 0.4

        for part in spec.parts:
            assert 0 < part.width <= 0.07, part
            g, yaw = np.asarray(part.grasp_point), part.grasp_yaw
            axis = np.array([np.cos(yaw), np.sin(yaw), 0.0])
            assert g[2] - TIP_BELOW_EE >= 0.005, f"{part.name}: fingertips hit the table"
            # both fingers fully open and the palm touch nothing
            for side in (1, -1):
                centre = g + side * 0.045 * axis + [0, 0, -TIP_BELOW_EE + FINGER[2] / 2]
                probe = _probe(c, FINGER, centre, yaw)
                hits = _penetrations(c, body, probe)
                c.removeBody(probe)
                assert not hits, f"{spec.instance} {part.name}: finger {side} collides with links {hits}"
            probe = _probe(c, PALM, g + [0, 0, PALM_ABOVE_EE + PALM[2] / 2], yaw)
            hits = _penetrations(c, body, probe)
            c.removeBody(probe)
            assert not hits, f"{spec.instance} {part.name}: palm collides with links {hits}"
            # rays along the closing axis from just outside the fingers, at heights the finger
            # pads span, hit this part's link first, and the part is `width` across there
            # (several rays: bullet's ray-sphere test misses now and then)
            dzs = np.linspace(-TIP_BELOW_EE + 0.002, 0.006, 8)
            extent = []
            for side in (1, -1):
                starts = [g + side * 0.055 * axis + [0, 0, dz] for dz in dzs]
                hits = [r for r in c.rayTestBatch(starts, [s - side * 0.055 * axis for s in starts]) if r[0] == body]
                assert hits and {r[1] for r in hits} == {links[part.link_name]}, f"{spec.instance} {part.name}: {hits}"
                extent.append(max(side * np.dot(r[3], axis) for r in hits))
            measured = float(extent[0] + extent[1])
            assert measured == pytest.approx(part.width, abs=0.006), f"{spec.instance} {part.name}"

        # segmentation sees every geometry link from above
        view = c.computeViewMatrix([0, 0, 0.55], [0, 0, 0], [1, 0, 0])
        proj = c.computeProjectionMatrixFOV(60, 1.0, 0.05, 2.0)
        seg = np.asarray(c.getCameraImage(160, 160, view, proj, renderer=p.ER_TINY_RENDERER,
                                          flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX)[4]).reshape(-1)
        mine = seg[(seg >= 0) & ((seg & 0xFFFFFF) == body)]
        seen = set(((mine >> 24) - 1).tolist())
        assert {links[pt.link_name] for pt in spec.parts} <= seen

        # rests where placed: 1 s of simulation moves it < 1 cm and tilts it < 3 degrees
        pos0 = np.asarray(c.getBasePositionAndOrientation(body)[0])
        for _ in range(240):
            c.stepSimulation()
        pos, quat = c.getBasePositionAndOrientation(body)
        assert np.linalg.norm(np.subtract(pos, pos0)) < 0.01
        tilt = np.degrees(2 * np.arccos(min(1.0, abs(quat[3]))))
        assert tilt < 3.0, f"{spec.instance} tipped by {tilt:.1f} deg"
    finally:
        c.removeBody(body)


def test_catalogue_covers_the_paper():
    names = household_names()
    assert len(names) >= 15
    for n in ("lemon", "lime", "screwdriver", "lego brick", "bowl", "marker", "eggplant", "carrot", "corn",
              "scissors", "ketchup bottle", "coffee pod"):
        assert n in names
    cats = semantic_names()
    assert set(cats) == {"rigid", "deformable", "articulated"}
    assert {"hammer", "T-tool"} <= set(cats["rigid"]) and {"shoe", "stuffed animal"} <= set(cats["deformable"])
    assert {"pliers", "clamp", "scissors", "marker"} <= set(cats["articulated"])
    assert {"handle", "head"} <= set(part_names("hammer"))
    assert {"left handle", "right handle", "joint"} <= set(part_names("pliers"))
    assert {"left hole", "right hole", "joint"} <= set(part_names("scissors"))
    assert {"cap", "label", "end"} <= set(part_names("marker"))
    assert part_names("scissors", semantic=False) == ("body",)
    with pytest.raises(KeyError, match="unknown household object"):
        make_household("teapot", np.random.default_rng(0))
    with pytest.raises(KeyError, match="unknown semantic object"):
        make_semantic("teapot", 0)


def test_semantic_instances_are_deterministic_distinct_and_split():
    for name in SEMANTIC:
        n = num_instances(name)
        assert n >= 4
        specs = [make_semantic(name, i) for i in range(n)]
        assert [s.urdf for s in specs] == [make_semantic(name, i).urdf for i in range(n)]
        assert len({s.urdf for s in specs}) == n
        assert len({s.half_extents for s in specs}) == n
        assert [s.unseen for s in specs] == [False] * (n - NUM_UNSEEN) + [True] * NUM_UNSEEN
        assert all(s.instance == f"{name}/{i}" for i, s in enumerate(specs))
        with pytest.raises(ValueError, match="out of range"):
            make_semantic(name, n)


@pytest.mark.parametrize("name,plus,minus", [("pliers", "left handle", "right handle"),
                                             ("clamp", "top handle", "bottom handle"),
                                             ("scissors", "left hole", "right hole"),
                                             ("T-tool", "left T", "right T")])
def test_sided_parts_are_on_their_side(name, plus, minus):
    for i in range(num_instances(name)):
        spec = make_semantic(name, i)
        assert spec.part(plus).grasp_point[1] > 0.01 > -0.01 > spec.part(minus).grasp_point[1]
        assert spec.part(plus).link_name != spec.part(minus).link_name


def test_household_objects_vary_with_the_rng():
    for name in household_names():
        a, b = make_household(name, np.random.default_rng(1)), make_household(name, np.random.default_rng(2))
        assert a.urdf != b.urdf, name
        assert make_household(name, np.random.default_rng(1)).urdf == a.urdf
    bowl = make_household("bowl", np.random.default_rng(0))
    assert bowl.is_container and bowl.interior is not None and bowl.part("rim").link_name == "rim"


def _drawer_q(c, cab, joints):
    return {d: c.getJointState(cab, j)[0] for d, j in joints.items()}


def _push(c, cab, link, spec, drawer, sign, steps):
    for _ in range(steps):
        q = c.getJointState(cab, drawer_joint_indices(c, cab, spec)[drawer])[0]
        at = spec.handle_position(drawer, q)
        c.applyExternalForce(cab, link, list(sign * 20.0 * np.asarray(spec.opening_axis)), list(at), p.WORLD_FRAME)
        c.stepSimulation()


def test_cabinet_drawers_slide_under_20_newtons(tmp_path):
    c = BulletClient(p.DIRECT)
    try:
        c.setGravity(0, 0, -9.81)
        c.setPhysicsEngineParameter(fixedTimeStep=1 / 240, numSolverIterations=50, deterministicOverlappingPairs=1)
        spec = make_cabinet(np.random.default_rng(3))
        cab = _load(c, spec.urdf, tmp_path / "cab.urdf", fixed=True)
        release_drawers(c, cab, spec)
        joints, links = drawer_joint_indices(c, cab, spec), link_index_map(c, cab)
        assert set(links) == {"carcass", *spec.drawer_link_names.values(), *spec.handle_link_names.values()}
        # a block in the top drawer rides along
        lo, hi = spec.interior["top"]
        blk = c.createMultiBody(0.1, c.createCollisionShape(p.GEOM_BOX, halfExtents=[0.015] * 3),
                                basePosition=[(lo[0] + hi[0]) / 2, 0.0, lo[2] + 0.0155])
        for _ in range(120):
            c.stepSimulation()
        assert all(abs(q) < 1e-3 for q in _drawer_q(c, cab, joints).values())
        blk_x0 = c.getBasePositionAndOrientation(blk)[0][0]
        for drawer in spec.drawers:
            handle = links[spec.handle_link_names[drawer]]
            _push(c, cab, handle, spec, drawer, +1, 360)
            q = _drawer_q(c, cab, joints)
            assert q[drawer] >= 0.15, (drawer, q)
            assert all(abs(v) < 2e-3 for d, v in q.items() if d != drawer), q
            if drawer == "top":
                dx = c.getBasePositionAndOrientation(blk)[0][0] - blk_x0
                assert dx == pytest.approx(-q["top"], abs=0.03)
            _push(c, cab, handle, spec, drawer, -1, 360)
            q = _drawer_q(c, cab, joints)
            assert all(abs(v) < 5e-3 for v in q.values()), (drawer, q)
        zs = [spec.handle_center[d][2] for d in spec.drawers]
        assert zs == sorted(zs, reverse=True) and zs[-1] >= 0.1
    finally:
        c.disconnect()


def test_cabinet_handles_reachable_by_panda_at_recommended_placement():
    c = BulletClient(p.DIRECT)
    try:
        c.setAdditionalSearchPath(pybullet_data.getDataPath())
        robot = c.loadURDF("franka_panda/panda.urdf", [0, 0, 0.625], useFixedBase=True)
        ee, arm = 11, list(range(7))
        ready = [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8]
        spec = make_cabinet()
        base = np.asarray(RECOMMENDED_POSITION)
        # horizontal approach along +x (towards the cabinet), fingers closing vertically
        q_h = c.getQuaternionFromEuler([0.0, np.pi / 2, 0.0])
        for drawer in spec.drawers:
            for q_open in (0.0, 0.15):
                target = base + spec.handle_position(drawer, q_open)
                best = np.inf
                for orn in (q_h, c.multiplyTransforms([0, 0, 0], q_h, [0, 0, 0],
                                                      c.getQuaternionFromEuler([0, 0, np.pi / 2]))[1]):
                    for j, v in zip(arm, ready):
                        c.resetJointState(robot, j, v)
                    for _ in range(20):  # refine from the current solution
                        sol = c.calculateInverseKinematics(robot, ee, list(target), orn, maxNumIterations=100)
                        for j in arm:
                            c.resetJointState(robot, j, sol[j])
                    pos = np.asarray(c.getLinkState(robot, ee, computeForwardKinematics=True)[4])
                    best = min(best, float(np.linalg.norm(pos - target)))
                assert best < 0.01, (drawer, q_open, best)
    finally:
        c.disconnect()
