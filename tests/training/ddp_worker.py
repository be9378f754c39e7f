"""Worker for test_ddp.py, launched by ``python -m torch.distributed.run --nproc-per-node 2``.

Each rank trains the real PointNet++ policy (tiny) for two steps on its DistributedSampler
shard of a synthetic dataset, then all ranks all-gather their flattened parameters; rank 0
writes a JSON report (world size, backend, max parameter difference across ranks, whether the
shards differed and the parameters moved)."""

from __future__ import annotations

import json
import sys

import torch
import torch.distributed as dist
from torch.utils.data import DataLoader

from kite_data.dataset_io import load_skill
from training.distributed import init_distributed, make_sampler, set_sampler_epoch, unwrap, wrap_model
from training.pointnet2_model import PointNet2Config, PointNet2Seg, compute_sampling
from training.skill_data import SkillDataConfig, SkillTorchDataset
from training.waypoint_decoding import waypoint_loss


def main(dataset_dir: str, out_json: str) -> None:
    ctx = init_distributed("cpu")
    torch.manual_seed(ctx.rank)  # different init per rank: DDP must broadcast rank 0's weights
    cfg = PointNet2Config(npoints=(64, 16, 8, 4), width=0.125, dropout=0.0)
    model = PointNet2Seg(cfg)
    init = torch.cat([p.detach().flatten().clone() for p in model.parameters()])
    net = wrap_model(model, ctx)
    ds = SkillTorchDataset(load_skill(dataset_dir, "pick", "train"), 1, SkillDataConfig(num_points=256), train=True)
    sampler = make_sampler(ds, ctx, shuffle=True, seed=0)
    set_sampler_epoch(sampler, 0, 0)
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    seen = []
    for b in DataLoader(ds, batch_size=2, sampler=sampler):
        seen += b["index"].tolist()
        logits, off, rot = net(b["xyz"], b["feats"], compute_sampling(b["xyz"], cfg))
        loss, _ = waypoint_loss(logits, off, rot, b["xyz"], b["labels"], b["wp_pos"], b["wp_quat"], cfg.rotation,
                                offset_scale=cfg.offset_scale)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if len(seen) >= 4:
            break
    flat = torch.cat([p.detach().flatten() for p in unwrap(net).parameters()])
    gathered = [torch.zeros_like(flat) for _ in range(ctx.world_size)]
    dist.all_gather(gathered, flat)
    seen_all = [None] * ctx.world_size
    dist.all_gather_object(seen_all, seen)
    if ctx.is_main:
        report = {"world_size": ctx.world_size, "backend": dist.get_backend(),
                  "max_param_diff": max(float((g - gathered[0]).abs().max()) for g in gathered),
                  "moved": float((gathered[0] - init).abs().max()), "shards": seen_all}
        with open(out_json, "w") as f:
            json.dump(report, f)
    dist.destroy_process_group()


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
