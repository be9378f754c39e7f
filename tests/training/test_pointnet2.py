"""PointNet++ index ops (fast CPU back-end vs pure torch) and the Linear-layout network vs the
Conv-layout reference network of the original code's style."""

from __future__ import annotations

import pytest
import torch

from training.pointnet2_model import PointNet2Config, PointNet2Seg, PointSampling, compute_sampling
from training.pointnet2_ops import ball_query, furthest_point_sample, index_points, three_nn
from training.pointnet2_reference import RefPointNet2Seg, ref_sampling, reference_state_dict


@pytest.fixture(scope="module")
def cloud():
    g = torch.Generator().manual_seed(0)
    return torch.rand(2, 1500, 3, generator=g) * torch.tensor([0.6, 0.4, 0.2])


def test_ball_query_back_ends_agree(cloud):
    cents = cloud[:, ::7]
    a = ball_query(cloud, cents, 0.05, 16, "torch")
    b = ball_query(cloud, cents, 0.05, 16, "fast")
    assert a.shape == b.shape == (2, cents.shape[1], 16)
    assert torch.equal(a, b)  # nearest-first within the radius, padded with the nearest
    d = torch.linalg.vector_norm(index_points(cloud, a) - cents[:, :, None], dim=-1)
    assert float(d.max()) <= 0.05 + 1e-6
    # a centroid with no neighbour within the radius gets its nearest point everywhere
    far = torch.full((2, 1, 3), 5.0)
    lone = ball_query(cloud, far, 0.05, 4, "fast")
    assert torch.equal(lone, ball_query(cloud, far, 0.05, 4, "torch"))
    assert torch.equal(lone, lone[..., :1].expand_as(lone))


def test_three_nn_back_ends_agree(cloud):
    known = cloud[:, :200]
    da, ia = three_nn(cloud, known, "torch")
    db, ib = three_nn(cloud, known, "fast")
    assert torch.equal(ia, ib)
    assert torch.allclose(da, db, atol=1e-3)


def test_fps_back_ends_cover_the_cloud_equally(cloud):
    a = furthest_point_sample(cloud, 128, "torch")
    b = furthest_point_sample(cloud, 128, "fast")  # QuickFPS: different ties, same coverage
    assert a[:, 0].eq(0).all() and b.shape == a.shape
    for idx in (a, b):
        assert all(len(set(row.tolist())) == 128 for row in idx)

    def radius(idx):
        return torch.cdist(cloud, index_points(cloud, idx)).min(-1).values.max(-1).values

    assert torch.allclose(radius(a), radius(b), rtol=0.15)
    assert torch.equal(furthest_point_sample(cloud[:, :5], 8, "fast"), furthest_point_sample(cloud[:, :5], 8, "torch"))


@pytest.mark.parametrize("rotation", ["quat", "6d"])
def test_linear_network_matches_conv_reference(cloud, rotation):
    cfg = PointNet2Config(num_waypoints=2, npoints=(256, 64, 16, 4), width=0.25, rotation=rotation, dropout=0.0)
    torch.manual_seed(0)
    ours = PointNet2Seg(cfg)
    ref = RefPointNet2Seg(cfg)
    ref.load_state_dict(reference_state_dict(ours.state_dict(), ref))
    feats = torch.rand(2, cloud.shape[1], cfg.in_features)
    s_ref = ref_sampling(cloud, cfg)
    s_torch = compute_sampling(cloud, cfg, "torch")
    assert all(torch.equal(x, y) for x, y in zip(s_ref.fps, s_torch.fps))  # same FPS as the original loop
    ours.eval(), ref.eval()
    with torch.no_grad():
        for a, b in zip(ours(cloud, feats, s_torch), ref(cloud, feats, s_torch)):
            assert torch.allclose(a, b, atol=1e-5)
    # training mode (batch statistics) and gradients agree too; in float64, because float32
    # BatchNorm backward differs by ~1e-3 relative between the two layouts (summation order)
    ours.double().train(), ref.double().train()
    s_fast = compute_sampling(cloud, cfg, "fast")
    s_fast = PointSampling(s_fast.fps, s_fast.groups, s_fast.interp_idx, tuple(w.double() for w in s_fast.interp_w))
    c64, f64 = cloud.double(), feats.double()
    la = sum(o.square().mean() for o in ours(c64, f64, s_fast))
    lb = sum(o.square().mean() for o in ref(c64, f64, s_fast))
    la.backward(), lb.backward()
    assert torch.allclose(la, lb, atol=1e-10)
    ref_params = dict(ref.named_parameters())
    for name, p in ours.named_parameters():
        assert torch.allclose(p.grad, ref_params[name].grad.reshape(p.grad.shape), atol=1e-9), name
