"""Training loop for the grounding network, with validation metrics every epoch.

Metrics come from the VAL split (``test`` when the dataset has no val rows; never the
training loader), at the DATASET's resolution: pixel error median/mean and PCK@5/10/20 px for
the sub-pixel soft-argmax decode (what the predictor returns) and for plain argmax
(``argmax_*``). ``model.pt`` keeps the epoch with the lowest mean val error; at the end that
model is evaluated again and a PNG grid of val images (heatmap, predicted x / true o,
instruction) is written.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import textwrap
import time
from dataclasses import dataclass
from pathlib import Path

import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from kite_data.dataset_io import load_grounding, manifest_hash
from training import checkpoints as ckpt
from training.distributed import (barrier, cleanup, init_distributed, make_sampler, set_sampler_epoch, unwrap,
                                  wrap_model)
from training.grounding_data import GroundingAugment, GroundingTorchDataset, resolve_depth_mode
from training.grounding_model import GroundingModelConfig, TwoStreamGroundingNet, grounding_loss
from training.heatmaps import decode_argmax, decode_soft_argmax, gaussian_targets, pixel_error_summary, pixel_errors
from training.metrics_log import MetricsLog
from training.text_encoders import build_text_encoder

log = logging.getLogger(__name__)

PLOT_KEYS = ("loss", "px_err_median", "px_err_mean", "pck@5", "pck@10", "pck@20")


@dataclass(frozen=True)
class GroundingTrainConfig:
    epochs: int = 20
    batch_size: int = 8
    lr: float = 5e-4
    weight_decay: float = 0.0
    augment: bool = True
    seed: int = 0
    device: str = "auto"
    num_workers: int = 0
    eval_split: str = "val"
    grid_size: int = 8
    progress: bool = True


@dataclass(frozen=True)
class GroundingRunResult:
    run_dir: Path
    metrics: dict  # final val metrics of model.pt
    epochs_run: int
    train_seconds: float
    eval_split: str


def _to_native(uv: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    return (uv + 0.5) * scale - 0.5


@torch.no_grad()
def save_prediction_grid(model, dataset, out_png: str | Path, device: torch.device, n: int = 8) -> Path:
    """First ``n`` items of ``dataset`` (a GroundingTorchDataset without augmentation): image,
    heatmap overlay, predicted keypoint (red x), true keypoint (green o), instruction, error."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = max(1, min(n, len(dataset)))
    cols = min(4, n)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.4 * cols, 3.2 * rows), squeeze=False)
    model.eval()
    for k, ax in enumerate(axes.flat):
        ax.axis("off")
        if k >= n:
            continue
        item = dataset[k]
        logits = model(item["rgb"][None].to(device), item["depth"][None].to(device), item["text"][None].to(device)).cpu()
        pred = decode_soft_argmax(logits)[0]
        heat = torch.sigmoid(logits[0]).numpy()
        true = item["uv"]
        scale = item["native_scale"]
        err = float(torch.linalg.vector_norm((pred - true) * scale))
        ax.imshow(dataset.rgb[k])
        ax.imshow(heat, cmap="jet", alpha=0.45, vmin=0.0, vmax=max(1e-6, float(heat.max())))
        ax.plot([float(true[0])], [float(true[1])], "o", mfc="none", mec="lime", ms=9, mew=2)
        ax.plot([float(pred[0])], [float(pred[1])], "x", c="red", ms=9, mew=2)
        title = "\n".join(textwrap.wrap(dataset.instructions[k], 32)[:2])
        ax.set_title(f"{title}\nerr {err:.1f} px", fontsize=7)
    fig.tight_layout()
    out_png = Path(out_png)
    tmp = out_png.with_name(out_png.stem + ".tmp.png")
    fig.savefig(tmp, dpi=80)
    plt.close(fig)
    os.replace(tmp, out_png)
    return out_png


@torch.no_grad()
def evaluate_grounding(model: TwoStreamGroundingNet, dataset: GroundingTorchDataset, device: torch.device,
                       batch_size: int = 16) -> tuple[dict, torch.Tensor]:
    """-> (metrics, (N, 2) soft-argmax predictions at the dataset resolution)."""
    model.eval()
    soft_e, arg_e, preds = [], [], []
    for b in DataLoader(dataset, batch_size=batch_size, shuffle=False):
        logits = model(b["rgb"].to(device), b["depth"].to(device), b["text"].to(device)).cpu()
        true = _to_native(b["uv"], b["native_scale"])
        soft = _to_native(decode_soft_argmax(logits), b["native_scale"])
        arg = _to_native(decode_argmax(logits), b["native_scale"])
        soft_e.append(pixel_errors(soft, true))
        arg_e.append(pixel_errors(arg, true))
        preds.append(soft)
    metrics = pixel_error_summary(torch.cat(soft_e))
    metrics.update({f"argmax_{k}": v for k, v in pixel_error_summary(torch.cat(arg_e)).items() if k != "n"})
    return metrics, torch.cat(preds)


def _eval_samples(dataset_dir, split: str):
    samples = load_grounding(dataset_dir, split)
    if not samples and split == "val":
        log.warning("dataset %s has no val grounding rows; evaluating on the test split", dataset_dir)
        split, samples = "test", load_grounding(dataset_dir, "test")
    if not samples:
        raise ValueError(f"dataset {dataset_dir}: no grounding rows in the {split!r} split to evaluate on "
                         "(metrics are never computed on the training split); rebuild with a val split")
    return split, samples


