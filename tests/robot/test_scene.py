"""The seeded workcell: determinism, layout invariants, tiers, cameras, privileged queries."""

from __future__ import annotations

import hashlib
import json
import math

import numpy as np
import pytest

from kite_data.geometry import in_frame, project_world
from robot.sim.scene import (CAMERA_NAMES, GROUNDING_CAMERA, REACH_M, TABLE_TOP_Z, SceneConfig,
                             Workcell)

RES = (160, 120)


def _digest(cell: Workcell) -> tuple[str, str]:
    h = hashlib.sha256()
    for cam in cell.cameras.values():
        frame = cam.capture()
        obj, link = cam.capture_segmentation()
        for a in (frame.rgb, frame.depth_m, obj, link):
            h.update(np.ascontiguousarray(a).tobytes())
    return cell.state_digest(), h.hexdigest()


def test_same_seed_is_bit_identical_and_seeds_differ():
    cfg = SceneConfig(seed=11, task="pick_place", tier=2, resolution=RES)
    with Workcell(cfg) as a:
        da, desc_a = _digest(a), a.scene_description()
    with Workcell(cfg) as b:
        db, desc_b = _digest(b), b.scene_description()
    assert da == db
    assert desc_a == desc_b
    with Workcell(SceneConfig(seed=12, task="pick_place", tier=2, resolution=RES)) as c:
        dc = _digest(c)
    assert dc[0] != da[0] and dc[1] != da[1]


@pytest.mark.parametrize("task,tier,seed", [("pick", 1, 3), ("place", 2, 4), ("close", 3, 5)])
def test_layout_invariants(task, tier, seed):
    with Workcell(SceneConfig(seed=seed, task=task, tier=tier, resolution=RES, use_egl=False)) as cell:
        objs = cell.objects
        household = [o for o in objs.values() if o.role in ("target", "distractor")]
        if tier == 1:
            assert 2 <= len(household) <= 4
        else:
            assert 6 <= len(objs) <= 11
            assert any(o.role == "clutter" for o in objs.values())
        # Every object rests on the table, inside reach, and no two objects touch.
        boxes = {}
        for k in objs:
            lo, hi = cell.object_aabb(k)
            assert abs(lo[2] - TABLE_TOP_Z) < 0.01, (k, lo)
            c = (lo + hi) / 2
            assert np.linalg.norm(c[:2]) <= REACH_M + 0.08, (k, c)
            boxes[k] = (lo, hi)
        keys = list(boxes)
        for i, a in enumerate(keys):
            for b in keys[i + 1:]:
                touching = cell.world.p.getClosestPoints(objs[a].body, objs[b].body, 0.0)
                assert not touching, (a, b)
        # The grounding camera sees every handle and every object centre.
        calib = cell.cameras[GROUNDING_CAMERA].calibration()
        pts = [cell.handle_world_position(d) for d in cell.cabinet.drawers]
        pts += [np.mean(boxes[k], axis=0) for k in keys]
        uv, z = project_world(np.array(pts), calib)
        assert np.all(in_frame(uv, calib.intrinsics)) and np.all(z > 0)
        desc = json.loads(json.dumps(cell.scene_description()))
        assert desc["cameras"] == list(CAMERA_NAMES) and desc["grounding_camera"] == "front"
        assert {o["key"] for o in desc["objects"]} == set(objs)
        if task == "close":
            assert cell.drawer_joint(cell.target.drawer) > 0.1
        if cell.target.place == "bowl":
            assert cell.container_key() in objs


def test_drawer_queries_follow_the_joint():
    with Workcell(SceneConfig(seed=2, task="open", resolution=RES, use_egl=False)) as cell:
        d = cell.target.drawer
        h0 = cell.handle_world_position(d)
        lo0, hi0 = cell.drawer_interior_world(d)
        cell.set_drawer(d, 0.12)
        assert cell.drawer_joint(d) == pytest.approx(0.12)
        dirn = cell.opening_direction()
        assert dirn[1] < -0.99  # drawers open toward -y, into the workspace
        np.testing.assert_allclose(cell.handle_world_position(d) - h0, 0.12 * dirn, atol=1e-9)
        lo1, _ = cell.drawer_interior_world(d)
        np.testing.assert_allclose(lo1 - lo0, 0.12 * dirn, atol=1e-6)
        # The handle query agrees with the handle link's geometry: the bar centre lies inside
        # the handle link's AABB.
        lo, hi = cell.world.aabb(cell.cabinet_id, cell.handle_link_index(d))
        h = cell.handle_world_position(d)
        assert np.all(lo - 1e-3 <= h) and np.all(h <= hi + 1e-3)
        assert hi0[2] > lo0[2]


def test_semantic_scene_uses_seen_or_unseen_instances():
    for unseen in (False, True):
        with Workcell(SceneConfig(seed=6, task="semantic_grasp", resolution=RES, unseen=unseen,
                                  use_egl=False)) as cell:
            t = cell.objects[cell.target.object]
            assert t.role == "target" and bool(t.spec.unseen) == unseen
            assert cell.target.part in {p.name for p in t.spec.parts}
            p = cell.part_world_position(t.key, cell.target.part)
            lo, hi = cell.object_aabb(t.key)
            assert np.all(lo - 0.01 <= p) and np.all(p <= hi + 0.01)
            assert sum(o.role == "target" for o in cell.objects.values()) == 1


def test_bad_config_is_rejected():
    with pytest.raises(ValueError, match="task"):
        SceneConfig(seed=0, task="juggle")
    with pytest.raises(ValueError, match="tier"):
        SceneConfig(seed=0, tier=4)
    assert math.isfinite(SceneConfig(seed=0).fov_deg)
