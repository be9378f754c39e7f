"""Queue building from real MCAP episodes and image files; path safety; the 3D preview mask."""

from __future__ import annotations

import os

import numpy as np
import pytest

from annotator.items import UnsafePath, cloud_mask, load_view, resolve_under, scan_items
from annotator.store import sha256_file


def test_scan_lists_corrupt_episode_and_loads_the_rest(workspace):
    scan = scan_items(workspace.episodes_dir, workspace.images_dir)
    assert [u.path for u in scan.unreadable] == ["zz_corrupt.mcap"]
    assert "kite.episode" in scan.unreadable[0].reason or "MCAP" in scan.unreadable[0].reason
    eps = [it for it in scan.items if it.ref.kind == "episode"]
    imgs = [it for it in scan.items if it.ref.kind == "image"]
    assert len(eps) == 2 * len(workspace.episodes)  # one item per skill step
    assert [it.ref.image_path for it in imgs] == ["extra_0.png", "extra_1.png"]
    assert imgs[0].ref.image_sha256 == sha256_file(workspace.images[0])
    for info, (s0, s1) in zip(workspace.episodes, zip(eps[::2], eps[1::2])):
        assert s0.ref.episode_file == info.path.name and s0.ref.episode_id == info.episode_id
        assert (s0.ref.step, s0.skill, s1.ref.step, s1.skill) == (0, "pick", 1, "place")
        assert s0.instruction == info.instruction and s0.ref.camera == "front"
        for spec, target in ((s0, info.targets[0]), (s1, info.targets[1])):
            (uv,) = spec.projected
            np.testing.assert_allclose(uv, target, atol=1e-6)
        assert s1.ref.frame_time_ns > s0.ref.frame_time_ns


def test_view_cloud_and_mask_follow_the_keypoint(workspace):
    scan = scan_items(workspace.episodes_dir, workspace.images_dir)
    spec = scan.items[0]
    view = load_view(spec, workspace.episodes_dir, workspace.images_dir, n_points=3000)
    assert view.rgb.shape == (120, 160, 3) and view.depth_m.shape == (120, 160)
    assert view.cloud.xyz.shape == (3000, 3)
    on_block = cloud_mask(view, spec.projected, radius_px=6)
    assert 0 < on_block.sum() < 3000
    # Masked points sit on the block top (5 cm above the table), not on the table.
    z = view.cloud.xyz[on_block, 2]
    assert np.all(z > 0.625 + 0.03)
    bigger = cloud_mask(view, spec.projected, radius_px=12)
    assert bigger.sum() > on_block.sum()
    img_view = load_view(scan.items[-1], workspace.episodes_dir, workspace.images_dir)
    assert img_view.cloud is None and img_view.rgb.shape == (120, 160, 3)
    assert cloud_mask(img_view, [(5.0, 5.0)], 5).size == 0


def test_paths_outside_the_directories_are_refused(workspace, tmp_path):
    secret = tmp_path / "secret.png"
    secret.write_bytes(workspace.images[0].read_bytes())
    os.symlink(secret, workspace.images_dir / "link_out.png")
    scan = scan_items(workspace.episodes_dir, workspace.images_dir)
    assert "link_out.png" not in [it.ref.image_path for it in scan.items]
    assert any(u.path == "link_out.png" and "outside" in u.reason for u in scan.unreadable)
    with pytest.raises(UnsafePath):
        resolve_under(workspace.images_dir, "../secret.png")
    with pytest.raises(UnsafePath):
        resolve_under(workspace.images_dir, str(secret))  # absolute path
    assert resolve_under(workspace.images_dir, "extra_0.png") == workspace.images[0].resolve()
