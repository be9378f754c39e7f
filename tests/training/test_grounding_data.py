"""Grounding dataset: per-sample instructions, augmentation that moves the keypoint with the
image, CLIP normalisation, depth handling, resolution mapping; the two-stream net's inputs."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from kite_data.dataset_io import load_grounding
from tests.training.synthetic_scenes import camera, make_samples
from training.grounding_data import (GroundingAugment, GroundingTorchDataset, augment_sample, resize_uv,
                                     resolve_depth_mode)
from training.grounding_model import GroundingModelConfig, TwoStreamGroundingNet
from training.image_encoders import IMAGENET_MEAN, IMAGENET_STD



@pytest.mark.parametrize("seed", range(12))
def test_affine_augmentation_moves_keypoint_with_image(seed):
    rgb = np.full((64, 80, 3), 40, np.uint8)
    u, v = 30, 25
    rgb[v - 1:v + 2, u - 1:u + 2] = 255
    aug = GroundingAugment(rotation_deg=15, scale=(0.85, 1.15), translate_frac=0.1)
    out, _, (u2, v2) = augment_sample(rgb, None, (float(u), float(v)), np.random.default_rng(seed), aug)
    gray = out.astype(np.float32).mean(axis=2)
    ii, jj = np.nonzero(gray >= gray.max() - 1e-3)
    bright_u, bright_v = jj.mean(), ii.mean()
    assert abs(bright_u - u2) < 1.0 and abs(bright_v - v2) < 1.0
    assert 0 <= u2 < 80 and 0 <= v2 < 64


def test_items_carry_their_own_instruction(minilm_encoder, synthetic_dataset):
    samples = load_grounding(synthetic_dataset, "train")
    ds = GroundingTorchDataset(samples, minilm_encoder, (64, 80), mean=IMAGENET_MEAN, std=IMAGENET_STD,
                               depth_mode="rgbd")
    batch = next(iter(DataLoader(ds, batch_size=len(ds))))
    want = minilm_encoder.encode([s.instruction for s in samples])
    assert torch.allclose(batch["text"], want)
    assert len({s.instruction for s in samples}) > 1  # different instructions in one batch
    assert batch["rgb"].shape == (len(ds), 3, 64, 80) and batch["depth"].shape == (len(ds), 1, 64, 80)
    assert float(batch["depth"].max()) <= 1.0 and float(batch["depth"].min()) >= 0.0


def test_normalisation_follows_the_encoder(minilm_encoder, synthetic_dataset):
    s = load_grounding(synthetic_dataset, "train")[:1]
    mean, std = (0.5, 0.5, 0.5), (0.25, 0.25, 0.25)
    item = GroundingTorchDataset(s, minilm_encoder, (64, 80), mean=mean, std=std, depth_mode="off")[0]
    raw = torch.from_numpy(s[0].rgb).permute(2, 0, 1).float() / 255
    assert torch.allclose(item["rgb"], (raw - 0.5) / 0.25, atol=1e-6)


def test_resize_maps_keypoints_and_native_scale(minilm_encoder, synthetic_dataset):
    s = load_grounding(synthetic_dataset, "val")
    ds = GroundingTorchDataset(s, minilm_encoder, (32, 40), mean=IMAGENET_MEAN, std=IMAGENET_STD, depth_mode="rgbd")
    it = ds[0]
    assert it["rgb"].shape == (3, 32, 40) and torch.equal(it["native_scale"], torch.tensor([2.0, 2.0]))
    back = (it["uv"] + 0.5) * it["native_scale"] - 0.5
    assert torch.allclose(back.double(), torch.tensor([s[0].u, s[0].v], dtype=torch.float64), atol=1e-4)
    assert resize_uv(-0.5, -0.5, (80, 64), (40, 32)) == (-0.5, -0.5)  # image edges map to edges


def test_depth_modes_and_out_of_frame(minilm_encoder, synthetic_dataset):
    s = load_grounding(synthetic_dataset, "train")
    nodepth = [dataclasses.replace(x, depth_m=None) for x in s]
    assert resolve_depth_mode(s, "auto") == "rgbd" and resolve_depth_mode(nodepth, "auto") == "off"
    mixed = nodepth[:2] + s[2:] + [dataclasses.replace(s[0], in_frame=False)]
    ds = GroundingTorchDataset(mixed, minilm_encoder, (64, 80), mean=IMAGENET_MEAN, std=IMAGENET_STD,
                               depth_mode="rgbd")
    assert ds.zero_filled == 2 and ds.skipped == 1 and len(ds) == len(s)
    assert float(ds[0]["depth"].abs().max()) == 0.0 and float(ds[3]["depth"].max()) > 0


def test_augmentation_is_reproducible_per_epoch(minilm_encoder, synthetic_dataset):
    s = load_grounding(synthetic_dataset, "train")
    mk = lambda: GroundingTorchDataset(s, minilm_encoder, (64, 80), mean=IMAGENET_MEAN, std=IMAGENET_STD,  # noqa: E731
                                       depth_mode="rgbd", augment=GroundingAugment(), seed=3)
    a, b = mk(), mk()
    assert torch.equal(a[1]["rgb"], b[1]["rgb"]) and torch.equal(a[1]["uv"], b[1]["uv"])
    b.set_epoch(1)
    assert not torch.equal(a[1]["uv"], b[1]["uv"])


@pytest.mark.parametrize("depth_mode", ["rgbd", "off"])
def test_two_stream_net_shapes_and_language_changes_output(depth_mode):
    torch.manual_seed(0)
    net = TwoStreamGroundingNet(GroundingModelConfig(width=8, depth_mode=depth_mode, image_height=50, image_width=70)).eval()
    assert net.spatial.blocks[0][0][0].in_channels == (4 if depth_mode == "rgbd" else 3)
    x, d = torch.randn(1, 3, 50, 70), torch.rand(1, 1, 50, 70)
    t1, t2 = torch.randn(1, 384), torch.randn(1, 384)
    o1, o2 = net(x, d, t1), net(x, d, t2)
    assert o1.shape == (1, 50, 70)
    assert not torch.allclose(o1, o2)
