"""Torch dataset over grounding samples (:func:`kite_data.dataset_io.iter_grounding`).

Each item carries ITS OWN instruction embedding (the original KITE code applied one
instruction to a whole batch). Images are resized once to the model resolution and kept in
memory; online augmentation (colour jitter + a small affine warp) moves the keypoint with the
image, and is drawn from an RNG seeded by (seed, epoch, index), so runs are reproducible with
any number of loader workers. RGB is normalised with the image encoder's own statistics (CLIP
statistics for the CLIP encoder), and :func:`prepare_image` does exactly the same at inference.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Sequence

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from kite_data.dataset_io import GroundingSample
from training.image_encoders import normalize_rgb

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class GroundingAugment:
    """Online augmentation ranges; ``enabled=False`` for evaluation."""

    enabled: bool = True
    rotation_deg: float = 10.0
    scale: tuple[float, float] = (0.9, 1.1)
    translate_frac: float = 0.08
    brightness: float = 0.25
    contrast: float = 0.25
    saturation: float = 0.25
    margin_px: float = 2.0  # the moved keypoint must stay this far inside the image


def resize_uv(u: float, v: float, src_wh: tuple[int, int], dst_wh: tuple[int, int]) -> tuple[float, float]:
    """Map a pixel keypoint between resolutions (pixel centres at integers, edges at -0.5)."""
    return ((u + 0.5) * dst_wh[0] / src_wh[0] - 0.5, (v + 0.5) * dst_wh[1] / src_wh[1] - 0.5)


def resolve_depth_mode(samples: Sequence[GroundingSample], requested: str) -> str:
    """``auto`` -> ``rgbd`` when any sample has depth, else ``off`` (e.g. imported KITE data)."""
    if requested != "auto":
        return requested
    return "rgbd" if any(s.depth_m is not None for s in samples) else "off"


def prepare_image(rgb: np.ndarray, depth_m: np.ndarray | None, size_hw: tuple[int, int]
                  ) -> tuple[np.ndarray, np.ndarray | None]:
    """Resize (H0, W0, 3) uint8 RGB (area) and depth (nearest: never blends with invalid 0)."""
    h, w = size_hw
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    if rgb.shape[:2] != (h, w):
        rgb = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)
    if depth_m is not None and depth_m.shape[:2] != (h, w):
        depth_m = cv2.resize(depth_m.astype(np.float32), (w, h), interpolation=cv2.INTER_NEAREST)
    return rgb, depth_m


def to_network_inputs(rgb: np.ndarray, depth_m: np.ndarray | None, mean, std, depth_max_m: float
                      ) -> tuple[torch.Tensor, torch.Tensor]:
    """(H, W, 3) uint8 + (H, W) metres -> normalised (3, H, W) and (1, H, W) depth in [0, 1]."""
    x = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).to(torch.float32) / 255.0
    x = normalize_rgb(x, mean, std)
    if depth_m is None:
        d = torch.zeros(1, *rgb.shape[:2])
    else:
        dm = np.nan_to_num(depth_m.astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0)
        d = torch.from_numpy(np.clip(dm / depth_max_m, 0.0, 1.0))[None]
    return x, d


def _colour_jitter(rgb: np.ndarray, rng: np.random.Generator, aug: GroundingAugment) -> np.ndarray:
    x = rgb.astype(np.float32)
    x *= 1.0 + rng.uniform(-aug.brightness, aug.brightness)
    mean = x.mean()
    x = (x - mean) * (1.0 + rng.uniform(-aug.contrast, aug.contrast)) + mean
    gray = x.mean(axis=2, keepdims=True)
    x = gray + (x - gray) * (1.0 + rng.uniform(-aug.saturation, aug.saturation))
    return np.clip(x, 0, 255).astype(np.uint8)


def random_affine(size_hw: tuple[int, int], uv: tuple[float, float], rng: np.random.Generator,
                  aug: GroundingAugment, tries: int = 8) -> np.ndarray | None:
    """A 2x3 warp (rotation about the centre, scale, shift) keeping the keypoint in the image;
    None when no draw keeps it inside (then the sample is left unwarped)."""
    h, w = size_hw
    for _ in range(tries):
        m = cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), rng.uniform(-aug.rotation_deg, aug.rotation_deg),
                                    rng.uniform(*aug.scale))
        m[0, 2] += rng.uniform(-aug.translate_frac, aug.translate_frac) * w
        m[1, 2] += rng.uniform(-aug.translate_frac, aug.translate_frac) * h
        u2, v2 = m @ np.array([uv[0], uv[1], 1.0])
        if aug.margin_px <= u2 <= w - 1 - aug.margin_px and aug.margin_px <= v2 <= h - 1 - aug.margin_px:
            return m
    return None


def augment_sample(rgb: np.ndarray, depth_m: np.ndarray | None, uv: tuple[float, float],
                   rng: np.random.Generator, aug: GroundingAugment):
    """Colour jitter + affine warp; returns (rgb, depth, (u, v)) with the keypoint moved along.
    OpenCV warps use the same integer-pixel-centre convention as our (u, v)."""
    rgb = _colour_jitter(rgb, rng, aug)
    m = random_affine(rgb.shape[:2], uv, rng, aug)
    if m is None:
        return rgb, depth_m, uv
    h, w = rgb.shape[:2]
    rgb = cv2.warpAffine(rgb, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)
    if depth_m is not None:
        depth_m = cv2.warpAffine(depth_m, m, (w, h), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                                 borderValue=0.0)
    u2, v2 = m @ np.array([uv[0], uv[1], 1.0])
    return rgb, depth_m, (float(u2), float(v2))


class GroundingTorchDataset(Dataset):
    """Items: rgb (3,H,W) normalised, depth (1,H,W) in [0,1], text (D,) this sample's
    instruction embedding, uv (2,) keypoint at model resolution, native_scale (2,) factors to
    the dataset resolution, index. Samples whose keypoint is out of frame are skipped (logged)."""

    def __init__(self, samples: Sequence[GroundingSample], text_encoder, size_hw: tuple[int, int], *,
                 mean, std, depth_mode: str, depth_max_m: float = 3.0,
                 augment: GroundingAugment | None = None, seed: int = 0):
        self.size_hw = (int(size_hw[0]), int(size_hw[1]))
        self.mean, self.std, self.depth_mode, self.depth_max_m = mean, std, depth_mode, depth_max_m
        self.augment = augment or GroundingAugment(enabled=False)
        self.seed, self.epoch = int(seed), 0
        self.rgb, self.depth, self.uv, self.native_wh, self.instructions, self.sample_ids = [], [], [], [], [], []
        skipped, zero_filled = 0, 0
        h, w = self.size_hw
        for s in samples:
            if not (s.in_frame and math.isfinite(s.u) and math.isfinite(s.v)):
                skipped += 1
                continue
            native = (s.rgb.shape[1], s.rgb.shape[0])
            depth = s.depth_m if depth_mode == "rgbd" else None
            if depth_mode == "rgbd" and depth is None:
                zero_filled += 1
            rgb, depth = prepare_image(s.rgb, depth, self.size_hw)
            self.rgb.append(rgb)
            self.depth.append(depth)
            self.uv.append(resize_uv(s.u, s.v, native, (w, h)))
            self.native_wh.append(native)
            self.instructions.append(s.instruction)
            self.sample_ids.append(s.sample_id)
        if skipped:
            log.warning("skipped %d grounding samples whose keypoint is out of frame", skipped)
        if zero_filled:
            log.warning("%d samples have no depth: zero-filled for the RGB-D spatial stream", zero_filled)
        self.skipped, self.zero_filled = skipped, zero_filled
        unique = sorted(set(self.instructions))
        table = text_encoder.encode(unique) if unique else torch.zeros(0, text_encoder.dim)
        self._text = {t: table[i] for i, t in enumerate(unique)}

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.rgb)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        rgb, depth, uv = self.rgb[i], self.depth[i], self.uv[i]
        if self.augment.enabled:
            rng = np.random.default_rng([self.seed, self.epoch, i])
            rgb, depth, uv = augment_sample(rgb, depth, uv, rng, self.augment)
        x, d = to_network_inputs(rgb, depth, self.mean, self.std, self.depth_max_m)
        h, w = self.size_hw
        nw, nh = self.native_wh[i]
        return {"rgb": x, "depth": d, "text": self._text[self.instructions[i]],
                "uv": torch.tensor(uv, dtype=torch.float32),
                "native_scale": torch.tensor([nw / w, nh / h], dtype=torch.float32),
                "index": torch.tensor(i)}
