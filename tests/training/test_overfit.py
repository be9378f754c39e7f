"""Tiny models memorise a handful of REAL sim demos (recorded with kite-record, built with
kite-build-dataset; see conftest.sim_dataset).

Thresholds, and why: an overfit test shows that the targets, the inputs and the decoding fit
together (a wrong pixel convention, a keypoint not moved with the image, a mask in the wrong
frame or a sign bug in the rotation loss all keep the error high). Each trained error must be
both small in absolute terms and well below the error of the obvious trivial predictor
computed from the same data:

* grounding: at the dataset resolution (160x120) error < 3 px (the Gaussian target has σ = 2 px
  there) and < 30% of predicting the mean training keypoint;
* waypoints: position < 2.5 cm and < 70% of the keypoint-region centroid (the keypoint itself,
  lifted to 3D — what a policy that ignores geometry would output); rotation < 25° and < 50% of
  the rotation-mean predictor.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from kite_data.dataset_io import load_grounding, load_skill
from kite_data.geometry import quat_angle
from training.grounding_data import GroundingTorchDataset
from training.grounding_model import GroundingModelConfig, TwoStreamGroundingNet, grounding_loss
from training.grounding_train import evaluate_grounding
from training.heatmaps import gaussian_targets
from training.pointnet2_model import PointNet2Config, PointNet2Seg, compute_sampling
from training.skill_data import SkillDataConfig, SkillTorchDataset
from training.skill_train import evaluate_skill
from training.waypoint_decoding import average_quaternions, waypoint_loss


def test_grounding_overfits_real_sim_samples(sim_dataset, minilm_encoder):
    samples = load_grounding(sim_dataset, "train")
    assert len(samples) >= 3 and samples[0].rgb.shape == (120, 160, 3) and samples[0].depth_m is not None
    torch.manual_seed(0)
    cfg = GroundingModelConfig(width=8, image_height=60, image_width=80, sigma_px=1.0)
    net = TwoStreamGroundingNet(cfg)
    ds = GroundingTorchDataset(samples, minilm_encoder, (60, 80), mean=net.encoder.mean, std=net.encoder.std,
                               depth_mode="rgbd")
    batch = next(iter(DataLoader(ds, batch_size=len(ds))))
    target = gaussian_targets(batch["uv"], 60, 80, cfg.sigma_px)
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    before, _ = evaluate_grounding(net, ds, torch.device("cpu"))
    for _ in range(40):
        net.train()
        loss = grounding_loss(net(batch["rgb"], batch["depth"], batch["text"]), target)
        opt.zero_grad()
        loss.backward()
        opt.step()
    after, _ = evaluate_grounding(net, ds, torch.device("cpu"))
    true = np.array([[s.u, s.v] for s in samples])
    baseline = float(np.linalg.norm(true - true.mean(0), axis=1).mean())
    print(f"grounding overfit: {before['px_err_mean']:.1f} -> {after['px_err_mean']:.2f} px (mean-keypoint {baseline:.1f})")
    assert after["px_err_mean"] < 3.0, (before, after)
    assert after["px_err_mean"] < 0.3 * baseline, (after, baseline)
    assert after["pck@5"] == 1.0


def test_waypoint_policy_overfits_real_sim_demos(sim_dataset):
    demos = load_skill(sim_dataset, "pick", "train")
    assert len(demos) >= 3 and demos[0].points_xyz.shape == (2048, 3)
    torch.manual_seed(0)
    cfg = PointNet2Config(npoints=(256, 64, 16, 4), width=0.25, dropout=0.0)
    net = PointNet2Seg(cfg)
    data = SkillDataConfig(num_points=0, keypoint_noise_px=0.0)  # full clouds: pure memorisation
    train = SkillTorchDataset(demos, 1, data, train=True)
    evalset = SkillTorchDataset(demos, 1, data, train=False)
    batch = next(iter(DataLoader(train, batch_size=len(train))))
    sampling = compute_sampling(batch["xyz"], cfg)
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    for _ in range(90):
        net.train()
        logits, off, rot = net(batch["xyz"], batch["feats"], sampling)
        loss, _ = waypoint_loss(logits, off, rot, batch["xyz"], batch["labels"], batch["wp_pos"], batch["wp_quat"],
                                cfg.rotation, offset_scale=cfg.offset_scale)
        opt.zero_grad()
        loss.backward()
        opt.step()
    m = evaluate_skill(net, evalset, torch.device("cpu"))
    # trivial predictors: the keypoint region's centroid (the frame origin) and the mean rotation
    centroid_cm = float(np.mean([100 * np.linalg.norm(evalset[i]["wp_pos"].numpy()) for i in range(len(evalset))]))
    qs = np.stack([d.waypoint_quats[0] for d in demos])
    mean_q = average_quaternions(qs)
    rot_base = float(np.mean([np.degrees(quat_angle(mean_q, q)) for q in qs]))
    print(f"waypoint overfit: {m['pos_err_cm_mean']:.2f} cm (centroid {centroid_cm:.2f}), "
          f"{m['rot_err_deg_mean']:.1f} deg (mean rotation {rot_base:.1f}), class acc {m['class_acc']:.3f}")
    assert m["pos_err_cm_mean"] < 2.5 and m["pos_err_cm_mean"] < 0.7 * centroid_cm, (m, centroid_cm)
    assert m["rot_err_deg_mean"] < 25.0 and m["rot_err_deg_mean"] < 0.5 * rot_base, (m, rot_base)
    assert m["class_acc"] > 0.95
