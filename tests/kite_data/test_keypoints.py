"""Waypoint -> keypoint projection and the keypoint mask, on ray-cast synthetic scenes."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from kite_data import geometry
from kite_data.keypoints import keypoint_mask, keypoint_region_points, project_keypoint
from tests.kite_data.dataset_fixtures import DEFAULT_BOX, TABLE_Z, Box, render, two_cameras

CAMS = two_cameras()
FRONT = CAMS["front"]


def _table_point_at_pixel(calib, u, v):
    """World point where the ray through pixel (u, v) meets the table plane."""
    ray = geometry.deproject(np.array([[u, v]]), np.array([1.0]), calib.intrinsics)
    o = calib.T_world_camera.position
    d = calib.T_world_camera.transform_points(ray)[0] - o
    return o + (TABLE_Z - o[2]) / d[2] * d


def test_point_at_optical_axis_lands_on_principal_point():
    target = np.array([0.55, 0.0, TABLE_Z])
    kp = project_keypoint(target, FRONT, render(FRONT, boxes=()).depth_m)
    assert kp.in_frame and kp.visible
    assert abs(kp.u - FRONT.intrinsics.cx) < 1e-9 and abs(kp.v - FRONT.intrinsics.cy) < 1e-9
    eye = FRONT.T_world_camera.position
    assert abs(kp.depth_m - np.linalg.norm(target - eye)) < 1e-9
    assert abs(kp.surface_depth_m - kp.depth_m) < 0.01


def test_out_of_frame_and_behind_camera():
    depth = render(FRONT).depth_m
    far_side = project_keypoint(np.array([0.55, 3.0, TABLE_Z]), FRONT, depth)
    assert not far_side.in_frame and not far_side.visible and math.isnan(far_side.surface_depth_m)
    assert far_side.depth_m > 0 and math.isfinite(far_side.u)
    behind = project_keypoint(np.array([2.5, 0.0, 1.5]), FRONT, depth)
    assert behind.depth_m < 0 and not behind.in_frame and not behind.visible
    assert math.isnan(behind.u) and math.isnan(behind.v)


def test_occluded_point_is_in_frame_but_not_visible():
    occluder = Box((0.95, 0.0, 1.0), (0.04, 0.15, 0.04))
    depth = render(FRONT, boxes=(DEFAULT_BOX, occluder)).depth_m
    uv, _ = geometry.project_world(np.array([occluder.center]), FRONT)
    hidden = _table_point_at_pixel(FRONT, *uv[0])
    kp = project_keypoint(hidden, FRONT, depth)
    assert kp.in_frame and not kp.visible
    assert kp.surface_depth_m < kp.depth_m - 0.3
    # Without the occluder the same point is visible.
    assert project_keypoint(hidden, FRONT, render(FRONT, boxes=()).depth_m).visible


def test_grasp_point_inside_object_is_visible_within_tolerance():
    depth = render(FRONT).depth_m
    top = np.array(DEFAULT_BOX.center) + [0.0, 0.0, DEFAULT_BOX.half[2]]
    inside = project_keypoint(top - [0.0, 0.0, 0.01], FRONT, depth)
    assert inside.in_frame and inside.visible
    deep = project_keypoint(top - [0.0, 0.0, 0.01], FRONT, depth, tolerance_m=0.001)
    assert not deep.visible  # same point, a stricter tolerance calls it hidden


def test_no_depth_means_visible_iff_in_frame_and_invalid_depth_is_not_visible():
    p = np.array([0.55, 0.0, TABLE_Z])
    assert project_keypoint(p, FRONT, None).visible
    holes = np.zeros((FRONT.intrinsics.height, FRONT.intrinsics.width), np.float32)
    kp = project_keypoint(p, FRONT, holes)
    assert kp.in_frame and not kp.visible and math.isnan(kp.surface_depth_m)


@settings(max_examples=60, deadline=None)
@given(u=st.floats(0.0, 159.0), v=st.floats(0.0, 119.0))
def test_table_points_project_back_to_their_pixel(u, v):
    """Property: a point on the table seen at pixel (u, v) projects to (u, v) and is visible."""
    p = _table_point_at_pixel(FRONT, u, v)
    kp = project_keypoint(p, FRONT, _PLANE_DEPTH)
    assert abs(kp.u - u) < 1e-6 and abs(kp.v - v) < 1e-6
    assert kp.in_frame and kp.visible


_PLANE_DEPTH = render(FRONT, boxes=()).depth_m


def test_region_points_lie_on_the_plane_near_the_keypoint():
    u, v = 70.3, 64.8
    region = keypoint_region_points(_PLANE_DEPTH, FRONT, u, v, radius_px=6.0)
    assert 100 < len(region) < 130  # ~ pi * 6^2 pixel centres
    assert np.allclose(region[:, 2], TABLE_Z, atol=1e-4)
    centre = _table_point_at_pixel(FRONT, u, v)
    # No farther than the table points under the disc's rim (perspective stretches the disc).
    rim = [_table_point_at_pixel(FRONT, u + 6.0 * np.cos(a), v + 6.0 * np.sin(a))
           for a in np.linspace(0, 2 * np.pi, 64)]
    bound = max(np.linalg.norm(r - centre) for r in rim)
    assert np.linalg.norm(region - centre, axis=1).max() <= bound + 1e-6


def test_keypoint_mask_on_a_plane():
    frame = render(FRONT, boxes=())
    cam_pts, rc = geometry.depth_to_points(frame.depth_m, FRONT.intrinsics)
    plane = FRONT.T_world_camera.transform_points(cam_pts)
    lifted = plane + [0.0, 0.0, 0.05]  # off the surface: never part of the keypoint region
    cloud = np.concatenate([plane, lifted])
    u, v = 80.0, 60.0
    mask = keypoint_mask(cloud, frame.depth_m, FRONT, u, v, radius_px=8.0, match_m=0.005)
    assert mask.shape == (len(cloud),) and mask.dtype == bool
    assert not mask[len(plane):].any()
    within = (rc[:, 1] - u) ** 2 + (rc[:, 0] - v) ** 2 <= 8.0 ** 2
    assert mask[:len(plane)][within].all()  # every pixel of the disc is in the mask
    # ... and little else: the neighbours of the disc at most (the cloud is the pixel grid).
    ring = (rc[:, 1] - u) ** 2 + (rc[:, 0] - v) ** 2 <= 10.0 ** 2
    assert not mask[:len(plane)][~ring].any()


def test_keypoint_mask_empty_when_keypoint_has_no_depth():
    cloud = np.random.default_rng(0).uniform(0.3, 0.8, (500, 3))
    assert not keypoint_mask(cloud, _PLANE_DEPTH, FRONT, -50.0, 20.0).any()
    assert not keypoint_mask(cloud, _PLANE_DEPTH, FRONT, math.nan, 20.0).any()
