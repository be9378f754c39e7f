"""Point-cloud fusion on a ray-cast plane + box scene seen by two synthetic cameras."""

from __future__ import annotations

import numpy as np
import pytest

from kite_data.pointcloud import WorkspaceBox, fuse_frames, sample_points
from tests.kite_data.dataset_fixtures import DEFAULT_BOX, TABLE_Z, render, two_cameras

CAMS = two_cameras()
FRAMES = [render(c) for c in CAMS.values()]
BOX_TOP = DEFAULT_BOX.center[2] + DEFAULT_BOX.half[2]
CX, CY = DEFAULT_BOX.center[:2]
HX, HY = DEFAULT_BOX.half[:2]


def _in_footprint(xyz, margin):
    return (np.abs(xyz[:, 0] - CX) < HX + margin) & (np.abs(xyz[:, 1] - CY) < HY + margin)


def test_fused_points_sit_at_the_right_heights():
    near = WorkspaceBox(lo=(0.35, -0.2, 0.60), hi=(0.75, 0.2, 0.90))  # so the box top is well sampled
    cloud = fuse_frames(FRAMES, CAMS, box=near, voxel_m=0.004, n_points=2048, rng=np.random.default_rng(0))
    assert cloud.xyz.shape == (2048, 3) and cloud.xyz.dtype == np.float32
    assert cloud.rgb.shape == (2048, 3) and cloud.rgb.dtype == np.uint8
    top = _in_footprint(cloud.xyz, -0.015)
    table = ~_in_footprint(cloud.xyz, 0.02)
    assert top.sum() > 10 and table.sum() > 1000
    assert np.allclose(cloud.xyz[top, 2], BOX_TOP, atol=0.003)
    assert np.allclose(cloud.xyz[table, 2], TABLE_Z, atol=0.003)
    assert np.all(cloud.rgb[top] == DEFAULT_BOX.rgb)


def test_second_camera_adds_the_face_only_it_sees():
    """The side camera (at -y) sees the box's -y face; the front camera (at +x) does not."""
    def face_points(frames):
        cloud = fuse_frames(frames, CAMS, n_points=4096, rng=np.random.default_rng(1))
        xyz = cloud.xyz
        return ((np.abs(xyz[:, 1] - (CY - HY)) < 0.003) & (np.abs(xyz[:, 0] - CX) < HX - 0.01)
                & (xyz[:, 2] > TABLE_Z + 0.01) & (xyz[:, 2] < BOX_TOP - 0.01)).sum()
    assert face_points(FRAMES[:1]) == 0
    assert face_points(FRAMES) > 5


def test_crop_keeps_only_points_inside_the_box():
    box = WorkspaceBox(lo=(0.3, -0.3, 0.60), hi=(0.8, 0.3, 0.70))
    cloud = fuse_frames(FRAMES, CAMS, box=box, n_points=1000, rng=np.random.default_rng(0))
    assert len(cloud.xyz) == 1000
    assert box.contains(cloud.xyz.astype(np.float64)).all()
    # The box's sides below 0.70 m stay; its top (0.725 m) is cropped away.
    assert ((cloud.xyz[:, 2] > TABLE_Z + 0.01) & _in_footprint(cloud.xyz, 0.003)).sum() > 0
    assert not (np.abs(cloud.xyz[:, 2] - BOX_TOP) < 0.01).any()


def test_seeded_and_exact_count_even_when_points_are_scarce():
    a = fuse_frames(FRAMES, CAMS, n_points=2048, rng=np.random.default_rng(7))
    b = fuse_frames(FRAMES, CAMS, n_points=2048, rng=np.random.default_rng(7))
    c = fuse_frames(FRAMES, CAMS, n_points=2048, rng=np.random.default_rng(8))
    assert np.array_equal(a.xyz, b.xyz) and np.array_equal(a.rgb, b.rgb)
    assert not np.array_equal(a.xyz, c.xyz)
    # A coarse voxel grid leaves fewer points than asked: all kept once, the rest repeated.
    coarse = fuse_frames(FRAMES, CAMS, voxel_m=0.05, n_points=2048, rng=np.random.default_rng(0))
    uniq = np.unique(coarse.xyz, axis=0)
    assert len(coarse.xyz) == 2048 and len(uniq) < 2048


def test_sample_points_without_replacement_when_enough():
    xyz = np.arange(30, dtype=np.float64).reshape(10, 3)
    rgb = np.zeros((10, 3), np.uint8)
    s = sample_points(xyz, rgb, 10, np.random.default_rng(0))
    assert len(np.unique(s.xyz, axis=0)) == 10


def test_errors_name_the_problem():
    with pytest.raises(ValueError, match="no calibration for camera 'side'"):
        fuse_frames(FRAMES, {"front": CAMS["front"]}, n_points=10, rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match="inside the workspace box"):
        fuse_frames(FRAMES, CAMS, box=WorkspaceBox((5, 5, 5), (6, 6, 6)), n_points=10,
                    rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match="lo"):
        WorkspaceBox((1, 0, 0), (0, 1, 1))
