"""Property tests of kite_data.geometry and records.Pose (hypothesis)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from kite_data import geometry as g
from kite_data.records import CameraCalibration, CameraIntrinsics, Pose

settings.register_profile("kite", max_examples=150, deadline=None)
settings.load_profile("kite")

finite = st.floats(-1.0, 1.0, allow_nan=False)
quats = arrays(np.float64, 4, elements=finite).filter(lambda q: np.linalg.norm(q) > 0.1)
positions = arrays(np.float64, 3, elements=st.floats(-2.0, 2.0, allow_nan=False))
poses = st.builds(Pose, positions, quats)
unit_axes = arrays(np.float64, 3, elements=finite).filter(lambda a: np.linalg.norm(a) > 0.1).map(
    lambda a: a / np.linalg.norm(a))
intrinsics = st.builds(
    lambda w, h, f, a, dx, dy: CameraIntrinsics(w, h, f, f * a, w / 2 + dx, h / 2 + dy),
    st.integers(16, 1280), st.integers(16, 960), st.floats(50.0, 2000.0), st.floats(0.8, 1.25),
    st.floats(-10.0, 10.0), st.floats(-10.0, 10.0))


def same_rotation(q1, q2, atol=1e-9) -> bool:
    return np.allclose(g.quat_to_matrix(q1), g.quat_to_matrix(q2), atol=atol)


def axis_angle_quat(axis, angle) -> np.ndarray:
    return np.append(np.sin(angle / 2) * axis, np.cos(angle / 2))


# -- quaternions <-> matrices --------------------------------------------------------------


@given(quats)
def test_quat_to_matrix_is_a_rotation(q):
    R = g.quat_to_matrix(q)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)


@given(quats)
def test_matrix_to_quat_inverts_quat_to_matrix(q):
    q_back = g.matrix_to_quat(g.quat_to_matrix(q))
    qn = q / np.linalg.norm(q)
    assert np.linalg.norm(q_back) == pytest.approx(1.0)
    assert q_back[3] >= 0
    assert np.allclose(q_back, qn, atol=1e-9) or np.allclose(q_back, -qn, atol=1e-9)


@given(unit_axes, st.floats(0.0, 1e-6))
def test_rotations_at_and_near_180_degrees(axis, eps):
    # Near w = 0 a copysign formula flips axes; Shepperd's method must stay exact.
    q = axis_angle_quat(axis, np.pi - eps)
    R = g.quat_to_matrix(q)
    q_back = g.matrix_to_quat(R)
    np.testing.assert_allclose(g.quat_to_matrix(q_back), R, atol=1e-9)
    assert g.quat_angle(q_back, q) < 1e-6


@pytest.mark.parametrize("R", [np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0]),
                               np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])])
def test_exact_half_turns(R):
    q = g.matrix_to_quat(R)
    assert q[3] == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(g.quat_to_matrix(q), R, atol=1e-12)


@given(quats, quats)
def test_quat_multiply_matches_matrix_product(a, b):
    ab = g.quat_multiply(a / np.linalg.norm(a), b / np.linalg.norm(b))
    np.testing.assert_allclose(g.quat_to_matrix(ab), g.quat_to_matrix(a) @ g.quat_to_matrix(b), atol=1e-9)
    qa = a / np.linalg.norm(a)
    np.testing.assert_allclose(g.quat_to_matrix(g.quat_conjugate(qa)), g.quat_to_matrix(qa).T, atol=1e-12)


@given(quats, quats, st.floats(0.0, 1.0))
def test_slerp_endpoints_and_constant_speed(a, b, t):
    assert same_rotation(g.slerp(a, b, 0.0), a) and same_rotation(g.slerp(a, b, 1.0), b, atol=1e-7)
    q = g.slerp(a, b, t)
    assert np.linalg.norm(q) == pytest.approx(1.0)
    total = g.quat_angle(a, b)
    assume(total > 1e-2)  # the linear fallback near 0 is only approximately uniform
    assert g.quat_angle(a, q) == pytest.approx(t * total, abs=1e-6)


@given(quats)
def test_quat_angle_is_sign_invariant(q):
    assert g.quat_angle(q, -q) == pytest.approx(0.0, abs=1e-6)


# -- Pose ----------------------------------------------------------------------------------


@given(poses)
def test_pose_inverse(p):
    np.testing.assert_allclose((p @ p.inverse()).matrix(), np.eye(4), atol=1e-9)
    np.testing.assert_allclose((p.inverse() @ p).matrix(), np.eye(4), atol=1e-9)


@given(poses, poses, poses, arrays(np.float64, (5, 3), elements=st.floats(-1.0, 1.0)))
def test_pose_compose(a, b, c, pts):
    np.testing.assert_allclose(((a @ b) @ c).matrix(), (a @ (b @ c)).matrix(), atol=1e-9)
    np.testing.assert_allclose((a @ b).transform_points(pts), a.transform_points(b.transform_points(pts)), atol=1e-9)
    np.testing.assert_allclose(a.transform_points(pts), g.transform_points(a.matrix(), pts), atol=1e-12)


@given(poses)
def test_pose_matrix_round_trip(p):
    back = Pose.from_matrix(p.matrix())
    np.testing.assert_allclose(back.position, p.position)
    assert same_rotation(back.quat_xyzw, p.quat_xyzw)


def test_pose_rejects_nan_and_zero_quaternion():
    with pytest.raises(ValueError, match="invalid pose"):
        Pose(np.array([np.nan, 0, 0]), np.array([0, 0, 0, 1.0]))
    with pytest.raises(ValueError, match="invalid pose"):
        Pose(np.zeros(3), np.zeros(4))


# -- projection ----------------------------------------------------------------------------


@given(intrinsics, st.data())
def test_project_deproject_round_trip(intr, data):
    n = 8
    u = data.draw(arrays(np.float64, n, elements=st.floats(-0.5, intr.width - 0.5)))
    v = data.draw(arrays(np.float64, n, elements=st.floats(-0.5, intr.height - 0.5)))
    z = data.draw(arrays(np.float64, n, elements=st.floats(0.05, 10.0)))
    uv = np.stack([u, v], axis=1)
    pts = g.deproject(uv, z, intr)
    uv2, z2 = g.project(pts, intr)
    np.testing.assert_allclose(uv2, uv, atol=1e-7)
    np.testing.assert_allclose(z2, z)
    np.testing.assert_allclose(g.deproject(*g.project(pts, intr), intr), pts, atol=1e-9)


@given(intrinsics, arrays(np.float64, (4, 3), elements=st.floats(-1.0, 1.0)))
def test_points_behind_the_camera_do_not_project(intr, pts):
    pts[:, 2] = -np.abs(pts[:, 2])
    uv, _ = g.project(pts, intr)
    assert np.all(np.isnan(uv)) and not np.any(g.in_frame(uv, intr))


def test_pixel_centre_convention():
    intr = CameraIntrinsics(4, 3, 100.0, 100.0, 1.5, 1.0)
    # The centre of array element [row 2, col 3] is (u, v) = (3, 2).
    uv, _ = g.project(g.deproject(np.array([[3.0, 2.0]]), np.array([1.0]), intr), intr)
    np.testing.assert_allclose(uv, [[3.0, 2.0]])
    inside = np.array([[-0.49, 0.0], [3.49, 2.49], [0.0, 0.0]])
    outside = np.array([[-0.51, 0.0], [3.51, 0.0], [0.0, 2.51], [np.nan, 1.0]])
    assert g.in_frame(inside, intr).all() and not g.in_frame(outside, intr).any()


@given(intrinsics.filter(lambda i: i.width * i.height <= 100_000), st.integers(1, 4), st.integers(0, 2**32 - 1))
def test_depth_to_points_lands_on_its_pixels(intr, stride, seed):
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.2, 3.0, (intr.height, intr.width)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.2] = 0
    pts, rc = g.depth_to_points(depth, intr, stride=stride)
    assert np.all(rc % stride == 0) and len(pts) == np.count_nonzero(depth[::stride, ::stride])
    uv, z = g.project(pts, intr)
    np.testing.assert_allclose(uv, rc[:, ::-1].astype(np.float64), atol=1e-6)
    np.testing.assert_allclose(z, depth[rc[:, 0], rc[:, 1]], rtol=1e-6)


@given(poses, intrinsics, st.floats(0.1, 5.0))
def test_project_world_principal_ray(T_world_camera, intr, z):
    # A point on the camera's optical axis projects to the principal point.
    calib = CameraCalibration("cam", intr, T_world_camera)
    p_world = T_world_camera.transform_points(np.array([[0.0, 0.0, z]]))
    uv, depth = g.project_world(p_world, calib)
    np.testing.assert_allclose(uv, [[intr.cx, intr.cy]], atol=1e-6)
    assert depth[0] == pytest.approx(z)


@given(st.floats(-3.0, 23.0), st.floats(-3.0, 18.0), st.floats(0.0, 6.0))
def test_pixels_within_radius_matches_brute_force(u, v, r):
    w, h = 20, 15
    got = g.pixels_within_radius(u, v, r, w, h)
    ii, jj = np.mgrid[0:h, 0:w]
    want = np.stack([ii.ravel(), jj.ravel()], axis=1)[((jj - u) ** 2 + (ii - v) ** 2 <= r * r).ravel()]
    assert sorted(map(tuple, got.tolist())) == sorted(map(tuple, want.tolist()))
