"""SimWorld / SimPanda / SimCamera on real PyBullet worlds (160x120 renders)."""

from __future__ import annotations

import hashlib
import math
import os

import numpy as np
import pytest

from kite_data.geometry import project_world, quat_angle
from kite_data.records import Pose, RobotState
from robot.protocols import Camera, Robot
from robot.sim.camera import SimCamera
from robot.sim.panda import HOME_Q, SimPanda
from robot.sim.world import EPOCH_NS, SimConfig, SimWorld
from robot.skills import horizontal_grasp_pose, top_down_grasp_pose
from tests.robot.conftest import TABLE_TOP_Z, add_table, box_urdf


# -- world -------------------------------------------------------------------------------------
def test_clock_and_tick_callbacks_fire_at_control_rate(tiny_world):
    ticks = []
    cb = lambda: ticks.append(tiny_world.now_ns())  # noqa: E731
    tiny_world.add_tick_callback(cb)
    assert tiny_world.now_ns() == EPOCH_NS
    tiny_world.step(240)
    assert tiny_world.now_ns() == EPOCH_NS + 1_000_000_000
    assert len(ticks) == 30
    np.testing.assert_allclose(np.diff(ticks), 1e9 / 30, atol=1)
    tiny_world.remove_tick_callback(cb)
    tiny_world.step(24)
    assert len(ticks) == 30


def test_base_pose_undoes_centre_of_mass_offset(tiny_world):
    body = tiny_world.load_urdf_text(box_urdf(com=(0.02, -0.01, 0.015)), (0.3, 0.2, 0.1),
                                     (0.0, 0.0, math.sin(0.4), math.cos(0.4)), fixed=True)
    com_pos, _ = tiny_world.p.getBasePositionAndOrientation(body)
    assert np.linalg.norm(np.array(com_pos) - [0.3, 0.2, 0.1]) > 0.02  # pybullet reports the COM
    pose = tiny_world.base_pose(body)
    np.testing.assert_allclose(pose.position, [0.3, 0.2, 0.1], atol=1e-9)
    assert quat_angle(pose.quat_xyzw, [0.0, 0.0, math.sin(0.4), math.cos(0.4)]) < 1e-6
    tiny_world.set_base_pose(body, Pose(np.array([0.1, 0.0, 0.5]), pose.quat_xyzw))
    np.testing.assert_allclose(tiny_world.base_pose(body).position, [0.1, 0.0, 0.5], atol=1e-9)


def test_bad_urdf_names_the_file_and_close_cleans_up():
    w = SimWorld(SimConfig(use_egl=False, load_plane=False))
    tmp = w._tmpdir
    with pytest.raises(ValueError, match=r"kite_sim_.*broken"):
        w.load_urdf_text("<robot name='x'><link", (0, 0, 0), name="broken")
    w.close()
    w.close()
    assert not os.path.exists(tmp)
    with pytest.raises(RuntimeError):
        w.step()


def test_protocols_are_satisfied(tiny_world):
    robot = SimPanda(tiny_world)
    cam = SimCamera(tiny_world, "c", (1, 0, 1), (0, 0, 0.6), width=160, height=120)
    assert isinstance(robot, Robot)
    assert isinstance(cam, Camera)
    st = robot.state()
    assert isinstance(st, RobotState) and st.joint_positions.shape == (9,)
    assert len(st.joint_names) == 9 and st.gripper_width == pytest.approx(0.08, abs=1e-6)
    # Home is top-down: the approach axis (ee z) points at the floor.
    assert quat_angle(st.ee_pose.quat_xyzw, top_down_grasp_pose((0, 0, 0), 0.0).quat_xyzw) < 1e-3


# -- panda -------------------------------------------------------------------------------------
def test_ik_refinement_is_sub_millimetre_on_top_down_targets(tiny_world):
    robot = SimPanda(tiny_world)
    rng = np.random.default_rng(7)
    errs = []
    for _ in range(20):
        pos = [rng.uniform(0.3, 0.7), rng.uniform(-0.35, 0.35), rng.uniform(0.66, 1.0)]
        pose = top_down_grasp_pose(pos, rng.uniform(-math.pi / 2, math.pi / 2))
        q = robot.solve_ik(pose, HOME_Q)
        assert q is not None, pos
        assert np.all(q >= robot.lower - 1e-9) and np.all(q <= robot.upper + 1e-9)
        fk = robot.fk(q)
        errs.append(np.linalg.norm(fk.position - pose.position))
        assert quat_angle(fk.quat_xyzw, pose.quat_xyzw) < math.radians(0.1)
    assert max(errs) < 1e-3 and np.median(errs) < 1e-4
    assert robot.solve_ik(top_down_grasp_pose((2.0, 0.0, 0.8), 0.0)) is None


