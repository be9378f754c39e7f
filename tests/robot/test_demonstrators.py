"""Scripted demonstrators on seeded workcells: every task succeeds on fixed seeds, a sabotaged
waypoint makes its predicate fail, left/right parts are view-relative, predicates are explicit."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from kite_data.geometry import project_world
from robot.sim import predicates as pr
from robot.sim.demonstrators import ScriptedDemonstrator, mirrored_part
from robot.sim.scene import SceneConfig, Workcell

RES = (64, 48)  # no images are needed here; only the grounding camera's calibration


def _run(cell: Workcell, offset=None) -> list[pr.Verdict]:
    demo = ScriptedDemonstrator(cell, waypoint_offset=offset)
    verdicts, reached = [], []
    for step in range(len(demo.skills)):
        planned = demo.plan(step)
        v = demo.execute(cell.robot, planned, lambda: reached.append(step))
        verdicts.append(v)
        if not v.success:
            break
    return verdicts


def _cfg(task: str, seed: int, tier: int = 1) -> SceneConfig:
    return SceneConfig(seed=seed, task=task, tier=tier, resolution=RES, use_egl=False)


@pytest.mark.slow
@pytest.mark.parametrize("task,seed,tier", [("pick", 0, 1), ("place", 1, 1), ("open", 2, 1),
                                            ("close", 3, 2), ("pick_place", 4, 2),
                                            ("semantic_grasp", 6, 1)])
def test_task_demo_succeeds(task, seed, tier):
    with Workcell(_cfg(task, seed, tier)) as cell:
        verdicts = _run(cell)
        assert len(verdicts) == len(ScriptedDemonstrator(cell).skills)
        assert all(v.success for v in verdicts), [v.detail for v in verdicts]
        if task in ("pick", "semantic_grasp"):
            assert cell.objects[cell.target.object].body in cell.robot.grasped_bodies()


@pytest.mark.parametrize("task,offset", [("pick", (0.10, 0.0, 0.0)), ("open", (0.0, 0.0, 0.10))])
def test_sabotaged_waypoint_fails(task, offset):
    with Workcell(_cfg(task, 0)) as cell:
        verdicts = _run(cell, offset=offset)
        assert not verdicts[-1].success, verdicts[-1].detail


def test_place_sabotage_misses_the_target():
    """Place 10 cm beside the target: the pick succeeds, the place predicate fails."""
    with Workcell(_cfg("place", 1)) as cell:
        demo = ScriptedDemonstrator(cell)
        assert demo.execute(cell.robot, demo.plan(0), lambda: None).success
        planned = demo.plan(1)
        bad = dataclasses.replace(planned, waypoint=type(planned.waypoint)(
            planned.waypoint.position + np.array([0.0, -0.15, 0.0]), planned.waypoint.quat_xyzw))
        assert not demo.execute(cell.robot, bad, lambda: None).success


def test_left_right_parts_are_view_relative():
    with Workcell(_cfg("semantic_grasp", 4)) as cell:
        key = cell.target.object
        assert cell.objects[key].spec.name == "pliers"
        calib = cell.cameras[cell.grounding_camera].calibration()
        chosen = {}
        for side in ("left handle", "right handle"):
            cell.target = dataclasses.replace(cell.target, part=side)
            chosen[side] = ScriptedDemonstrator(cell).grasp_part().name
        assert chosen["left handle"] != chosen["right handle"]
        u = {side: project_world(cell.part_world_position(key, name)[None], calib)[0][0, 0]
             for side, name in chosen.items()}
        assert u["left handle"] < u["right handle"]
        # And the demo grasps it there.
        cell.target = dataclasses.replace(cell.target, part="left handle")
        assert _run(cell)[0].success
    assert mirrored_part("left T") == "right T" and mirrored_part("joint") is None


def test_predicates_pass_and_fail():
    assert pr.lifted_and_held(0.625, 0.676, True).success
    assert not pr.lifted_and_held(0.625, 0.676, False).success
    assert not pr.lifted_and_held(0.625, 0.64, True).success
    assert pr.drawer_opened(0.12).success and not pr.drawer_opened(0.05).success
    assert pr.drawer_closed(0.01).success and not pr.drawer_closed(0.05).success
    lo, hi = np.zeros(3), np.ones(3)
    assert pr.inside_aabb([0.5, 0.5, 0.5], lo, hi).success
    v = pr.inside_aabb([0.5, 1.2, 0.5], lo, hi)
    assert not v.success and v.value == pytest.approx(0.19)
    assert pr.inside_bowl([0.01, 0.0, 0.65], [0.0, 0.0], 0.06, 0.625, 0.67).success
    assert not pr.inside_bowl([0.09, 0.0, 0.65], [0.0, 0.0], 0.06, 0.625, 0.67).success
    assert not pr.inside_bowl([0.0, 0.0, 0.80], [0.0, 0.0], 0.06, 0.625, 0.67).success


@pytest.mark.parametrize("symmetry, period", [(2, math.pi), (4, math.pi / 2)])
def test_canonical_closing_picks_an_equivalent_heading_nearest_the_canonical_one(symmetry, period):
    from robot.sim.demonstrators import CANONICAL_CLOSING, canonical_closing

    rng = np.random.default_rng(0)
    for closing in rng.uniform(-10, 10, 200):
        c = canonical_closing(closing, symmetry)
        k = (c - closing) / period
        assert abs(k - round(k)) < 1e-9  # same grasp up to the symmetry
        assert abs(c - CANONICAL_CLOSING) <= period / 2 + 1e-9
        assert canonical_closing(c, symmetry) == pytest.approx(c)
    assert canonical_closing(1.234, 0) == CANONICAL_CLOSING  # round parts: yaw is free


def test_round_household_objects_declare_free_yaw():
    from robot.sim.objects import make_household

    rng = np.random.default_rng(1)
    assert make_household("orange", rng).parts[0].yaw_symmetry == 0
    assert make_household("soda can", rng).parts[0].yaw_symmetry == 0
    assert make_household("block", rng).parts[0].yaw_symmetry == 4
    assert make_household("screwdriver", rng).parts[0].yaw_symmetry == 2
