"""Text encoders (real offline MiniLM, a tiny random CLIP checkpoint directory), the
per-instruction cache, and the CLIP vision tower as the grounding net's semantic stream."""

from __future__ import annotations

import pytest
import torch

from training.grounding_model import GroundingModelConfig, TwoStreamGroundingNet
from training.image_encoders import CLIP_MEAN, CLIPVisionEncoder, read_clip_normalization
from training.text_encoders import CachedTextEncoder, CLIPTextEncoder, MiniLMTextEncoder, build_text_encoder


@pytest.fixture(scope="module")
def minilm(minilm_encoder):
    assert isinstance(minilm_encoder.encoder, MiniLMTextEncoder)
    return minilm_encoder.encoder


def test_minilm_is_pretrained_and_normalised(minilm):
    e = minilm.encode(["pick up the red block", "grasp the red cube", "the weather is nice today"])
    assert e.shape == (3, 384) and torch.allclose(e.norm(dim=1), torch.ones(3), atol=1e-5)
    sim = e @ e.T
    assert float(sim[0, 1]) > float(sim[0, 2]) + 0.2  # real weights: paraphrases are close


def test_cache_encodes_each_unique_instruction_once(minilm):
    enc = CachedTextEncoder(minilm)
    batch = ["open the top drawer", "pick up the lemon", "open the top drawer", "pick up the lemon"]
    out = enc.encode(batch)
    assert enc.misses == 2 and len(enc) == 2
    assert torch.equal(out[0], out[2]) and not torch.equal(out[0], out[1])
    enc.encode(["pick up the lemon"])
    assert enc.misses == 2
    assert torch.allclose(out[1], minilm.encode(["pick up the lemon"])[0], atol=1e-6)


def test_clip_text_encoder_from_local_dir(tiny_clip_dir):
    enc = build_text_encoder("clip", tiny_clip_dir)
    assert isinstance(enc.encoder, CLIPTextEncoder) and enc.dim == 24
    e = enc.encode(["pick up the red block", "open the drawer"])
    assert e.shape == (2, 24) and torch.allclose(e.norm(dim=1), torch.ones(2), atol=1e-5)
    assert not torch.allclose(e[0], e[1])
    with pytest.raises(ValueError, match="clip-dir"):
        build_text_encoder("clip", None)
    with pytest.raises(FileNotFoundError, match="config.json"):
        CLIPTextEncoder(tiny_clip_dir / "missing")


def test_clip_vision_stream_in_grounding_net(tiny_clip_dir):
    assert read_clip_normalization(tiny_clip_dir) == ((0.5, 0.5, 0.5), (0.25, 0.25, 0.25))
    assert read_clip_normalization(tiny_clip_dir / "nowhere") == (CLIP_MEAN, (0.26862954, 0.26130258, 0.27577711))
    cfg = GroundingModelConfig(image_encoder="clip", text_encoder="clip", clip_dir=str(tiny_clip_dir), width=8,
                               text_dim=24, image_height=60, image_width=80)
    net = TwoStreamGroundingNet(cfg)
    assert isinstance(net.encoder, CLIPVisionEncoder) and net.stride == 8
    frozen = [p for p in net.encoder.parameters()]
    assert frozen and not any(p.requires_grad for p in frozen)
    net.train()
    assert not net.encoder.vision.training  # frozen tower stays in eval mode
    out = net(torch.randn(2, 3, 60, 80), torch.rand(2, 1, 60, 80), torch.randn(2, 24))
    assert out.shape == (2, 60, 80)  # 60 is not a multiple of the patch: padded and cropped
    out.mean().backward()
    assert net.head[1].weight.grad is not None and all(p.grad is None for p in frozen)
