"""Image encoders for the grounding network's semantic stream, behind one interface.

* :class:`SmallResNetEncoder` — the default: a trainable ResNet-18-style trunk (BasicBlocks,
  stride 16), sized by ``width``; right for CPU training from scratch.
* :class:`CLIPVisionEncoder` — the vision tower of a ``transformers.CLIPModel`` from a local
  directory, frozen as in CLIPort; patch tokens are reshaped to a (B, C, H/p, W/p) map and the
  position embedding is interpolated, so any image size that is a multiple of the patch works.

Every encoder states the RGB normalisation it expects (``mean``/``std`` over [0, 1] RGB);
the dataset and the predictor both apply :func:`normalize_rgb` with those values, so CLIP
gets CLIP statistics.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import torch
from torch import nn

log = logging.getLogger(__name__)

IMAGE_ENCODERS = ("resnet", "clip")
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)  # OpenAI CLIP preprocessing
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)


def normalize_rgb(rgb01: torch.Tensor, mean, std) -> torch.Tensor:
    """(..., 3, H, W) RGB in [0, 1] -> (x - mean) / std per channel."""
    m = torch.as_tensor(mean, dtype=rgb01.dtype, device=rgb01.device).view(3, 1, 1)
    s = torch.as_tensor(std, dtype=rgb01.dtype, device=rgb01.device).view(3, 1, 1)
    return (rgb01 - m) / s


def conv_bn_relu(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class BasicBlock(nn.Module):
    """ResNet basic block (two 3x3 convs + identity/projection shortcut)."""

    def __init__(self, cin: int, cout: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.short = None
        if stride != 1 or cin != cout:
            self.short = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return torch.relu(y + (x if self.short is None else self.short(x)))


class SmallResNetEncoder(nn.Module):
    """Trainable trunk: stem (stride 2) + 3 stages of BasicBlocks (stride 16), 8·width channels."""

    name = "resnet"
    trainable = True
    mean, std = IMAGENET_MEAN, IMAGENET_STD

    def __init__(self, width: int = 32):
        super().__init__()
        w = width
        self.stem = nn.Sequential(conv_bn_relu(3, w, 2), BasicBlock(w, w))
        self.stages = nn.Sequential(BasicBlock(w, 2 * w, 2), BasicBlock(2 * w, 4 * w, 2), BasicBlock(4 * w, 8 * w, 2))
        self.out_channels = 8 * w
        self.stride = 16

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.stages(self.stem(x))


def read_clip_normalization(clip_dir: str | Path) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """image_mean / image_std from the checkpoint's ``preprocessor_config.json``, else OpenAI's."""
    p = Path(clip_dir) / "preprocessor_config.json"
    if p.exists():
        try:
            cfg = json.loads(p.read_text())
            return tuple(float(x) for x in cfg["image_mean"]), tuple(float(x) for x in cfg["image_std"])
        except (KeyError, ValueError, TypeError) as e:
            log.warning("%s: unusable image_mean/image_std (%s); using OpenAI CLIP values", p, e)
    return CLIP_MEAN, CLIP_STD


class CLIPVisionEncoder(nn.Module):
    """Patch-token feature map of a local CLIP vision tower (ViT). Frozen unless ``finetune``."""

    name = "clip"

    def __init__(self, clip_dir: str | Path, finetune: bool = False):
        super().__init__()
        from training.text_encoders import load_clip_model

        clip = load_clip_model(clip_dir)
        self.vision = clip.vision_model
        cfg = clip.config.vision_config
        self.out_channels = int(cfg.hidden_size)
        self.stride = int(cfg.patch_size)
        self.trainable = finetune
        self.mean, self.std = read_clip_normalization(clip_dir)
        self.vision.requires_grad_(finetune)
        if not finetune:
            self.vision.eval()

    def train(self, mode: bool = True):
        super().train(mode)
        if not self.trainable:
            self.vision.eval()  # frozen tower: keep its dropout/LN behaviour fixed
        return self

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, _, h, w = x.shape
        if h % self.stride or w % self.stride:
            raise ValueError(f"CLIP input {h}x{w} is not a multiple of the patch size {self.stride}")
        with torch.set_grad_enabled(self.trainable and torch.is_grad_enabled()):
            out = self.vision(pixel_values=x, interpolate_pos_encoding=True)
        tokens = out.last_hidden_state[:, 1:, :]  # drop CLS
        return tokens.transpose(1, 2).reshape(b, self.out_channels, h // self.stride, w // self.stride)


def build_image_encoder(kind: str = "resnet", *, width: int = 32, clip_dir: str | Path | None = None,
                        finetune: bool = False) -> nn.Module:
    if kind == "resnet":
        return SmallResNetEncoder(width)
    if kind == "clip":
        if clip_dir is None:
            raise ValueError("image encoder 'clip' needs a local CLIP checkpoint directory (--clip-dir)")
        return CLIPVisionEncoder(clip_dir, finetune=finetune)
    raise ValueError(f"unknown image encoder {kind!r}; expected one of {IMAGE_ENCODERS}")
