"""Checkpoints: a run directory with ``config.json`` + tensor-only ``.pt`` files.

Layout of a run directory::

    config.json      # kind, schema version, model/train/data config, dataset manifest hash
    model.pt         # best-on-validation weights (what the robot loads)
    checkpoint.pt    # last epoch: weights + optimizer + RNG state, for --resume
    metrics.jsonl    # training.metrics_log
    curves.png, val_grid.png

The ``.pt`` files hold only tensors, numbers, strings and lists/dicts of them (configs are
stored as JSON text), so they load with ``torch.load(weights_only=True)``: no pickled code is
ever executed. :func:`load_grounding_model` and :func:`load_skill_policy` return
ready-to-infer predictors (see :mod:`training.predictors`).
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path

import torch

from kite_data import schema

log = logging.getLogger(__name__)

CHECKPOINT_FORMAT = 1
CONFIG_FILE = "config.json"
MODEL_FILE = "model.pt"
RESUME_FILE = "checkpoint.pt"
KINDS = ("grounding", "skill")


@dataclass(frozen=True)
class Checkpoint:
    """A loaded ``.pt`` file. ``config`` is the run config (see :func:`write_run_config`)."""

    kind: str
    schema_version: str
    config: dict
    state_dict: dict
    epoch: int
    manifest_hash: str
    metrics: dict
    optimizer: dict | None = None
    torch_rng: torch.Tensor | None = None
    best_score: float | None = None


def write_json_atomic(path: Path, obj) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)


def write_run_config(run_dir: str | Path, config: dict) -> Path:
    """``config.json``: must contain ``kind``; schema version and format are added."""
    if config.get("kind") not in KINDS:
        raise ValueError(f"run config kind must be one of {KINDS}, got {config.get('kind')!r}")
    path = Path(run_dir) / CONFIG_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path, {**config, "schema_version": schema.SCHEMA_VERSION, "format": CHECKPOINT_FORMAT})
    return path


def read_run_config(run_dir: str | Path) -> dict:
    path = Path(run_dir) / CONFIG_FILE
    if not path.exists():
        raise FileNotFoundError(f"not a training run directory (no {CONFIG_FILE}): {run_dir}")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: invalid JSON ({e})") from e


def save_checkpoint(path: str | Path, *, kind: str, config: dict, state_dict: dict, epoch: int,
                    manifest_hash: str, metrics: dict | None = None, optimizer: dict | None = None,
                    best_score: float | None = None) -> Path:
    """Write a tensor-only checkpoint atomically (tmp file + rename)."""
    path = Path(path)
    payload = {
        "format": CHECKPOINT_FORMAT, "kind": kind, "schema_version": schema.SCHEMA_VERSION,
        "config_json": json.dumps(config, sort_keys=True), "epoch": int(epoch),
        "manifest_hash": manifest_hash, "metrics_json": json.dumps(metrics or {}, sort_keys=True),
        "state_dict": {k: v.detach().cpu() for k, v in state_dict.items()},
    }
    if optimizer is not None:
        payload["optimizer"] = optimizer
        payload["torch_rng"] = torch.get_rng_state()
        payload["best_score"] = float("nan") if best_score is None else float(best_score)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)
    return path


def load_checkpoint(path: str | Path, expected_kind: str | None = None) -> Checkpoint:
    """Load with ``weights_only=True``; checks the format, kind and schema major version."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        raw = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises UnpicklingError, RuntimeError, EOFError, ...
        raise ValueError(f"{path}: not a loadable tensor-only checkpoint ({e})") from e
    if raw.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: checkpoint format {raw.get('format')!r}, expected {CHECKPOINT_FORMAT}")
    kind = raw.get("kind")
    if expected_kind is not None and kind != expected_kind:
        raise ValueError(f"{path}: is a {kind!r} checkpoint, expected {expected_kind!r}")
    version = str(raw.get("schema_version", ""))
    if version.split(".")[0] != schema.SCHEMA_VERSION.split(".")[0]:
        raise ValueError(f"{path}: schema_version={version!r} incompatible with {schema.SCHEMA_VERSION!r}")
    best = raw.get("best_score")
    return Checkpoint(kind=kind, schema_version=version, config=json.loads(raw["config_json"]),
                      state_dict=raw["state_dict"], epoch=int(raw["epoch"]), manifest_hash=raw["manifest_hash"],
                      metrics=json.loads(raw.get("metrics_json", "{}")), optimizer=raw.get("optimizer"),
                      torch_rng=raw.get("torch_rng"),
                      best_score=None if best is None or best != best else float(best))


