"""Benchmark: the PointNet++ waypoint policy's training step and inference, our network
(channels-last Linear MLPs + fpsample/cKDTree index ops) vs a reference implementation of
the same network in the original code's style (Conv layout + pure-torch FPS / ball query),
run side by side on the same clouds; checks first that both give the same outputs for the
same sampled indices.

    OMP_NUM_THREADS=2 .venv/bin/python bench/bench_pointnet.py
    .venv/bin/python bench/bench_pointnet.py --batch 8 --points 4096 --width 0.5 --steps 5 --infer-points 20000
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from training.pointnet2_model import PointNet2Config, PointNet2Seg, compute_sampling
from training.pointnet2_ops import ball_query, furthest_point_sample, index_points
from training.pointnet2_reference import RefPointNet2Seg, ref_sampling, reference_state_dict
from training.waypoint_decoding import waypoint_loss


def tabletop(batch: int, n: int, seed: int = 0) -> torch.Tensor:
    """(B, N, 3) clouds: a 1 m x 0.8 m table plane with 5 boxes (like a fused tabletop scan)."""
    rng = np.random.default_rng(seed)
    clouds = []
    for _ in range(batch):
        pts = [np.c_[rng.uniform(0, 1, (n // 2, 2)) * [1.0, 0.8], np.zeros(n // 2)]]
        for _ in range(5):
            c, s = rng.uniform(0.1, 0.7, 2), rng.uniform(0.04, 0.12, 3)
            m = (n - n // 2) // 5
            pts.append(np.c_[c + rng.uniform(-s[:2] / 2, s[:2] / 2, (m, 2)), rng.uniform(0, s[2], m)])
        p = np.concatenate(pts)
        p = np.concatenate([p, p[rng.integers(0, len(p), n - len(p))]]) if len(p) < n else p[:n]
        clouds.append(p - p.mean(0))
    return torch.tensor(np.stack(clouds), dtype=torch.float32)


def batch_inputs(xyz: torch.Tensor, k: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    b, n, _ = xyz.shape
    feats = torch.cat([xyz, torch.rand(b, n, 3, generator=g), (torch.rand(b, n, 1, generator=g) < 0.02).float()], -1)
    wp = xyz[:, :k] + 0.01
    labels = (torch.linalg.vector_norm(xyz - wp[:, :1], dim=-1) < 0.05).long()
    quat = torch.nn.functional.normalize(torch.randn(b, k, 4, generator=g), dim=-1)
    return feats, wp, labels, quat


def train_step(net, opt, xyz, feats, wp, labels, quat, sampler):
    t0 = time.perf_counter()
    sampling = sampler(xyz)
    logits, off, rot = net(xyz, feats, sampling)
    loss, _ = waypoint_loss(logits, off, rot, xyz, labels, wp, quat, net.cfg.rotation, offset_scale=net.cfg.offset_scale)
    opt.zero_grad()
    loss.backward()
    opt.step()
    return time.perf_counter() - t0


def timed(fn, steps: int, warmup: int) -> list[float]:
    for _ in range(warmup):
        fn()
    return [fn() for _ in range(steps)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--points", type=int, default=4096, help="training cloud size")
    ap.add_argument("--infer-points", type=int, default=20000, help="inference cloud size (B=1)")
    ap.add_argument("--width", type=float, default=0.5)
    ap.add_argument("--npoints", default="512,128,32,8")
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0 = default)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    cfg = PointNet2Config(num_waypoints=1, npoints=tuple(int(x) for x in args.npoints.split(",")), width=args.width)
    ours, ref = PointNet2Seg(cfg), RefPointNet2Seg(cfg)
    ref.load_state_dict(reference_state_dict(ours.state_dict(), ref))
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, params {sum(p.numel() for p in ours.parameters())/1e6:.2f} M, "
          f"npoints {cfg.npoints}, width {cfg.width}")

    # 1. same outputs for the same sampled indices (eval mode), and op agreement
    xyz = tabletop(2, 2048, seed=1)
    feats, *_ = batch_inputs(xyz, 1)
    s = compute_sampling(xyz, cfg, "torch")
    ours.eval(), ref.eval()
    with torch.no_grad():
        diffs = [float((a - b).abs().max()) for a, b in zip(ours(xyz, feats, s), ref(xyz, feats, s))]
    cents = index_points(xyz, furthest_point_sample(xyz, 512, "fast"))
    qa, qb = ball_query(xyz, cents, 0.05, 32, "fast"), ball_query(xyz, cents, 0.05, 32, "torch")
    same_groups = float((qa.sort(-1).values == qb.sort(-1).values).all(-1).float().mean())
    fps_same = all(torch.equal(a, b) for a, b in zip(ref_sampling(xyz, cfg).fps, s.fps))
    print(f"equivalence: max |ours - reference| logits/offsets/rotations = {diffs[0]:.1e} / {diffs[1]:.1e} / {diffs[2]:.1e}; "
          f"torch FPS == original loop FPS: {fps_same}; ball-query groups fast == torch: {100 * same_groups:.1f}%")

    # 2. training step, B x N
    xyz = tabletop(args.batch, args.points)
    feats, wp, labels, quat = batch_inputs(xyz, 1)
    rows = []
    for name, net, sampler in (
            ("ours: Linear + fpsample/cKDTree", ours, lambda x: compute_sampling(x, cfg, "fast")),
            ("ours: Linear + pure-torch ops", ours, lambda x: compute_sampling(x, cfg, "torch")),
            ("reference: Conv + original torch ops", ref, lambda x: ref_sampling(x, cfg))):
        net.train()
        opt = torch.optim.Adam(net.parameters(), lr=1e-4)
        ts = timed(lambda: train_step(net, opt, xyz, feats, wp, labels, quat, sampler), args.steps, args.warmup)
        rows.append((name, min(ts), statistics.median(ts)))
    print(f"\ntraining step, B={args.batch}, N={args.points} (s): min / median")
    for name, tmin, tmed in rows:
        print(f"  {name:40s} {tmin:7.3f} / {tmed:7.3f}   x{rows[-1][1] / tmin:5.2f} vs reference")

    # 3. inference on one full cloud
    xyz1 = tabletop(1, args.infer_points, seed=2)
    f1, *_ = batch_inputs(xyz1, 1)
    ours.eval(), ref.eval()
    with torch.no_grad():
        t_ours = timed(lambda: _t(lambda: ours(xyz1, f1, compute_sampling(xyz1, cfg, "fast"))), args.steps, args.warmup)
        t_ref = timed(lambda: _t(lambda: ref(xyz1, f1, ref_sampling(xyz1, cfg))), max(2, args.steps // 2), 1)
    print(f"\ninference, B=1, N={args.infer_points} (s): ours {min(t_ours):.3f}, reference {min(t_ref):.3f}, "
          f"ratio x{min(t_ref) / min(t_ours):.2f}")


def _t(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


if __name__ == "__main__":
    main()