def train_grounding(dataset_dir: str | Path, run_dir: str | Path, model_cfg: GroundingModelConfig,
                    cfg: GroundingTrainConfig = GroundingTrainConfig(), *, resume: bool = False,
                    depth_mode: str = "auto") -> GroundingRunResult:
    """Train on ``train`` rows, select and report on val; ``depth_mode`` ``auto`` switches the
    depth stream off when the training rows have no depth (recorded in config.json)."""
    # BCE on Gaussians makes denormal gradients (~6x slower steps on CPU), so flush them while
    # training, and only then: the flag is process-wide and breaks code that needs IEEE
    # subnormals (hypothesis refuses to run under it).
    torch.set_flush_denormal(True)
    try:
        return _train_grounding(dataset_dir, run_dir, model_cfg, cfg, resume=resume, depth_mode=depth_mode)
    finally:
        torch.set_flush_denormal(False)


def _train_grounding(dataset_dir, run_dir, model_cfg: GroundingModelConfig, cfg: GroundingTrainConfig, *,
                     resume: bool, depth_mode: str) -> GroundingRunResult:
    ctx = init_distributed(cfg.device)
    run_dir = Path(run_dir)
    torch.manual_seed(cfg.seed)
    train_samples = load_grounding(dataset_dir, "train")
    if not train_samples:
        raise ValueError(f"dataset {dataset_dir}: no grounding rows in the 'train' split")
    eval_split, eval_samples = _eval_samples(dataset_dir, cfg.eval_split)
    mode = resolve_depth_mode(train_samples, depth_mode)
    text = build_text_encoder(model_cfg.text_encoder, model_cfg.clip_dir)
    model_cfg = dataclasses.replace(model_cfg, depth_mode=mode, text_dim=text.dim)
    model = TwoStreamGroundingNet(model_cfg)
    mean, std = model.encoder.mean, model.encoder.std
    size = (model_cfg.image_height, model_cfg.image_width)
    common = dict(mean=mean, std=std, depth_mode=mode, depth_max_m=model_cfg.depth_max_m, seed=cfg.seed)
    train_ds = GroundingTorchDataset(train_samples, text, size, augment=GroundingAugment(enabled=cfg.augment), **common)
    eval_ds = GroundingTorchDataset(eval_samples, text, size, **common)
    mhash = manifest_hash(dataset_dir)
    run_config = {"kind": "grounding", "model": model_cfg.to_dict(), "train": dataclasses.asdict(cfg),
                  "dataset": {"dir": str(Path(dataset_dir).resolve()), "manifest_hash": mhash,
                              "train_samples": len(train_ds), "eval_samples": len(eval_ds), "eval_split": eval_split,
                              "depth_zero_filled": train_ds.zero_filled}}
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.Adam(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    start, best = 0, float("inf")
    metrics_log = MetricsLog(run_dir, plot_keys=PLOT_KEYS)
    if resume:
        start, best = ckpt.resume_training(run_dir, "grounding", model, opt, mhash,
                                           truncate_log=metrics_log.truncate_after if ctx.is_main else None)
    if ctx.is_main:
        ckpt.write_run_config(run_dir, run_config)
    net = wrap_model(model, ctx)
    sampler = make_sampler(train_ds, ctx, shuffle=True, seed=cfg.seed)
    loader = DataLoader(train_ds, batch_size=cfg.batch_size, sampler=sampler, num_workers=cfg.num_workers)
    t0 = time.perf_counter()
    h, w = size
    for epoch in range(start, cfg.epochs):
        net.train()
        train_ds.set_epoch(epoch)
        set_sampler_epoch(sampler, epoch, cfg.seed)
        total, count = 0.0, 0
        bar = tqdm(loader, desc=f"grounding epoch {epoch + 1}/{cfg.epochs}", disable=not (cfg.progress and ctx.is_main),
                   leave=False)
        for b in bar:
            logits = net(b["rgb"].to(ctx.device), b["depth"].to(ctx.device), b["text"].to(ctx.device))
            loss = grounding_loss(logits, gaussian_targets(b["uv"].to(ctx.device), h, w, model_cfg.sigma_px))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += loss.detach().item() * len(b["uv"])
            count += len(b["uv"])
            bar.set_postfix(loss=f"{loss.item():.4f}")
        if ctx.is_main:
            metrics, _ = evaluate_grounding(unwrap(net), eval_ds, ctx.device)
            metrics_log.log({"epoch": epoch, "split": "train", "loss": total / max(count, 1)})
            metrics_log.log({"epoch": epoch, "split": eval_split, **metrics})
            log.info("epoch %d: train loss %.4f, %s px error median %.2f mean %.2f", epoch, total / max(count, 1),
                     eval_split, metrics["px_err_median"], metrics["px_err_mean"])
            best = ckpt.save_epoch(run_dir, "grounding", config=run_config, state_dict=unwrap(net).state_dict(),
                                   epoch=epoch, manifest_hash=mhash, metrics=metrics,
                                   score=metrics["px_err_mean"], best=best, optimizer=opt)
            metrics_log.maybe_plot()
        barrier(ctx)
    seconds = time.perf_counter() - t0
    final = {}
    if ctx.is_main:
        best_ck = ckpt.restore_best(run_dir, "grounding", model)
        final, preds = evaluate_grounding(model, eval_ds, ctx.device)
        final.update({"best_epoch": best_ck.epoch, "train_seconds": seconds})
        metrics_log.log({"epoch": cfg.epochs - 1, "split": f"final_{eval_split}",
                         **{k: v for k, v in final.items() if k != "train_seconds"}})
        ckpt.write_json_atomic(run_dir / "final_metrics.json", {"split": eval_split, **final})
        save_prediction_grid(model, eval_ds, run_dir / "val_grid.png", ctx.device, n=cfg.grid_size)
        metrics_log.plot()
    barrier(ctx)
    cleanup(ctx)
    return GroundingRunResult(run_dir, final, cfg.epochs - start, seconds, eval_split)
