"""CLIPort-style two-stream grounding network: (RGB[-D], instruction) -> keypoint heatmap.

* Semantic stream: an image encoder on RGB (:mod:`training.image_encoders`: a trainable
  ResNet trunk by default, or a frozen CLIP vision tower) followed by a decoder that
  upsamples back to full resolution in ``log2(stride)`` stages.
* Language: the sentence embedding (MiniLM or CLIP text, precomputed and cached) is fused
  multiplicatively into every decoder stage through ``Linear(text_dim -> C)``, as CLIPort does.
* Spatial stream: a small conv encoder over RGB-D (or RGB only when ``depth_mode="off"``, for
  datasets without depth) whose features at every scale are added laterally into the decoder.
* Output: one logit per input pixel (full resolution), trained with BCE against a Gaussian.

Inputs are padded to a multiple of the encoder stride and the logits cropped back, so any
image size works.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import torch
import torch.nn.functional as F
from torch import nn

from training.image_encoders import build_image_encoder, conv_bn_relu

DEPTH_MODES = ("rgbd", "off")


@dataclass(frozen=True)
class GroundingModelConfig:
    """Everything needed to rebuild the network (saved as JSON in every checkpoint).

    depth_mode: ``rgbd`` feeds depth (metres / depth_max_m, clipped to [0, 1], missing = 0) to
    the spatial stream; ``off`` feeds it RGB only (datasets with no depth, e.g. imported KITE).
    image_height/width: the resolution the network is trained at (inputs are resized to it).
    """

    image_encoder: str = "resnet"
    text_encoder: str = "minilm"
    clip_dir: str | None = None
    width: int = 32
    text_dim: int = 384
    depth_mode: str = "rgbd"
    depth_max_m: float = 3.0
    image_height: int = 120
    image_width: int = 160
    sigma_px: float = 4.0

    def __post_init__(self) -> None:
        if self.depth_mode not in DEPTH_MODES:
            raise ValueError(f"depth_mode must be one of {DEPTH_MODES}, got {self.depth_mode!r}")
        if self.width < 4 or self.image_height < 8 or self.image_width < 8:
            raise ValueError(f"grounding model too small: width={self.width} "
                             f"size={self.image_height}x{self.image_width}")

    def to_dict(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict) -> "GroundingModelConfig":
        known = {f.name for f in fields(GroundingModelConfig)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown grounding model config keys: {sorted(unknown)}")
        return GroundingModelConfig(**d)


class SpatialStream(nn.Module):
    """Conv encoder over RGB(-D) returning features at strides 1, 2, 4, ..., ``stride``."""

    def __init__(self, in_ch: int, width: int, levels: int):
        super().__init__()
        self.channels = [max(8, width // 2)] + [width * min(2 ** (j - 1), 4) for j in range(1, levels + 1)]
        blocks = [nn.Sequential(conv_bn_relu(in_ch, self.channels[0]), conv_bn_relu(self.channels[0], self.channels[0]))]
        for j in range(1, levels + 1):
            blocks.append(nn.Sequential(conv_bn_relu(self.channels[j - 1], self.channels[j], 2),
                                        conv_bn_relu(self.channels[j], self.channels[j])))
        self.blocks = nn.ModuleList(blocks)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        feats = []
        for blk in self.blocks:
            x = blk(x)
            feats.append(x)
        return feats  # feats[j] at stride 2**j


class TwoStreamGroundingNet(nn.Module):
    """forward(rgb_norm (B,3,H,W), depth01 (B,1,H,W) | None, text_emb (B,D)) -> logits (B,H,W)."""

    def __init__(self, cfg: GroundingModelConfig):
        super().__init__()
        self.cfg = cfg
        w = cfg.width
        self.encoder = build_image_encoder(cfg.image_encoder, width=w, clip_dir=cfg.clip_dir)
        self.stride = int(self.encoder.stride)
        levels = int(round(math.log2(self.stride)))
        if 2 ** levels != self.stride:
            raise ValueError(f"encoder stride {self.stride} is not a power of two")
        self.spatial = SpatialStream(4 if cfg.depth_mode == "rgbd" else 3, w, levels)
        dec = [max(w, 8 * w >> i) for i in range(levels)]  # channels at strides stride, stride/2, ...
        self.dec_convs = nn.ModuleList()
        self.lang = nn.ModuleList()
        self.laterals = nn.ModuleList()
        cin = self.encoder.out_channels
        for i, c in enumerate(dec):
            self.dec_convs.append(conv_bn_relu(cin, c))
            self.lang.append(nn.Linear(cfg.text_dim, c))
            # after the x2 upsample the map is at stride 2**(levels-1-i): add that spatial feature
            self.laterals.append(nn.Conv2d(self.spatial.channels[levels - 1 - i], c, 1))
            cin = c
        self.head = nn.Sequential(conv_bn_relu(cin, cin), nn.Conv2d(cin, 1, 1))
        # Start from the prior "keypoint is rare" (sigmoid(-4) ~ 2%): otherwise the first
        # hundreds of steps only learn to push every pixel's logit down.
        nn.init.constant_(self.head[1].bias, -4.0)

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor | None, text: torch.Tensor) -> torch.Tensor:
        b, _, h, w = rgb.shape
        ph, pw = (-h) % self.stride, (-w) % self.stride
        if self.cfg.depth_mode == "rgbd":
            d = depth if depth is not None else rgb.new_zeros(b, 1, h, w)
            sp_in = torch.cat([rgb, d], dim=1)
        else:
            sp_in = rgb
        if ph or pw:
            rgb = F.pad(rgb, (0, pw, 0, ph))
            sp_in = F.pad(sp_in, (0, pw, 0, ph))
        lateral = self.spatial(sp_in)
        x = self.encoder(rgb)
        levels = len(self.dec_convs)
        for i in range(levels):
            x = self.dec_convs[i](x)
            x = x * self.lang[i](text)[:, :, None, None]  # multiplicative language fusion
            x = F.interpolate(x, scale_factor=2.0, mode="bilinear", align_corners=False)
            x = x + self.laterals[i](lateral[levels - 1 - i])
        return self.head(x)[:, 0, :h, :w]


def grounding_loss(logits: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """Mean per-pixel BCE-with-logits against (B, H, W) Gaussian targets in [0, 1]."""
    return F.binary_cross_entropy_with_logits(logits, targets)
