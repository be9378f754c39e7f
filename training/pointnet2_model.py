"""PointNet++ (single-scale grouping) segmentation network for the KITE waypoint policy.

Input per point: xyz normalised (minus the keypoint-region centroid, divided by
``xyz_scale``), rgb in [0, 1] and the keypoint mask (1 = inside the keypoint region).
Output per point: logits over K+1 classes (0 = background, k = near waypoint k), an offset
from the point to each waypoint (normalised units) and a rotation per waypoint (a raw
quaternion, or a 6D rotation when ``rotation="6d"``). Offsets are in units of
``offset_scale`` (normalised frame), so the regression targets are O(1).

Shared MLPs are channels-last ``nn.Linear`` + BatchNorm1d: on CPU they are about twice as
fast as the original code's 1x1 Conv2d (notes/ml_cpu.md §3). The index ops (FPS, ball query,
three-NN) depend on xyz only, so :func:`compute_sampling` can run them once, outside autograd
(or in a data-loader worker), and hand the indices to :meth:`PointNet2Seg.forward`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import torch
from torch import nn

from training.pointnet2_ops import (ball_query, furthest_point_sample, index_points, interpolation_weights,
                                    three_nn)

ROTATIONS = {"quat": 4, "6d": 6}
SA_WIDTHS = ((32, 32, 64), (64, 64, 128), (128, 128, 256), (256, 256, 512))
FP_WIDTHS = ((256, 256), (256, 256), (256, 128), (128, 128, 128))


@dataclass(frozen=True)
class PointNet2Config:
    """Network hyper-parameters (saved as JSON in checkpoints). ``width`` scales every MLP."""

    num_waypoints: int = 1
    npoints: tuple[int, ...] = (512, 128, 32, 8)
    radii: tuple[float, ...] = (0.05, 0.1, 0.2, 0.4)
    nsample: int = 32
    width: float = 1.0
    dropout: float = 0.3
    rotation: str = "quat"
    xyz_scale: float = 1.0
    offset_scale: float = 0.05  # offsets are predicted in units of this (O(1) regression targets)
    in_features: int = 7  # xyz (3) + rgb (3) + mask (1)

    def __post_init__(self) -> None:
        if self.rotation not in ROTATIONS:
            raise ValueError(f"rotation must be one of {sorted(ROTATIONS)}, got {self.rotation!r}")
        if len(self.npoints) != len(self.radii) or not self.npoints:
            raise ValueError(f"npoints {self.npoints} and radii {self.radii} must have the same length")
        if self.num_waypoints < 1:
            raise ValueError(f"num_waypoints must be >= 1, got {self.num_waypoints}")
        object.__setattr__(self, "npoints", tuple(int(n) for n in self.npoints))
        object.__setattr__(self, "radii", tuple(float(r) for r in self.radii))

    @property
    def rot_dim(self) -> int:
        return ROTATIONS[self.rotation]

    def to_dict(self) -> dict:
        d = asdict(self)
        d["npoints"], d["radii"] = list(self.npoints), list(self.radii)
        return d

    @staticmethod
    def from_dict(d: dict) -> "PointNet2Config":
        known = {f.name for f in fields(PointNet2Config)}
        if set(d) - known:
            raise ValueError(f"unknown PointNet2 config keys: {sorted(set(d) - known)}")
        return PointNet2Config(**{**d, "npoints": tuple(d.get("npoints", (512, 128, 32, 8))),
                                  "radii": tuple(d.get("radii", (0.05, 0.1, 0.2, 0.4)))})


@dataclass(frozen=True)
class PointSampling:
    """Indices for one forward pass: per SA level the FPS indices (B, S_l) and ball groups
    (B, S_l, nsample) into the previous level; per FP level (coarse -> fine) the three-NN
    indices (B, n, 3) and weights (B, n, 3) from level l+1 into level l."""

    fps: tuple[torch.Tensor, ...]
    groups: tuple[torch.Tensor, ...]
    interp_idx: tuple[torch.Tensor, ...]
    interp_w: tuple[torch.Tensor, ...]


@torch.no_grad()
def compute_sampling(xyz: torch.Tensor, cfg: PointNet2Config, backend: str = "auto") -> PointSampling:
    """All index ops of the network for normalised xyz (B, N, 3)."""
    fps, groups, levels = [], [], [xyz]
    cur = xyz
    for npoint, radius in zip(cfg.npoints, cfg.radii):
        idx = furthest_point_sample(cur, npoint, backend)
        new = index_points(cur, idx)
        groups.append(ball_query(cur, new, radius, cfg.nsample, backend))
        fps.append(idx)
        levels.append(new)
        cur = new
    iidx, iw = [], []
    for lvl in range(len(cfg.npoints) - 1, -1, -1):  # FP from coarse to fine
        d, i = three_nn(levels[lvl], levels[lvl + 1], backend)
        iidx.append(i)
        iw.append(interpolation_weights(d))
    return PointSampling(tuple(fps), tuple(groups), tuple(iidx), tuple(iw))


class SharedMLP(nn.Module):
    """Per-point Linear -> BatchNorm1d -> ReLU layers on channels-last (..., C) tensors."""

    def __init__(self, widths: list[int]):
        super().__init__()
        layers = []
        for cin, cout in zip(widths[:-1], widths[1:]):
            layers += [nn.Linear(cin, cout, bias=False), nn.BatchNorm1d(cout), nn.ReLU(inplace=True)]
        self.net = nn.Sequential(*layers)
        self.out_channels = widths[-1]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shape = x.shape
        return self.net(x.reshape(-1, shape[-1])).reshape(*shape[:-1], self.out_channels)


class SetAbstraction(nn.Module):
    def __init__(self, radius: float, cin: int, widths: tuple[int, ...]):
        super().__init__()
        self.radius = radius
        self.mlp = SharedMLP([cin + 3, *widths])

    def forward(self, xyz, feats, fps_idx, group_idx):
        new_xyz = index_points(xyz, fps_idx)
        rel = (index_points(xyz, group_idx) - new_xyz[:, :, None, :]) / self.radius
        grouped = torch.cat([rel, index_points(feats, group_idx)], dim=-1)  # (B, S, k, 3 + C)
        return new_xyz, self.mlp(grouped).amax(dim=2)


class FeaturePropagation(nn.Module):
    def __init__(self, cin: int, widths: tuple[int, ...]):
        super().__init__()
        self.mlp = SharedMLP([cin, *widths])

    def forward(self, coarse_feats, fine_feats, idx, w):
        interp = (index_points(coarse_feats, idx) * w[..., None]).sum(dim=2)
        return self.mlp(torch.cat([interp, fine_feats], dim=-1))


class PointNet2Seg(nn.Module):
    """forward(xyz (B,N,3), feats (B,N,F), sampling=None) -> (logits (B,N,K+1),
    offsets (B,N,K,3), rotations (B,N,K,R))."""

    def __init__(self, cfg: PointNet2Config):
        super().__init__()
        self.cfg = cfg

        def w(c):
            return max(8, int(round(c * cfg.width)))

        sa_w = [tuple(w(c) for c in SA_WIDTHS[min(i, 3)]) for i in range(len(cfg.npoints))]
        fp_w = [tuple(w(c) for c in FP_WIDTHS[min(i, 3)]) for i in range(len(cfg.npoints))]
        self.sa = nn.ModuleList()
        chans = [cfg.in_features]
        for i, r in enumerate(cfg.radii):
            self.sa.append(SetAbstraction(r, chans[-1], sa_w[i]))
            chans.append(sa_w[i][-1])
        self.fp = nn.ModuleList()
        cur = chans[-1]
        for j, lvl in enumerate(range(len(cfg.npoints) - 1, -1, -1)):
            self.fp.append(FeaturePropagation(cur + chans[lvl], fp_w[j]))
            cur = fp_w[j][-1]
        k = cfg.num_waypoints
        self.out_dims = (k + 1, 3 * k, cfg.rot_dim * k)
        self.head = nn.Sequential(nn.Linear(cur, cur, bias=False), nn.BatchNorm1d(cur), nn.ReLU(inplace=True),
                                  nn.Dropout(cfg.dropout), nn.Linear(cur, sum(self.out_dims)))

    def forward(self, xyz: torch.Tensor, feats: torch.Tensor, sampling: PointSampling | None = None):
        if sampling is None:
            sampling = compute_sampling(xyz, self.cfg)
        xyzs, featss = [xyz], [feats]
        for sa, fi, gi in zip(self.sa, sampling.fps, sampling.groups):
            nx, nf = sa(xyzs[-1], featss[-1], fi, gi)
            xyzs.append(nx)
            featss.append(nf)
        cur = featss[-1]
        for j, lvl in enumerate(range(len(self.sa) - 1, -1, -1)):
            cur = self.fp[j](cur, featss[lvl], sampling.interp_idx[j], sampling.interp_w[j])
        b, n, _ = xyz.shape
        out = self.head(cur.reshape(b * n, -1)).reshape(b, n, -1)
        k = self.cfg.num_waypoints
        logits, off, rot = torch.split(out, self.out_dims, dim=-1)
        return logits, off.reshape(b, n, k, 3), rot.reshape(b, n, k, self.cfg.rot_dim)
