"""Ready-to-infer wrappers around trained networks: what ``robot/`` calls.

* :class:`GroundingPredictor` ``.predict(rgb, depth_m | None, instruction) -> GroundingPrediction``
  (``u, v`` at the input image's resolution, heatmap of probabilities of the same size).
* :class:`SkillPolicy` ``.predict(points_xyz, points_rgb, mask) -> WaypointPrediction``
  (K world-frame poses + confidences); ``.keypoint_mask(...)`` builds the mask from a
  (predicted) keypoint exactly as training did.

Build them with :func:`training.checkpoints.load_grounding_model` / ``load_skill_policy``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np
import torch

from kite_data.keypoints import keypoint_mask
from kite_data.records import CameraCalibration, Pose
from training.grounding_data import prepare_image, resize_uv, to_network_inputs
from training.heatmaps import decode_soft_argmax
from training.pointnet2_model import compute_sampling
from training.skill_data import make_point_inputs
from training.text_encoders import build_text_encoder
from training.waypoint_decoding import decode_waypoints


class GroundingPrediction(NamedTuple):
    """u, v: keypoint pixel (column, row) in the input image; heatmap (H, W) float32 in [0, 1]."""

    u: float
    v: float
    heatmap: np.ndarray


class GroundingPredictor:
    def __init__(self, model, cfg, *, device: str = "cpu", epoch: int = 0, manifest_hash: str = "",
                 text_encoder=None):
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.cfg, self.epoch, self.manifest_hash = cfg, epoch, manifest_hash
        if text_encoder is not None and (text_encoder.name != cfg.text_encoder or text_encoder.dim != cfg.text_dim):
            raise ValueError(f"text encoder {text_encoder.name!r} ({text_encoder.dim}-d) does not match the "
                             f"model's {cfg.text_encoder!r} ({cfg.text_dim}-d)")
        self.text = text_encoder or build_text_encoder(cfg.text_encoder, cfg.clip_dir)
        self.mean, self.std = model.encoder.mean, model.encoder.std

    @torch.no_grad()
    def predict(self, rgb: np.ndarray, depth_m: np.ndarray | None, instruction: str) -> GroundingPrediction:
        """rgb (H, W, 3) uint8; depth_m (H, W) float32 metres or None (zeros for an RGB-D model)."""
        size = (self.cfg.image_height, self.cfg.image_width)
        h0, w0 = rgb.shape[:2]
        small, d = prepare_image(rgb, depth_m if self.cfg.depth_mode == "rgbd" else None, size)
        x, dd = to_network_inputs(small, d, self.mean, self.std, self.cfg.depth_max_m)
        t = self.text.encode([instruction]).to(self.device)
        logits = self.model(x[None].to(self.device), dd[None].to(self.device), t)
        uv = decode_soft_argmax(logits)[0].cpu().numpy()
        u, v = resize_uv(float(uv[0]), float(uv[1]), (size[1], size[0]), (w0, h0))
        heat = torch.sigmoid(logits[0]).cpu().numpy().astype(np.float32)
        if heat.shape != (h0, w0):
            heat = cv2.resize(heat, (w0, h0), interpolation=cv2.INTER_LINEAR)
        return GroundingPrediction(u, v, heat)


@dataclass(frozen=True)
class WaypointPrediction:
    """K predicted waypoints in the world frame: positions (K, 3) m, quats_xyzw (K, 4),
    confidences (K,) in [0, 1] (mean class probability of the voting points)."""

    positions: np.ndarray
    quats_xyzw: np.ndarray
    confidences: np.ndarray

    @property
    def poses(self) -> list[Pose]:
        return [Pose(p, q) for p, q in zip(self.positions, self.quats_xyzw)]


class SkillPolicy:
    def __init__(self, model, cfg, data_cfg, *, skill: str = "", device: str = "cpu", top_m: int = 32,
                 epoch: int = 0, manifest_hash: str = ""):
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.cfg, self.data_cfg, self.skill, self.top_m = cfg, data_cfg, skill, top_m
        self.epoch, self.manifest_hash = epoch, manifest_hash

    @property
    def num_waypoints(self) -> int:
        return self.cfg.num_waypoints

    def keypoint_mask(self, points_xyz: np.ndarray, depth_m: np.ndarray, calib: CameraCalibration,
                      u: float, v: float) -> np.ndarray:
        """(N,) bool mask of the cloud near keypoint (u, v), with the training run's radius."""
        return keypoint_mask(points_xyz, depth_m, calib, u, v, radius_px=self.data_cfg.mask_radius_px,
                             match_m=self.data_cfg.match_m)

    @torch.no_grad()
    def predict(self, points_xyz: np.ndarray, points_rgb: np.ndarray, mask: np.ndarray) -> WaypointPrediction:
        """points_xyz (N, 3) world metres, points_rgb (N, 3) uint8, mask (N,) bool -> waypoints.
        Runs on the full cloud (no subsampling)."""
        xyz_n, feats, centre = make_point_inputs(points_xyz, points_rgb, mask, self.cfg.xyz_scale)
        xyz = torch.from_numpy(xyz_n)[None].to(self.device)
        f = torch.from_numpy(feats)[None].to(self.device)
        logits, off, rot = self.model(xyz, f, compute_sampling(xyz, self.cfg))
        dec = decode_waypoints(xyz[0], logits[0], off[0], rot[0], self.cfg.rotation, self.top_m, self.cfg.offset_scale)
        return WaypointPrediction(dec.positions * self.cfg.xyz_scale + centre, dec.quats_xyzw, dec.confidences)
