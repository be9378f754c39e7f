"""Per-point targets, losses and decoding for the PointNet++ waypoint policy (pure torch/numpy).

* Targets: a point gets class k (1..K) when waypoint k is its nearest waypoint and lies within
  ``label_radius_m``; class 0 otherwise. Every waypoint keeps at least ``min_positives`` points
  (its nearest ones), so a waypoint inside an object (a grasp centre) still has votes.
* Loss: class-balanced cross-entropy (background and waypoint points weigh half each, since
  positives are a few percent of the cloud) + L1 offset + rotation loss, the pose terms only on
  the ground-truth positives of each waypoint, as in the paper.
* Decoding: per waypoint, the ``top_m`` most confident points (those at least half as
  confident as the best) vote: position = confidence-weighted mean of (point + offset),
  rotation = weighted quaternion eigen-average.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from training.rotations import average_quaternions, predictions_to_quats, rotation_loss


def point_labels(xyz: np.ndarray, waypoints: np.ndarray, label_radius_m: float, min_positives: int = 8) -> np.ndarray:
    """(N, 3) points, (K, 3) waypoints (same frame/units) -> (N,) int64 labels in 0..K."""
    d = np.linalg.norm(xyz[:, None, :] - waypoints[None, :, :], axis=-1)  # (N, K)
    nearest = d.argmin(axis=1)
    labels = np.where(d[np.arange(len(xyz)), nearest] <= label_radius_m, nearest + 1, 0)
    for k in range(waypoints.shape[0]):
        if (labels == k + 1).sum() < min_positives:
            cand = np.argsort(d[:, k])[:min_positives]
            labels[cand[labels[cand] == 0]] = k + 1
    return labels.astype(np.int64)


@dataclass(frozen=True)
class LossWeights:
    cls: float = 1.0
    pos: float = 1.0
    rot: float = 1.0


def waypoint_loss(logits: torch.Tensor, offsets: torch.Tensor, rots: torch.Tensor, xyz: torch.Tensor,
                  labels: torch.Tensor, wp_pos: torch.Tensor, wp_quat: torch.Tensor, rotation: str,
                  weights: LossWeights = LossWeights(), offset_scale: float = 1.0
                  ) -> tuple[torch.Tensor, dict[str, float]]:
    """logits (B,N,K+1), offsets (B,N,K,3) in units of ``offset_scale``, rots (B,N,K,R),
    xyz (B,N,3), labels (B,N), wp_pos (B,K,3) in the network's normalised frame,
    wp_quat (B,K,4) -> (loss, parts). ``loss_pos`` is the L1 offset error in offset units."""
    ce = F.cross_entropy(logits.reshape(-1, logits.shape[-1]), labels.reshape(-1), reduction="none")
    pos_mask = labels.reshape(-1) > 0
    bg = ce[~pos_mask].mean() if (~pos_mask).any() else ce.new_zeros(())
    fg = ce[pos_mask].mean() if pos_mask.any() else ce.new_zeros(())
    l_cls = 0.5 * (bg + fg)
    k_total = offsets.shape[2]
    l_pos, l_rot = logits.new_zeros(()), logits.new_zeros(())
    for k in range(k_total):
        m = labels == k + 1  # (B, N)
        if not m.any():
            continue
        target_off = (wp_pos[:, None, k, :] - xyz)[m] / offset_scale  # (M, 3)
        l_pos = l_pos + (offsets[:, :, k, :][m] - target_off).abs().sum(-1).mean()
        tq = wp_quat[:, None, k, :].expand(-1, labels.shape[1], -1)[m]
        l_rot = l_rot + rotation_loss(rots[:, :, k, :][m], tq, rotation).mean()
    l_pos, l_rot = l_pos / k_total, l_rot / k_total
    total = weights.cls * l_cls + weights.pos * l_pos + weights.rot * l_rot
    parts = {"loss": total, "loss_cls": l_cls, "loss_pos": l_pos, "loss_rot": l_rot}
    return total, {k: float(v.detach()) for k, v in parts.items()}


@dataclass(frozen=True)
class DecodedWaypoints:
    """positions (K, 3) and quats_xyzw (K, 4) in the frame of the given xyz; confidences (K,)
    = mean class probability of the voting points."""

    positions: np.ndarray
    quats_xyzw: np.ndarray
    confidences: np.ndarray


@torch.no_grad()
def decode_waypoints(xyz: torch.Tensor, logits: torch.Tensor, offsets: torch.Tensor, rots: torch.Tensor,
                     rotation: str, top_m: int = 32, offset_scale: float = 1.0) -> DecodedWaypoints:
    """One cloud: xyz (N,3), logits (N,K+1), offsets (N,K,3) in units of ``offset_scale``,
    rots (N,K,R) -> waypoints in the frame of xyz."""
    probs = torch.softmax(logits.to(torch.float64), dim=-1)
    k_total = offsets.shape[1]
    pos, quats, conf = [], [], []
    for k in range(k_total):
        c = probs[:, k + 1]
        m = min(top_m, len(c))
        w, idx = torch.topk(c, m)
        # Pose heads are trained on positives only, so a point the net deems background must
        # not vote: keep the top points whose confidence is at least half the best one's.
        keep = w >= 0.5 * w[0]
        w, idx = w[keep], idx[keep]
        votes = xyz[idx].to(torch.float64) + offset_scale * offsets[idx, k].to(torch.float64)
        wn = w / w.sum().clamp(min=1e-12)
        pos.append((votes * wn[:, None]).sum(0).cpu().numpy())
        quats.append(average_quaternions(predictions_to_quats(rots[idx, k], rotation), wn.cpu().numpy()))
        conf.append(float(w.mean()))
    return DecodedWaypoints(np.stack(pos), np.stack(quats), np.asarray(conf))