def resume_training(run_dir: str | Path, kind: str, model: torch.nn.Module, optimizer: torch.optim.Optimizer,
                    manifest_hash: str, *, truncate_log=None) -> tuple[int, float]:
    """Restore ``run_dir/checkpoint.pt`` into ``model`` and ``optimizer`` (and torch's RNG) for
    ``--resume``; returns (first epoch to run, best validation score so far). Starts from scratch
    with a warning when there is no checkpoint yet. ``truncate_log(epoch)``, when given, drops
    metric lines written after the checkpoint's epoch (main rank only)."""
    path = Path(run_dir) / RESUME_FILE
    if not path.exists():
        log.warning("--resume: no %s yet, starting from scratch", path)
        return 0, float("inf")
    ck = load_checkpoint(path, kind)
    if ck.manifest_hash != manifest_hash:
        log.warning("resuming on a different dataset (manifest %s != %s)", ck.manifest_hash[:12], manifest_hash[:12])
    model.load_state_dict(ck.state_dict)
    optimizer.load_state_dict(ck.optimizer)
    if ck.torch_rng is not None:
        torch.set_rng_state(ck.torch_rng)
    if truncate_log is not None:
        truncate_log(ck.epoch)
    log.info("resumed from %s at epoch %d", path, ck.epoch + 1)
    return ck.epoch + 1, (ck.best_score if ck.best_score is not None else float("inf"))


def save_epoch(run_dir: str | Path, kind: str, *, config: dict, state_dict: dict, epoch: int, manifest_hash: str,
               metrics: dict, score: float, best: float, optimizer: torch.optim.Optimizer) -> float:
    """End-of-epoch checkpoints: ``model.pt`` when ``score`` (lower is better) beats ``best``,
    and always ``checkpoint.pt`` for --resume. Returns the new best score."""
    run_dir = Path(run_dir)
    if score < best:
        best = score
        save_checkpoint(run_dir / MODEL_FILE, kind=kind, config=config, state_dict=state_dict, epoch=epoch,
                        manifest_hash=manifest_hash, metrics=metrics)
    save_checkpoint(run_dir / RESUME_FILE, kind=kind, config=config, state_dict=state_dict, epoch=epoch,
                    manifest_hash=manifest_hash, metrics=metrics, optimizer=optimizer.state_dict(), best_score=best)
    return best


def restore_best(run_dir: str | Path, kind: str, model: torch.nn.Module) -> Checkpoint:
    """Load ``model.pt`` (the best-on-validation weights) into ``model`` for the final report."""
    path = Path(run_dir) / MODEL_FILE
    if not path.exists():
        raise RuntimeError(f"{run_dir}: no {MODEL_FILE}: no epoch ran (epochs already reached on --resume?)")
    ck = load_checkpoint(path, kind)
    model.load_state_dict(ck.state_dict)
    return ck


def load_grounding_model(run_dir: str | Path, device: str = "cpu", *, clip_dir: str | Path | None = None,
                         checkpoint: str = MODEL_FILE, text_encoder=None):
    """A :class:`training.predictors.GroundingPredictor` from a ``kite-train grounding`` run.
    ``clip_dir`` overrides the CLIP directory recorded in the config (moved checkpoints);
    ``text_encoder`` reuses an already loaded encoder of the same kind and width."""
    from training.grounding_model import GroundingModelConfig, TwoStreamGroundingNet
    from training.predictors import GroundingPredictor

    ck = load_checkpoint(Path(run_dir) / checkpoint, "grounding")
    mcfg = dict(ck.config["model"])
    if clip_dir is not None:
        mcfg["clip_dir"] = str(clip_dir)
    cfg = GroundingModelConfig.from_dict(mcfg)
    model = TwoStreamGroundingNet(cfg)
    model.load_state_dict(ck.state_dict)
    return GroundingPredictor(model, cfg, device=device, epoch=ck.epoch, manifest_hash=ck.manifest_hash,
                              text_encoder=text_encoder)


def load_skill_policy(run_dir: str | Path, device: str = "cpu", *, checkpoint: str = MODEL_FILE):
    """A :class:`training.predictors.SkillPolicy` from a ``kite-train skill`` run."""
    from training.pointnet2_model import PointNet2Config, PointNet2Seg
    from training.predictors import SkillPolicy
    from training.skill_data import SkillDataConfig

    ck = load_checkpoint(Path(run_dir) / checkpoint, "skill")
    cfg = PointNet2Config.from_dict(ck.config["model"])
    model = PointNet2Seg(cfg)
    model.load_state_dict(ck.state_dict)
    data_cfg = SkillDataConfig(**ck.config["data"])
    return SkillPolicy(model, cfg, data_cfg, skill=ck.config.get("skill", ""), device=device,
                       top_m=int(ck.config.get("train", {}).get("vote_top_m", 32)), epoch=ck.epoch,
                       manifest_hash=ck.manifest_hash)