def test_move_to_tracks_lines_and_joint_space_reorientation(tiny_world):
    robot = SimPanda(tiny_world)
    states: list[RobotState] = []
    robot.set_tick_callback(states.append)
    rng = np.random.default_rng(0)  # seed 0 includes a yaw change past the q7 limit (twin used)
    for _ in range(6):
        a = robot.state().ee_pose.position
        t = top_down_grasp_pose([rng.uniform(0.35, 0.65), rng.uniform(-0.3, 0.3),
                                 rng.uniform(0.7, 1.0)], rng.uniform(-1.5, 1.5))
        n0 = len(states)
        assert robot.move_to(t)
        assert np.linalg.norm(robot.state().ee_pose.position - t.position) < 1e-3
        path = np.array([s.ee_pose.position for s in states[n0:]])
        d = t.position - a
        s_ = np.clip((path - a) @ d / (d @ d), 0, 1)
        assert np.max(np.linalg.norm(path - (a + s_[:, None] * d), axis=1)) < 2e-3  # straight
    # Top-down -> horizontal drawer grasp needs the joint-space path.
    horiz = horizontal_grasp_pose((0.5, 0.2, 0.8), (0.0, 1.0))
    assert robot.move_to(horiz, linear=False)
    assert np.linalg.norm(robot.state().ee_pose.position - horiz.position) < 0.005
    robot.set_tick_callback(None)
    stamps = np.array([s.stamp_ns for s in states])
    assert len(states) > 30 and np.all(np.diff(stamps) > 0)
    np.testing.assert_allclose(np.median(np.diff(stamps)), 1e9 / 30, rtol=0.01)
    robot.home()
    np.testing.assert_allclose(robot.q(), HOME_Q, atol=0.01)


def test_gripper_reports_opening(tiny_world):
    robot = SimPanda(tiny_world)
    assert robot.set_gripper(close=False, width=0.05) == pytest.approx(0.05, abs=1e-3)
    assert robot.set_gripper(close=True) < 0.002
    assert robot.state().gripper_closed
    assert robot.set_gripper(close=False) == pytest.approx(0.08, abs=1e-3)


# -- camera ------------------------------------------------------------------------------------
def _camera_scene(use_egl: bool, width: int, height: int):
    world = SimWorld(SimConfig(use_egl=use_egl))
    add_table(world)
    robot = SimPanda(world)
    robot.reset_joints(robot.solve_ik(top_down_grasp_pose((0.45, -0.1, 0.85), 0.3), HOME_Q))
    box = world.load_urdf_text(box_urdf((0.03, 0.03, 0.03)), (0.55, 0.12, TABLE_TOP_Z + 0.015))
    cam = SimCamera(world, "cam", (1.3, 0.45, 1.3), (0.5, 0.0, TABLE_TOP_Z), width=width,
                    height=height)
    return world, robot, box, cam


def _ray_depth(world, calib, rows, cols, cx, cy, far):
    K = calib.intrinsics
    d = np.stack([(cols - cx) / K.fx, (rows - cy) / K.fy, np.ones(len(rows))], axis=1)
    T = calib.T_world_camera.matrix()
    origin = T[:3, 3]
    ends = origin + (d @ T[:3, :3].T) * far
    hits = world.p.rayTestBatch([origin.tolist()] * len(rows), ends.tolist())
    return np.array([h[2] * far if h[0] >= 0 else 0.0 for h in hits])


@pytest.mark.parametrize("use_egl,width,height", [(False, 160, 120), (True, 160, 120),
                                                  (True, 640, 480)])
