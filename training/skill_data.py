"""Torch dataset over skill demos (:func:`kite_data.dataset_io.iter_skill`).

The keypoint mask is built at training time from the stored grounding-camera depth,
calibration and keypoint with :func:`kite_data.keypoints.keypoint_mask` — the same function
the robot calls with the PREDICTED keypoint at inference — so training can jitter the
keypoint (``keypoint_noise_px``) to make the policy robust to grounding errors. Each training
item is a random subset of ``num_points`` points (augmentation and speed); evaluation uses the
full stored cloud. Randomness comes from an RNG seeded by (seed, epoch, index).
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass
from typing import Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from kite_data.dataset_io import SkillSample
from kite_data.keypoints import keypoint_mask
from training.waypoint_decoding import point_labels

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SkillDataConfig:
    """num_points: training subset size (0 = the full cloud); mask_radius_px / match_m: the
    keypoint region (paper's R); label_radius_m: points this close to a waypoint are its class."""

    num_points: int = 4096
    mask_radius_px: float = 10.0
    match_m: float = 0.01
    keypoint_noise_px: float = 3.0
    label_radius_m: float = 0.05
    min_positives: int = 8

    def to_dict(self) -> dict:
        return asdict(self)


def make_point_inputs(points_xyz: np.ndarray, points_rgb: np.ndarray, mask: np.ndarray, xyz_scale: float
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World cloud -> (xyz_n (N,3) float32, feats (N,7) float32 [xyz_n, rgb/255, mask], centre (3,)).

    The frame is centred on the keypoint region (the masked points; the whole cloud when the
    mask is empty) and divided by ``xyz_scale``, so radii stay metric for scale 1 and the
    policy is translation-invariant around the keypoint."""
    xyz = np.asarray(points_xyz, dtype=np.float64).reshape(-1, 3)
    rgb = np.asarray(points_rgb).reshape(-1, 3)
    m = np.asarray(mask, dtype=bool).reshape(-1)
    if not (len(xyz) == len(rgb) == len(m)):
        raise ValueError(f"points_xyz {xyz.shape}, points_rgb {rgb.shape} and mask {m.shape} differ in length")
    centre = xyz[m].mean(axis=0) if m.any() else xyz.mean(axis=0)
    xyz_n = ((xyz - centre) / xyz_scale).astype(np.float32)
    rgb01 = (rgb.astype(np.float32) / 255.0) if rgb.dtype == np.uint8 else rgb.astype(np.float32)
    feats = np.concatenate([xyz_n, rgb01, m[:, None].astype(np.float32)], axis=1)
    return xyz_n, feats, centre


class SkillTorchDataset(Dataset):
    """Items: xyz (n,3), feats (n,7), labels (n,), wp_pos (K,3) normalised, wp_quat (K,4),
    centre (3,) world metres, index. Demos with the wrong waypoint count are skipped (logged)."""

    def __init__(self, samples: Sequence[SkillSample], num_waypoints: int, cfg: SkillDataConfig, *,
                 xyz_scale: float = 1.0, train: bool = True, seed: int = 0):
        self.cfg, self.k, self.xyz_scale, self.train = cfg, int(num_waypoints), float(xyz_scale), train
        self.seed, self.epoch = int(seed), 0
        self.samples = []
        for s in samples:
            if s.waypoint_positions.shape != (self.k, 3):
                log.warning("skipping %s: %d waypoints, skill expects %d", s.sample_id,
                            len(s.waypoint_positions), self.k)
                continue
            if len(s.points_xyz) == 0:
                log.warning("skipping %s: empty point cloud", s.sample_id)
                continue
            self.samples.append(s)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.samples)

    def mask_for(self, s: SkillSample, u: float, v: float) -> np.ndarray:
        return keypoint_mask(s.points_xyz, s.depth_m, s.calibration, u, v,
                             radius_px=self.cfg.mask_radius_px, match_m=self.cfg.match_m)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        s = self.samples[i]
        rng = np.random.default_rng([self.seed, self.epoch, i])
        u, v = float(s.u), float(s.v)
        if self.train and self.cfg.keypoint_noise_px > 0:
            du, dv = rng.normal(0.0, self.cfg.keypoint_noise_px, size=2)
            u, v = u + du, v + dv
        mask = self.mask_for(s, u, v)
        n = len(s.points_xyz)
        want = self.cfg.num_points if (self.train and self.cfg.num_points > 0) else n
        if want < n:
            sel = np.sort(rng.choice(n, size=want, replace=False))
        elif want > n:
            sel = np.concatenate([np.arange(n), rng.choice(n, size=want - n, replace=True)])
        else:
            sel = np.arange(n)
        xyz_n, feats, centre = make_point_inputs(s.points_xyz[sel], s.points_rgb[sel], mask[sel], self.xyz_scale)
        wp = ((s.waypoint_positions - centre) / self.xyz_scale).astype(np.float32)
        labels = point_labels(xyz_n, wp, self.cfg.label_radius_m / self.xyz_scale, self.cfg.min_positives)
        return {"xyz": torch.from_numpy(xyz_n), "feats": torch.from_numpy(feats),
                "labels": torch.from_numpy(labels), "wp_pos": torch.from_numpy(wp),
                "wp_quat": torch.from_numpy(s.waypoint_quats.astype(np.float32)),
                "centre": torch.from_numpy(centre), "index": torch.tensor(i)}
