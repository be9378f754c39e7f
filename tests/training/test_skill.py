"""Skill policy pieces: keypoint mask construction in the dataset, per-point labels, the
sign-invariant rotation loss, voting decode and quaternion averaging."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from kite_data.dataset_io import load_skill
from kite_data.geometry import project_world, quat_angle
from kite_data.keypoints import keypoint_mask, keypoint_region_points
from training.skill_data import SkillDataConfig, SkillTorchDataset, make_point_inputs
from training.waypoint_decoding import (average_quaternions, decode_waypoints, flip_about_local_z, matrix_to_rot6d,
                                        point_labels,
                                        quat_to_matrix_t, rotation_loss, waypoint_loss)


@pytest.fixture(scope="module")
def demos(synthetic_dataset):
    return load_skill(synthetic_dataset, "pick", "train")


def test_mask_built_from_depth_calibration_and_keypoint(demos):
    s = demos[0]
    cfg = SkillDataConfig(num_points=0, mask_radius_px=4.0, keypoint_noise_px=0.0)
    item = SkillTorchDataset([s], 1, cfg, train=False)[0]
    mask = item["feats"][:, 6].numpy() > 0.5
    want = keypoint_mask(s.points_xyz, s.depth_m, s.calibration, s.u, s.v, radius_px=4.0, match_m=cfg.match_m)
    assert mask.sum() > 5 and np.array_equal(mask, want)
    # masked points are the cloud points seen within the radius of the keypoint (1 cm match ~ 1 px here)
    uv, _ = project_world(s.points_xyz[mask], s.calibration)
    assert np.linalg.norm(uv - [s.u, s.v], axis=1).max() <= 4.0 + 1.5
    uv_all, _ = project_world(s.points_xyz, s.calibration)
    inside = np.linalg.norm(uv_all - [s.u, s.v], axis=1) <= 3.0
    assert mask[inside].all()  # every point clearly inside the region is masked
    # the frame is centred on the masked region
    centre = item["centre"].numpy()
    assert np.allclose(centre, s.points_xyz[mask].astype(np.float64).mean(0), atol=1e-5)
    assert np.allclose(item["xyz"].numpy() + centre, s.points_xyz, atol=1e-5)


def test_keypoint_noise_and_subsets_change_per_epoch(demos):
    s = demos[1]
    cfg = SkillDataConfig(num_points=300, mask_radius_px=4.0, keypoint_noise_px=2.0)
    ds = SkillTorchDataset([s], 1, cfg, train=True, seed=1)
    a = ds[0]
    assert a["xyz"].shape == (300, 3) and a["feats"].shape == (300, 7) and a["labels"].shape == (300,)
    ds.set_epoch(1)
    b = ds[0]
    assert not torch.equal(a["xyz"] + a["centre"].float(), b["xyz"] + b["centre"].float())
    assert torch.equal(SkillTorchDataset([s], 1, cfg, train=True, seed=1)[0]["xyz"], a["xyz"])  # reproducible
    region = keypoint_region_points(s.depth_m, s.calibration, s.u, s.v, radius_px=4.0)
    assert np.linalg.norm(b["centre"].numpy() - region.mean(0)) < 0.03  # jittered mask stays near the keypoint


def test_point_labels_radius_and_min_positives():
    xyz = np.array([[0, 0, 0], [0.01, 0, 0], [0.2, 0, 0], [0.5, 0, 0], [0.52, 0, 0], [1.0, 0, 0]], float)
    wps = np.array([[0.0, 0, 0], [0.51, 0, 0]])
    assert point_labels(xyz, wps, 0.05, min_positives=1).tolist() == [1, 1, 0, 2, 2, 0]
    far = np.array([[3.0, 0, 0]])  # no point within the radius: the nearest ones are positives
    assert point_labels(xyz, far, 0.05, min_positives=2).tolist() == [0, 0, 0, 0, 1, 1]


def _random_quats(n, seed=0):
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


@pytest.mark.parametrize("rotation", ["quat", "6d"])
def test_rotation_loss_is_invariant_to_quaternion_sign(rotation):
    target = torch.tensor(_random_quats(16), dtype=torch.float32)
    pred = torch.randn(16, 4 if rotation == "quat" else 6)
    assert torch.allclose(rotation_loss(pred, target, rotation), rotation_loss(pred, -target, rotation), atol=1e-6)
    exact = target if rotation == "quat" else matrix_to_rot6d(quat_to_matrix_t(target))
    assert float(rotation_loss(exact, target, rotation).abs().max()) < 1e-6
    assert float(rotation_loss(-exact if rotation == "quat" else exact, -target, rotation).abs().max()) < 1e-6
    assert float(rotation_loss(pred, target, rotation).mean()) > 0.05


def test_waypoint_loss_invariant_to_target_sign_and_zero_when_exact():
    torch.manual_seed(0)
    xyz = torch.rand(2, 50, 3)
    wp = torch.rand(2, 1, 3)
    q = torch.tensor(_random_quats(2), dtype=torch.float32)[:, None]
    labels = (torch.linalg.vector_norm(xyz - wp, dim=-1) < 0.4).long()
    logits, off, rot = torch.randn(2, 50, 2), torch.randn(2, 50, 1, 3), torch.randn(2, 50, 1, 4)
    l1, _ = waypoint_loss(logits, off, rot, xyz, labels, wp, q, "quat")
    l2, _ = waypoint_loss(logits, off, rot, xyz, labels, wp, -q, "quat")
    assert torch.allclose(l1, l2)
    exact_off = (wp[:, None] - xyz[:, :, None])
    _, parts = waypoint_loss(logits, exact_off, q[:, None].expand(-1, 50, -1, -1), xyz, labels, wp, -q, "quat")
    assert parts["loss_pos"] < 1e-6 and parts["loss_rot"] < 1e-6


def test_voting_decode_recovers_waypoints():
    rng = np.random.default_rng(0)
    n, k = 400, 2
    xyz = torch.tensor(rng.uniform(-0.3, 0.3, (n, 3)), dtype=torch.float32)
    wps = np.array([[0.1, 0.0, 0.05], [-0.2, 0.1, 0.0]])
    quats = _random_quats(k, 1)
    logits = torch.full((n, k + 1), -5.0)
    logits[:, 0] = 5.0
    off = torch.zeros(n, k, 3)
    rot = torch.zeros(n, k, 4)
    for j in range(k):
        near = np.argsort(np.linalg.norm(xyz.numpy() - wps[j], axis=1))[:40]
        logits[near, j + 1], logits[near, 0] = 6.0, 0.0
        noise = rng.normal(0, 0.002, (40, 3))
        off[near, j] = torch.tensor(wps[j] - xyz.numpy()[near] + noise, dtype=torch.float32)
        signs = rng.choice([-1.0, 1.0], size=(40, 1))  # network may output either sign
        rot[near, j] = torch.tensor(signs * (quats[j] + rng.normal(0, 0.02, (40, 4))), dtype=torch.float32)
    dec = decode_waypoints(xyz, logits, off, rot, "quat", top_m=32)
    assert dec.positions.shape == (k, 3) and dec.quats_xyzw.shape == (k, 4)
    assert np.abs(dec.positions - wps).max() < 0.003
    assert max(np.degrees(quat_angle(dec.quats_xyzw[j], quats[j])) for j in range(k)) < 3.0
    assert np.all(dec.confidences > 0.9)


def test_quaternion_average_is_sign_invariant_and_weighted():
    q = _random_quats(1, 3)[0]
    spread = np.stack([q, -q, q + 0.01, -(q - 0.01)])
    avg = average_quaternions(spread)
    assert np.degrees(quat_angle(avg, q)) < 1.0 and avg[3] >= 0
    other = _random_quats(1, 4)[0]
    w = average_quaternions(np.stack([q, other]), np.array([1.0, 1e-6]))
    assert np.degrees(quat_angle(w, q)) < 0.1


def test_point_inputs_validate_lengths():
    with pytest.raises(ValueError, match="differ in length"):
        make_point_inputs(np.zeros((5, 3)), np.zeros((4, 3), np.uint8), np.zeros(5, bool), 1.0)


def test_symmetric_grasp_loss_accepts_the_flipped_grasp():
    q = torch.tensor(_random_quats(8, 5), dtype=torch.float32)
    flipped = flip_about_local_z(q)
    angles = [np.degrees(quat_angle(a.numpy(), b.numpy())) for a, b in zip(q, flipped)]
    assert np.allclose(angles, 180.0, atol=1e-3)  # a half turn about the approach axis
    assert float(rotation_loss(flipped, q, "quat", symmetric=True).abs().max()) < 1e-6
    assert float(rotation_loss(flipped, q, "quat").min()) > 0.9
    # the flip is a rotation about the local z axis: the approach direction (3rd column) is kept
    assert torch.allclose(quat_to_matrix_t(q)[..., 2], quat_to_matrix_t(flipped)[..., 2], atol=1e-6)
