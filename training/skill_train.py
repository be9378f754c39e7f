"""Training loop for one skill's PointNet++ waypoint policy, with val metrics every epoch.

Training items are random ``num_points`` subsets with a jittered keypoint mask; evaluation
runs on the full stored cloud with the exact keypoint, decodes by confidence-weighted voting
and quaternion eigen-averaging, and reports per waypoint the position error (cm) and rotation
error (deg), plus per-point class accuracy. ``rot_err_sym_deg_mean`` also counts the grasp
turned 180° about the gripper axis as correct (a parallel-jaw grasp is the same either way). ``model.pt`` keeps the epoch with the lowest
``pos_err_cm_mean + rot_err_deg_mean / 10`` (1 cm weighs like 10°).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from kite_data import schema
from kite_data.dataset_io import load_skill, manifest_hash
from kite_data.geometry import quat_angle
from training import checkpoints as ckpt
from training.distributed import (barrier, cleanup, init_distributed, make_sampler, set_sampler_epoch, unwrap,
                                  wrap_model)
from training.metrics_log import MetricsLog
from training.pointnet2_model import PointNet2Config, PointNet2Seg, compute_sampling
from training.skill_data import SkillDataConfig, SkillTorchDataset
from training.waypoint_decoding import LossWeights, decode_waypoints, flip_about_local_z, waypoint_loss

log = logging.getLogger(__name__)

PLOT_KEYS = ("loss", "loss_cls", "loss_pos", "loss_rot", "pos_err_cm_mean", "rot_err_deg_mean", "rot_err_sym_deg_mean",
             "class_acc")


@dataclass(frozen=True)
class SkillTrainConfig:
    epochs: int = 60
    batch_size: int = 8
    lr: float = 1e-3
    weight_decay: float = 0.0
    seed: int = 0
    device: str = "auto"
    num_workers: int = 0
    eval_split: str = "val"
    vote_top_m: int = 32
    backend: str = "auto"
    include_failed: bool = False
    w_cls: float = 1.0
    w_pos: float = 1.0
    w_rot: float = 1.0
    symmetric_grasp: bool = False  # rotation loss modulo a 180° turn about the gripper axis
    progress: bool = True


@dataclass(frozen=True)
class SkillRunResult:
    run_dir: Path
    metrics: dict
    epochs_run: int
    train_seconds: float
    eval_split: str


def selection_score(m: dict) -> float:
    return m["pos_err_cm_mean"] + m["rot_err_deg_mean"] / 10.0


@torch.no_grad()
def evaluate_skill(model: PointNet2Seg, dataset: SkillTorchDataset, device: torch.device, top_m: int = 32,
                   backend: str = "auto") -> dict:
    """Full-cloud evaluation, one demo at a time (clouds may differ in size)."""
    model.eval()
    k = model.cfg.num_waypoints
    pos_err, rot_err, sym_err = [[] for _ in range(k)], [[] for _ in range(k)], [[] for _ in range(k)]
    correct, total = 0, 0
    for i in range(len(dataset)):
        b = dataset[i]
        xyz, feats = b["xyz"][None].to(device), b["feats"][None].to(device)
        logits, off, rot = model(xyz, feats, compute_sampling(xyz, model.cfg, backend))
        labels = b["labels"].to(device)
        correct += int((logits[0].argmax(-1) == labels).sum())
        total += int(labels.numel())
        dec = decode_waypoints(xyz[0], logits[0], off[0], rot[0], model.cfg.rotation, top_m, model.cfg.offset_scale)
        scale = model.cfg.xyz_scale
        for j in range(k):
            true_p = b["wp_pos"][j].double().numpy()
            pos_err[j].append(100.0 * scale * float(np.linalg.norm(dec.positions[j] - true_p)))
            true_q = b["wp_quat"][j].double()
            rot_err[j].append(float(np.degrees(quat_angle(dec.quats_xyzw[j], true_q.numpy()))))
            sym_err[j].append(min(rot_err[j][-1], float(np.degrees(
                quat_angle(dec.quats_xyzw[j], flip_about_local_z(true_q).numpy())))))
    if total == 0:
        raise ValueError("no demos to evaluate")
    allp, allr, alls = np.concatenate(pos_err), np.concatenate(rot_err), np.concatenate(sym_err)
    out = {"n": len(dataset), "class_acc": correct / total,
           "pos_err_cm_mean": float(allp.mean()), "pos_err_cm_median": float(np.median(allp)),
           "rot_err_deg_mean": float(allr.mean()), "rot_err_deg_median": float(np.median(allr)),
           "rot_err_sym_deg_mean": float(alls.mean())}
    for j in range(k):
        out[f"wp{j}_pos_err_cm"] = float(np.mean(pos_err[j]))
        out[f"wp{j}_rot_err_deg"] = float(np.mean(rot_err[j]))
    return out


def _eval_samples(dataset_dir, skill: str, split: str, include_failed: bool):
    samples = load_skill(dataset_dir, skill, split, include_failed=include_failed)
    if not samples and split == "val":
        log.warning("dataset %s has no val demos of %r; evaluating on the test split", dataset_dir, skill)
        split, samples = "test", load_skill(dataset_dir, skill, "test", include_failed=include_failed)
    if not samples:
        raise ValueError(f"dataset {dataset_dir}: no {skill!r} demos in the {split!r} split to evaluate on "
                         "(metrics are never computed on the training split)")
    return split, samples


def train_skill(dataset_dir: str | Path, skill: str, run_dir: str | Path,
                model_cfg: PointNet2Config | None = None, data_cfg: SkillDataConfig = SkillDataConfig(),
                cfg: SkillTrainConfig = SkillTrainConfig(), *, resume: bool = False) -> SkillRunResult:
    """Train one skill's policy; K comes from ``kite_data.schema.SKILL_NUM_WAYPOINTS``."""
    if skill not in schema.SKILL_NUM_WAYPOINTS:
        raise ValueError(f"unknown skill {skill!r}; known: {sorted(schema.SKILL_NUM_WAYPOINTS)}")
    ctx = init_distributed(cfg.device)
    run_dir = Path(run_dir)
    torch.manual_seed(cfg.seed)
    k = schema.SKILL_NUM_WAYPOINTS[skill]
    model_cfg = dataclasses.replace(model_cfg or PointNet2Config(), num_waypoints=k)
    train_samples = load_skill(dataset_dir, skill, "train", include_failed=cfg.include_failed)
    if not train_samples:
        raise ValueError(f"dataset {dataset_dir}: no {skill!r} demos in the 'train' split")
    eval_split, eval_samples = _eval_samples(dataset_dir, skill, cfg.eval_split, cfg.include_failed)
    train_ds = SkillTorchDataset(train_samples, k, data_cfg, xyz_scale=model_cfg.xyz_scale, train=True, seed=cfg.seed)
    eval_ds = SkillTorchDataset(eval_samples, k, data_cfg, xyz_scale=model_cfg.xyz_scale, train=False, seed=cfg.seed)
    mhash = manifest_hash(dataset_dir)
    run_config = {"kind": "skill", "skill": skill, "model": model_cfg.to_dict(), "data": data_cfg.to_dict(),
                  "train": dataclasses.asdict(cfg),
                  "dataset": {"dir": str(Path(dataset_dir).resolve()), "manifest_hash": mhash,
                              "train_samples": len(train_ds), "eval_samples": len(eval_ds), "eval_split": eval_split}}
    model = PointNet2Seg(model_cfg)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    weights = LossWeights(cfg.w_cls, cfg.w_pos, cfg.w_rot)
    start, best = 0, float("inf")
    metrics_log = MetricsLog(run_dir, plot_keys=PLOT_KEYS)
    if resume:
        start, best = ckpt.resume_training(run_dir, "skill", model, opt, mhash,
                                           truncate_log=metrics_log.truncate_after if ctx.is_main else None)
    if ctx.is_main:
        ckpt.write_run_config(run_dir, run_config)
    net = wrap_model(model, ctx)
    sampler = make_sampler(train_ds, ctx, shuffle=True, seed=cfg.seed)
    loader = DataLoader(train_ds, batch_size=cfg.batch_size, sampler=sampler, num_workers=cfg.num_workers)
    t0 = time.perf_counter()
    for epoch in range(start, cfg.epochs):
        net.train()
        train_ds.set_epoch(epoch)
        set_sampler_epoch(sampler, epoch, cfg.seed)
        sums, count = {}, 0
        bar = tqdm(loader, desc=f"{skill} epoch {epoch + 1}/{cfg.epochs}", disable=not (cfg.progress and ctx.is_main),
                   leave=False)
        for b in bar:
            xyz = b["xyz"].to(ctx.device)
            sampling = compute_sampling(xyz, model_cfg, cfg.backend)
            logits, off, rot = net(xyz, b["feats"].to(ctx.device), sampling)
            loss, parts = waypoint_loss(logits, off, rot, xyz, b["labels"].to(ctx.device), b["wp_pos"].to(ctx.device),
                                        b["wp_quat"].to(ctx.device), model_cfg.rotation, weights,
                                        model_cfg.offset_scale, cfg.symmetric_grasp)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            for name, val in parts.items():
                sums[name] = sums.get(name, 0.0) + val * len(xyz)
            count += len(xyz)
            bar.set_postfix(loss=f"{parts['loss']:.4f}")
        if ctx.is_main:
            metrics = evaluate_skill(unwrap(net), eval_ds, ctx.device, cfg.vote_top_m, cfg.backend)
            metrics_log.log({"epoch": epoch, "split": "train", **{n: v / max(count, 1) for n, v in sums.items()}})
            metrics_log.log({"epoch": epoch, "split": eval_split, **metrics})
            log.info("epoch %d: %s pos err %.2f cm, rot err %.1f deg, class acc %.3f", epoch, eval_split,
                     metrics["pos_err_cm_mean"], metrics["rot_err_deg_mean"], metrics["class_acc"])
            best = ckpt.save_epoch(run_dir, "skill", config=run_config, state_dict=unwrap(net).state_dict(),
                                   epoch=epoch, manifest_hash=mhash, metrics=metrics,
                                   score=selection_score(metrics), best=best, optimizer=opt)
            metrics_log.maybe_plot()
        barrier(ctx)
    seconds = time.perf_counter() - t0
    final = {}
    if ctx.is_main:
        best_ck = ckpt.restore_best(run_dir, "skill", model)
        final = evaluate_skill(model, eval_ds, ctx.device, cfg.vote_top_m, cfg.backend)
        final.update({"best_epoch": best_ck.epoch, "train_seconds": seconds})
        metrics_log.log({"epoch": cfg.epochs - 1, "split": f"final_{eval_split}",
                         **{n: v for n, v in final.items() if n != "train_seconds"}})
        ckpt.write_json_atomic(run_dir / "final_metrics.json", {"split": eval_split, "skill": skill, **final})
        metrics_log.plot()
    barrier(ctx)
    cleanup(ctx)
    return SkillRunResult(run_dir, final, cfg.epochs - start, seconds, eval_split)