def test_calibration_agrees_with_ray_casting_and_segmentation(use_egl, width, height):
    world, robot, box, cam = _camera_scene(use_egl, width, height)
    try:
        calib = cam.calibration()
        K = calib.intrinsics
        assert (K.width, K.height) == (width, height)
        assert K.fy == pytest.approx(height / (2 * math.tan(math.radians(30))), rel=1e-6)
        expected_pp = ((width / 2 - 0.5, height / 2 - 0.5) if world.renderer == "egl"
                       else (width / 2, height / 2 - 1))
        assert (K.cx, K.cy) == expected_pp
        frame, obj, link = cam.capture_with_segmentation()
        assert frame.rgb.shape == (height, width, 3) and frame.depth_m.dtype == np.float32
        rng = np.random.default_rng(0)
        rows, cols = rng.integers(0, height, 800), rng.integers(0, width, 800)
        z_ray = _ray_depth(world, calib, rows, cols, K.cx, K.cy, cam.far)
        z_img = frame.depth_m[rows, cols]
        ok = (z_ray > 0) & (z_img > 0)
        assert ok.sum() > 400
        err = np.median(np.abs(z_ray[ok] - z_img[ok]))
        assert err < 1e-3
        # The other renderer's principal point is measurably worse: the test discriminates.
        other = (width / 2, height / 2 - 1) if world.renderer == "egl" else (width / 2 - 0.5, height / 2 - 0.5)
        z_bad = _ray_depth(world, calib, rows, cols, *other, cam.far)
        assert np.median(np.abs(z_bad[ok] - z_img[ok])) > 2 * err
        # Projection of known geometry lands on pixels segmented as that body / link.
        for body, lk in ((box, -1), (robot.body, 8)):
            lo, hi = world.aabb(body, lk)
            uv, _ = project_world(((lo + hi) / 2)[None], calib)
            mask = (obj == body) & (link == lk)
            pix = np.argwhere(mask)
            dist = np.min(np.hypot(pix[:, 1] - uv[0, 0], pix[:, 0] - uv[0, 1]))
            assert dist <= 1.0, (body, lk, uv, dist)
            if body == box:  # a small convex box: its mask centroid is the projected centre
                np.testing.assert_allclose(pix.mean(axis=0)[::-1], uv[0], atol=1.0)
        # Background (sky above the horizon) is invalid depth and -1 segmentation.
        assert np.all(frame.depth_m[obj == -1] == 0)
    finally:
        world.close()


# -- determinism -------------------------------------------------------------------------------
def _run_episode(seed: int) -> tuple[str, str]:
    rng = np.random.default_rng(seed)
    world, robot, box, cam = _camera_scene(True, 160, 120)
    try:
        world.step(30)
        xy = [0.5 + rng.uniform(-0.05, 0.05), rng.uniform(-0.1, 0.1)]
        robot.move_to(top_down_grasp_pose([*xy, 0.8], rng.uniform(-1, 1)))
        robot.set_gripper(close=True)
        frame, obj, link = cam.capture_with_segmentation()
        h = hashlib.sha256()
        for a in (frame.rgb, frame.depth_m, obj, link):
            h.update(np.ascontiguousarray(a).tobytes())
        return world.state_digest(), h.hexdigest()
    finally:
        world.close()


def test_same_calls_give_bit_identical_states_and_images():
    a = _run_episode(3)
    b = _run_episode(3)
    assert a == b


def test_second_live_world_falls_back_to_tiny_and_survives_first_close():
    first = SimWorld(SimConfig(use_egl=True))
    second = SimWorld(SimConfig(use_egl=True))
    try:
        if first.renderer != "egl":
            pytest.skip("EGL plugin not available here")
        assert second.renderer == "tiny"  # two live EGL clients corrupt each other's renders
        add_table(second)
        cam = SimCamera(second, "c", (1.3, 0.4, 1.3), (0.5, 0.0, 0.6), width=160, height=120)
        before = cam.capture()
        first.close()  # unloading EGL must not disturb the other world's renders
        after = cam.capture()
        assert np.array_equal(before.rgb, after.rgb) and np.array_equal(before.depth_m, after.depth_m)
        assert (before.depth_m > 0).mean() > 0.5
    finally:
        first.close()
        second.close()
    third = SimWorld(SimConfig(use_egl=True))
    try:
        assert third.renderer == "egl"
    finally:
        third.close()
