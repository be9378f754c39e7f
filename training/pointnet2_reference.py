"""Reference PointNet++ in the original code's style: channels-first Conv layout and pure
torch index ops (loop FPS, sort-based ball query over all N points, sort-based three-NN).

It is the SAME network as :class:`training.pointnet2_model.PointNet2Seg` (same layer
indices, so :func:`reference_state_dict` maps a trained state_dict 1:1 by reshaping Linear
weights to 1x1 convolutions). Used by ``bench/bench_pointnet.py`` as the baseline and by the
tests to prove both give the same outputs for the same sampled indices.
"""

from __future__ import annotations

import torch
from torch import nn

from training.pointnet2_model import FP_WIDTHS, SA_WIDTHS, PointNet2Config, PointSampling


def ref_index_points(points: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """points (B, N, C), idx (B, S[, k]) -> (B, S[, k], C) by advanced indexing (original style)."""
    b = points.shape[0]
    batch = torch.arange(b, device=points.device).view(b, *([1] * (idx.dim() - 1))).expand_as(idx)
    return points[batch, idx, :]


def ref_farthest_point_sample(xyz: torch.Tensor, npoint: int) -> torch.Tensor:
    b, n, _ = xyz.shape
    centroids = torch.zeros(b, npoint, dtype=torch.long, device=xyz.device)
    distance = torch.ones(b, n, device=xyz.device) * 1e10
    farthest = torch.zeros(b, dtype=torch.long, device=xyz.device)  # start at 0 (original: random)
    batch = torch.arange(b, device=xyz.device)
    for i in range(npoint):
        centroids[:, i] = farthest
        centroid = xyz[batch, farthest, :].view(b, 1, 3)
        dist = torch.sum((xyz - centroid) ** 2, -1)
        mask = dist < distance
        distance[mask] = dist[mask]
        farthest = torch.max(distance, -1)[1]
    return centroids


def square_distance(src: torch.Tensor, dst: torch.Tensor) -> torch.Tensor:
    d = -2 * torch.matmul(src, dst.permute(0, 2, 1))
    return d + torch.sum(src ** 2, -1)[:, :, None] + torch.sum(dst ** 2, -1)[:, None, :]


def ref_query_ball_point(radius: float, nsample: int, xyz: torch.Tensor, new_xyz: torch.Tensor) -> torch.Tensor:
    b, n, _ = xyz.shape
    s = new_xyz.shape[1]
    group_idx = torch.arange(n, dtype=torch.long, device=xyz.device).view(1, 1, n).repeat(b, s, 1)
    group_idx[square_distance(new_xyz, xyz) > radius ** 2] = n
    group_idx = group_idx.sort(dim=-1)[0][:, :, :nsample]
    first = group_idx[:, :, 0].view(b, s, 1).repeat(1, 1, group_idx.shape[-1])
    mask = group_idx == n
    group_idx[mask] = first[mask]
    return group_idx


@torch.no_grad()
def ref_sampling(xyz: torch.Tensor, cfg: PointNet2Config) -> PointSampling:
    fps, groups, levels, cur = [], [], [xyz], xyz
    for npoint, radius in zip(cfg.npoints, cfg.radii):
        idx = ref_farthest_point_sample(cur, npoint)
        new = ref_index_points(cur, idx)
        groups.append(ref_query_ball_point(radius, cfg.nsample, cur, new))
        fps.append(idx)
        levels.append(new)
        cur = new
    iidx, iw = [], []
    for lvl in range(len(cfg.npoints) - 1, -1, -1):
        d, i = square_distance(levels[lvl], levels[lvl + 1]).sort(dim=-1)
        d = d[:, :, :3].clamp(min=0).sqrt()
        recip = 1.0 / (d + 1e-8)
        iidx.append(i[:, :, :3])
        iw.append(recip / recip.sum(-1, keepdim=True))
    return PointSampling(tuple(fps), tuple(groups), tuple(iidx), tuple(iw))


class ConvMLP(nn.Module):
    def __init__(self, widths, dims: int):
        super().__init__()
        conv, bn = (nn.Conv2d, nn.BatchNorm2d) if dims == 2 else (nn.Conv1d, nn.BatchNorm1d)
        layers = []
        for cin, cout in zip(widths[:-1], widths[1:]):
            layers += [conv(cin, cout, 1, bias=False), bn(cout), nn.ReLU(inplace=True)]
        self.net = nn.Sequential(*layers)

    def forward(self, x):
        return self.net(x)


class RefSA(nn.Module):
    def __init__(self, radius, cin, widths):
        super().__init__()
        self.radius = radius
        self.mlp = ConvMLP([cin + 3, *widths], 2)

    def forward(self, xyz, feats, fps_idx, group_idx):  # xyz (B,3,N), feats (B,C,N)
        xyz_t, feats_t = xyz.permute(0, 2, 1), feats.permute(0, 2, 1)
        new_xyz = ref_index_points(xyz_t, fps_idx)
        rel = (ref_index_points(xyz_t, group_idx) - new_xyz[:, :, None, :]) / self.radius
        grouped = torch.cat([rel, ref_index_points(feats_t, group_idx)], dim=-1).permute(0, 3, 2, 1)  # B,C,k,S
        return new_xyz.permute(0, 2, 1), torch.max(self.mlp(grouped), 2)[0]


class RefFP(nn.Module):
    def __init__(self, cin, widths):
        super().__init__()
        self.mlp = ConvMLP([cin, *widths], 1)

    def forward(self, coarse, fine, idx, w):  # (B,C2,m), (B,C1,n)
        interp = torch.sum(ref_index_points(coarse.permute(0, 2, 1), idx) * w[..., None], dim=2)
        return self.mlp(torch.cat([interp.permute(0, 2, 1), fine], dim=1))


class RefPointNet2Seg(nn.Module):
    """Same I/O as PointNet2Seg (channels-last tensors in and out); Conv layout inside."""

    def __init__(self, cfg: PointNet2Config):
        super().__init__()
        self.cfg = cfg

        def w(c):
            return max(8, int(round(c * cfg.width)))

        n = len(cfg.npoints)
        sa_w = [tuple(w(c) for c in SA_WIDTHS[min(i, 3)]) for i in range(n)]
        fp_w = [tuple(w(c) for c in FP_WIDTHS[min(i, 3)]) for i in range(n)]
        self.sa, chans = nn.ModuleList(), [cfg.in_features]
        for i, r in enumerate(cfg.radii):
            self.sa.append(RefSA(r, chans[-1], sa_w[i]))
            chans.append(sa_w[i][-1])
        self.fp, cur = nn.ModuleList(), chans[-1]
        for j, lvl in enumerate(range(n - 1, -1, -1)):
            self.fp.append(RefFP(cur + chans[lvl], fp_w[j]))
            cur = fp_w[j][-1]
        k = cfg.num_waypoints
        self.out_dims = (k + 1, 3 * k, cfg.rot_dim * k)
        self.head = nn.Sequential(nn.Conv1d(cur, cur, 1, bias=False), nn.BatchNorm1d(cur), nn.ReLU(inplace=True),
                                  nn.Dropout(cfg.dropout), nn.Conv1d(cur, sum(self.out_dims), 1))

    def forward(self, xyz, feats, sampling: PointSampling | None = None):
        if sampling is None:
            sampling = ref_sampling(xyz, self.cfg)
        xyzs, featss = [xyz.permute(0, 2, 1)], [feats.permute(0, 2, 1)]
        for sa, fi, gi in zip(self.sa, sampling.fps, sampling.groups):
            nx, nf = sa(xyzs[-1], featss[-1], fi, gi)
            xyzs.append(nx)
            featss.append(nf)
        cur = featss[-1]
        for j, lvl in enumerate(range(len(self.sa) - 1, -1, -1)):
            cur = self.fp[j](cur, featss[lvl], sampling.interp_idx[j], sampling.interp_w[j])
        out = self.head(cur).permute(0, 2, 1)
        b, n, _ = out.shape
        k = self.cfg.num_waypoints
        logits, off, rot = torch.split(out, self.out_dims, dim=-1)
        return logits, off.reshape(b, n, k, 3), rot.reshape(b, n, k, self.cfg.rot_dim)


def reference_state_dict(linear_state: dict, ref: RefPointNet2Seg) -> dict:
    """Map a PointNet2Seg state_dict onto the Conv layout (Linear (o,i) -> Conv (o,i,1[,1]))."""
    target = ref.state_dict()
    if set(target) != set(linear_state):
        raise ValueError(f"state_dict keys differ: {sorted(set(target) ^ set(linear_state))[:6]}")
    return {k: v.reshape(target[k].shape) for k, v in linear_state.items()}
