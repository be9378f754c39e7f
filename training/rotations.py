"""Rotation representations for the waypoint head (torch, differentiable) and averaging.

Quaternions are xyzw, as everywhere in KITE. ``q`` and ``-q`` are the same rotation, so the
quaternion loss is sign-invariant (``1 - |<q̂, q>|``, the paper's loss made symmetric); the 6D
representation (first two columns of R, Zhou et al. 2019) has no such ambiguity at all.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F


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


def rotation_loss(pred: torch.Tensor, target_quat: torch.Tensor, rotation: str) -> torch.Tensor:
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
