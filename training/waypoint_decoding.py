"""Per-point targets, losses and decoding for the PointNet++ waypoint policy (pure torch/numpy).

* Targets: a point gets class k (1..K) when waypoint k is its nearest waypoint and lies within
  ``label_radius_m``; class 0 otherwise. Every waypoint keeps at least ``min_positives`` points
  (its nearest ones), so a waypoint inside an object (a grasp centre) still has votes.
* Loss: class-balanced cross-entropy (background and waypoint points weigh half each, since
  positives are a few percent of the cloud) + L1 offset + rotation loss, the pose terms only on
  the ground-truth positives of each waypoint, as in the paper.
* Rotations: quaternions are xyzw; ``q`` and ``-q`` are the same rotation, so the quaternion
  loss is sign-invariant (``1 - |<q̂, q>|``, the paper's loss made symmetric); the 6D
  representation (first two columns of R, Zhou et al. 2019) has no such ambiguity at all.
* Decoding: per waypoint, the ``top_m`` most confident points (those at least half as
  confident as the best) vote: position = confidence-weighted mean of (point + offset),
  rotation = weighted quaternion eigen-average.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

# --- rotation representations --------------------------------------------------------------


def quat_to_matrix_t(q: torch.Tensor) -> torch.Tensor:
    """(..., 4) xyzw -> (..., 3, 3); normalises first."""
    q = F.normalize(q, dim=-1)
    x, y, z, w = q.unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
    ], dim=-1).reshape(*q.shape[:-1], 3, 3)


def matrix_to_rot6d(R: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> (..., 6): the first two columns."""
    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)


def rot6d_to_matrix(x: torch.Tensor) -> torch.Tensor:
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt on the two 3-vectors."""
    a, b = x[..., :3], x[..., 3:]
    c1 = F.normalize(a, dim=-1)
    c2 = F.normalize(b - (c1 * b).sum(-1, keepdim=True) * c1, dim=-1)
    c3 = torch.cross(c1, c2, dim=-1)
    return torch.stack([c1, c2, c3], dim=-1)


def quat_sign_invariant_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(..., 4) raw prediction, (..., 4) unit target -> (...,) ``1 - |<q̂/|q̂|, q>|`` in [0, 1]."""
    return 1.0 - (F.normalize(pred, dim=-1) * F.normalize(target, dim=-1)).sum(-1).abs()


def rot6d_loss(pred: torch.Tensor, target_quat: torch.Tensor) -> torch.Tensor:
    """(..., 6) raw prediction vs (..., 4) target quaternion -> (...,) mean squared matrix error."""
    return ((rot6d_to_matrix(pred) - quat_to_matrix_t(target_quat)) ** 2).mean(dim=(-1, -2))


def flip_about_local_z(q: torch.Tensor) -> torch.Tensor:
    """(..., 4) xyzw ``q ⊗ Rz(π)``: the same parallel-jaw grasp with the fingers swapped."""
    x, y, z, w = q.unbind(-1)
    return torch.stack([y, -x, w, -z], dim=-1)


def rotation_loss(pred: torch.Tensor, target_quat: torch.Tensor, rotation: str, symmetric: bool = False) -> torch.Tensor:
    """Per-element rotation loss; ``symmetric`` takes the better of the target and its
    180° turn about the gripper's approach (local z) axis."""
    if symmetric:
        return torch.minimum(rotation_loss(pred, target_quat, rotation),
                             rotation_loss(pred, flip_about_local_z(target_quat), rotation))
    if rotation == "quat":
        return quat_sign_invariant_loss(pred, target_quat)
    if rotation == "6d":
        return rot6d_loss(pred, target_quat)
    raise ValueError(f"unknown rotation representation {rotation!r}")


def predictions_to_quats(pred: torch.Tensor, rotation: str) -> np.ndarray:
    """(M, R) raw head outputs -> (M, 4) unit xyzw quaternions (float64)."""
    from kite_data.geometry import matrix_to_quat

    if rotation == "quat":
        return F.normalize(pred.detach().to(torch.float64), dim=-1).cpu().numpy()
    mats = rot6d_to_matrix(pred.detach().to(torch.float64)).cpu().numpy()
    return np.stack([matrix_to_quat(m) for m in mats]) if len(mats) else np.zeros((0, 4))


def average_quaternions(quats: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Weighted rotation mean (Markley et al. 2007): the principal eigenvector of
    ``Σ w q qᵀ``. Invariant to the sign of each input; returns a unit xyzw with w >= 0."""
    q = np.asarray(quats, dtype=np.float64).reshape(-1, 4)
    if len(q) == 0:
        raise ValueError("cannot average zero quaternions")
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w = np.ones(len(q)) if weights is None else np.asarray(weights, dtype=np.float64).reshape(-1)
    A = (q * w[:, None]).T @ q
    vals, vecs = np.linalg.eigh(A)
    out = vecs[:, int(np.argmax(vals))]
    return -out if out[3] < 0 else out


# --- targets, loss, decoding ----------------------------------------------------------------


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
                  weights: LossWeights = LossWeights(), offset_scale: float = 1.0, symmetric_grasp: bool = False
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
        l_rot = l_rot + rotation_loss(rots[:, :, k, :][m], tq, rotation, symmetric_grasp).mean()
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
