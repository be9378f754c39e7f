"""Gaussian heatmap targets and keypoint decoding (pure torch, no I/O).

Pixel convention as :mod:`kite_data.geometry`: the centre of ``heatmap[i, j]`` is the
keypoint ``(u, v) = (j, i)``, so a target centred on ``(u, v)`` peaks at row ``round(v)``,
column ``round(u)``. All functions are batched over a leading dimension.
"""

from __future__ import annotations

import torch

PCK_THRESHOLDS_PX = (5.0, 10.0, 20.0)


def gaussian_targets(uv: torch.Tensor, height: int, width: int, sigma_px: float) -> torch.Tensor:
    """(B, 2) keypoints (u, v) -> (B, H, W) float32 targets ``exp(-d² / 2σ²)`` (peak 1)."""
    if sigma_px <= 0:
        raise ValueError(f"sigma_px must be > 0, got {sigma_px}")
    uv = uv.to(torch.float32)
    cols = torch.arange(width, dtype=torch.float32, device=uv.device)
    rows = torch.arange(height, dtype=torch.float32, device=uv.device)
    du = (cols[None, :] - uv[:, 0:1]) ** 2  # (B, W)
    dv = (rows[None, :] - uv[:, 1:2]) ** 2  # (B, H)
    # Separable: exp(-(du+dv)/2s²) = exp(-dv/2s²)ᵀ exp(-du/2s²).
    s2 = 2.0 * sigma_px * sigma_px
    return torch.exp(-dv / s2)[:, :, None] * torch.exp(-du / s2)[:, None, :]


def decode_argmax(logits: torch.Tensor) -> torch.Tensor:
    """(B, H, W) heatmap (logits or probabilities) -> (B, 2) float (u, v) of the maximum."""
    b, h, w = logits.shape
    flat = logits.reshape(b, -1).argmax(dim=1)
    v = torch.div(flat, w, rounding_mode="floor")
    u = flat - v * w
    return torch.stack([u, v], dim=1).to(torch.float32)


def decode_soft_argmax(logits: torch.Tensor, *, window_px: int = 7, temperature: float = 1.0) -> torch.Tensor:
    """(B, H, W) logits -> (B, 2) sub-pixel (u, v): softmax-weighted mean of pixel centres in a
    ``(2·window+1)²`` window around the argmax.

    A global soft-argmax over a BCE heatmap is pulled towards the image centre by the many
    low-probability pixels (and by a second peak), so the expectation is restricted to the
    neighbourhood of the mode; ``window_px <= 0`` gives the global version.
    """
    b, h, w = logits.shape
    x = logits.to(torch.float32) / temperature
    if window_px > 0:
        peak = decode_argmax(logits).long()
        cols = torch.arange(w, device=logits.device)
        rows = torch.arange(h, device=logits.device)
        inside = ((cols[None, None, :] - peak[:, 0, None, None]).abs() <= window_px) & \
                 ((rows[None, :, None] - peak[:, 1, None, None]).abs() <= window_px)
        x = x.masked_fill(~inside, float("-inf"))
    p = torch.softmax(x.reshape(b, -1), dim=1).reshape(b, h, w)
    cols = torch.arange(w, dtype=torch.float32, device=logits.device)
    rows = torch.arange(h, dtype=torch.float32, device=logits.device)
    u = (p.sum(dim=1) * cols[None, :]).sum(dim=1)
    v = (p.sum(dim=2) * rows[None, :]).sum(dim=1)
    return torch.stack([u, v], dim=1)


def pixel_errors(pred_uv: torch.Tensor, true_uv: torch.Tensor) -> torch.Tensor:
    """(B, 2), (B, 2) -> (B,) Euclidean pixel distances."""
    return torch.linalg.vector_norm(pred_uv.to(torch.float64) - true_uv.to(torch.float64), dim=1)


def pixel_error_summary(errors: torch.Tensor, thresholds=PCK_THRESHOLDS_PX) -> dict[str, float]:
    """Median / mean pixel error and PCK@t (fraction of errors <= t px) for each threshold."""
    e = errors.to(torch.float64).reshape(-1)
    if e.numel() == 0:
        raise ValueError("no errors to summarise (empty evaluation set)")
    out = {"px_err_median": float(torch.quantile(e, 0.5)), "px_err_mean": float(e.mean()), "n": int(e.numel())}
    for t in thresholds:
        out[f"pck@{int(t)}"] = float((e <= t).to(torch.float64).mean())
    return out
