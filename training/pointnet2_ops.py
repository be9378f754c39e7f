"""PointNet++ index ops behind one interface: farthest point sampling, ball query, three-NN.

Back-ends (``backend=``):

* ``fast`` (CPU): ``fpsample.bucket_fps_kdline_sampling`` (QuickFPS; exact ``fps_sampling``
  below 1024 points) and ``scipy.spatial.cKDTree`` for ball query and three-NN — 5-50x
  faster than the torch loops on CPU (notes/ml_cpu.md §3).
* ``torch``: pure torch (loop FPS, chunked ``cdist`` + ``topk``); the reference and the GPU path.
* ``auto``: ``fast`` for CPU tensors, ``torch`` otherwise.

Semantics (both back-ends): FPS starts at index 0; ball query returns the ``nsample``
NEAREST points within ``radius`` sorted by distance, empty slots filled with the nearest
point (the CUDA op of the original code returns the first points in index order instead);
three-NN returns Euclidean distances. Indices are computed without gradients.
"""

from __future__ import annotations

import numpy as np
import torch

BACKENDS = ("auto", "fast", "torch")


def resolve_backend(backend: str, device: torch.device) -> str:
    if backend not in BACKENDS:
        raise ValueError(f"unknown point-op backend {backend!r}; expected one of {BACKENDS}")
    if backend == "auto":
        return "fast" if device.type == "cpu" else "torch"
    return backend


def index_points(points: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """points (B, N, C), idx (B, *S) long -> (B, *S, C)."""
    b = points.shape[0]
    flat = idx.reshape(b, -1)
    out = torch.gather(points, 1, flat[..., None].expand(-1, -1, points.shape[-1]))
    return out.reshape(*idx.shape, points.shape[-1])


def _np(x: torch.Tensor) -> np.ndarray:
    return np.ascontiguousarray(x.detach().cpu().numpy(), dtype=np.float32)


def _fps_numpy(pts: np.ndarray, npoint: int) -> np.ndarray:
    import fpsample

    n = len(pts)
    if npoint >= n:  # fewer points than centroids: take all, then cycle
        return np.resize(np.arange(n), npoint)
    if n >= 1024:
        h = 3 if n < 4096 else (5 if n < 16384 else 7)
        return np.asarray(fpsample.bucket_fps_kdline_sampling(pts, npoint, h=h, start_idx=0), dtype=np.int64)
    return np.asarray(fpsample.fps_sampling(pts, npoint, start_idx=0), dtype=np.int64)


def _fps_torch(xyz: torch.Tensor, npoint: int) -> torch.Tensor:
    b, n, _ = xyz.shape
    if npoint >= n:
        return torch.arange(npoint, device=xyz.device).remainder(n).expand(b, -1).contiguous()
    idx = torch.zeros(b, npoint, dtype=torch.long, device=xyz.device)
    dist = torch.full((b, n), float("inf"), device=xyz.device, dtype=xyz.dtype)
    far = torch.zeros(b, dtype=torch.long, device=xyz.device)
    ar = torch.arange(b, device=xyz.device)
    for i in range(npoint):
        idx[:, i] = far
        c = xyz[ar, far][:, None, :]
        dist = torch.minimum(dist, ((xyz - c) ** 2).sum(-1))
        far = dist.argmax(-1)
    return idx


@torch.no_grad()
def furthest_point_sample(xyz: torch.Tensor, npoint: int, backend: str = "auto") -> torch.Tensor:
    """xyz (B, N, 3) -> (B, npoint) long indices of a farthest-point subset."""
    if resolve_backend(backend, xyz.device) == "torch":
        return _fps_torch(xyz, npoint)
    out = np.stack([_fps_numpy(p, npoint) for p in _np(xyz)])
    return torch.from_numpy(out).to(xyz.device)


def _ball_torch(xyz: torch.Tensor, centroids: torch.Tensor, radius: float, nsample: int, chunk: int = 1024):
    b, n, _ = xyz.shape
    k = min(nsample, n)
    outs = []
    for s in range(0, centroids.shape[1], chunk):
        d = torch.cdist(centroids[:, s:s + chunk], xyz)  # (B, S', N)
        dk, ik = torch.topk(d, k, dim=-1, largest=False, sorted=True)
        ik = torch.where(dk <= radius, ik, ik[..., :1])
        outs.append(ik)
    idx = torch.cat(outs, dim=1)
    if k < nsample:
        idx = torch.cat([idx, idx[..., :1].expand(-1, -1, nsample - k)], dim=-1)
    return idx


def _ball_numpy(pts: np.ndarray, cents: np.ndarray, radius: float, nsample: int) -> np.ndarray:
    from scipy.spatial import cKDTree

    tree = cKDTree(pts)
    n = len(pts)
    k = min(nsample, n)
    d, i = tree.query(cents, k=k, distance_upper_bound=radius)
    if k == 1:
        d, i = d[:, None], i[:, None]
    nearest = i[:, :1].copy()
    lonely = nearest[:, 0] >= n  # no neighbour at all within the radius (centroid not a cloud point)
    if lonely.any():
        nearest[lonely, 0] = tree.query(cents[lonely], k=1)[1]
    i = np.where(i >= n, nearest, i)
    if k < nsample:
        i = np.concatenate([i, np.repeat(i[:, :1], nsample - k, axis=1)], axis=1)
    return i.astype(np.int64)


@torch.no_grad()
def ball_query(xyz: torch.Tensor, centroids: torch.Tensor, radius: float, nsample: int,
               backend: str = "auto") -> torch.Tensor:
    """xyz (B, N, 3), centroids (B, S, 3) -> (B, S, nsample) long neighbour indices into xyz."""
    if resolve_backend(backend, xyz.device) == "torch":
        return _ball_torch(xyz, centroids, radius, nsample)
    out = np.stack([_ball_numpy(p, c, radius, nsample) for p, c in zip(_np(xyz), _np(centroids))])
    return torch.from_numpy(out).to(xyz.device)


@torch.no_grad()
def three_nn(unknown: torch.Tensor, known: torch.Tensor, backend: str = "auto") -> tuple[torch.Tensor, torch.Tensor]:
    """unknown (B, n, 3), known (B, m, 3) -> (dist (B, n, 3), idx (B, n, 3)) of the 3 nearest
    known points (repeated when m < 3)."""
    m = known.shape[1]
    k = min(3, m)
    if resolve_backend(backend, unknown.device) == "torch":
        d, i = torch.topk(torch.cdist(unknown, known), k, dim=-1, largest=False, sorted=True)
    else:
        from scipy.spatial import cKDTree

        ds, is_ = [], []
        for u, kn in zip(_np(unknown), _np(known)):
            d1, i1 = cKDTree(kn).query(u, k=k)
            if k == 1:
                d1, i1 = d1[:, None], i1[:, None]
            ds.append(d1)
            is_.append(i1)
        d = torch.from_numpy(np.stack(ds).astype(np.float32)).to(unknown.device)
        i = torch.from_numpy(np.stack(is_).astype(np.int64)).to(unknown.device)
    if k < 3:
        d = torch.cat([d, d[..., :1].expand(-1, -1, 3 - k)], dim=-1)
        i = torch.cat([i, i[..., :1].expand(-1, -1, 3 - k)], dim=-1)
    return d, i


def interpolation_weights(dist: torch.Tensor) -> torch.Tensor:
    """Inverse-distance weights (B, n, 3) summing to 1, as PointNet++'s feature propagation."""
    w = 1.0 / (dist + 1e-8)
    return w / w.sum(dim=-1, keepdim=True)
