"""torchrun-ready DDP plumbing: gloo on CPU, nccl on CUDA; single-process when not launched.

Launch any training command under ``torchrun --nproc-per-node N -m training.cli ...`` (or
``python -m torch.distributed.run``): :func:`init_distributed` reads the ``RANK`` /
``WORLD_SIZE`` / ``LOCAL_RANK`` variables torchrun sets. BatchNorm becomes SyncBatchNorm only
with CUDA (it raises on CPU modules).
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import Dataset, DistributedSampler, RandomSampler, SequentialSampler

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DistContext:
    """This process's place in the job. ``is_main`` = rank 0 (writes files, shows progress)."""

    rank: int
    world_size: int
    local_rank: int
    device: torch.device

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def resolve_device(requested: str = "auto") -> torch.device:
    if requested == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(requested)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise RuntimeError(f"--device {requested}: CUDA is not available on this machine")
    return dev


def init_distributed(device: str = "auto") -> DistContext:
    """Join the torchrun process group if launched by torchrun, else a 1-process context."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    dev = resolve_device(device)
    if world > 1:
        if dev.type == "cuda":
            dev = torch.device("cuda", local)
            torch.cuda.set_device(dev)
        if not dist.is_initialized():
            dist.init_process_group(backend="nccl" if dev.type == "cuda" else "gloo")
        log.info("rank %d/%d on %s", rank, world, dev)
    return DistContext(rank, world, local, dev)


def wrap_model(model: nn.Module, ctx: DistContext) -> nn.Module:
    """DDP-wrap for multi-process runs (SyncBatchNorm only on CUDA); identity otherwise."""
    model = model.to(ctx.device)
    if not ctx.distributed:
        return model
    if ctx.device.type == "cuda":
        model = nn.SyncBatchNorm.convert_sync_batchnorm(model)
        return nn.parallel.DistributedDataParallel(model, device_ids=[ctx.device.index])
    return nn.parallel.DistributedDataParallel(model, find_unused_parameters=False)


def unwrap(model: nn.Module) -> nn.Module:
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model


def make_sampler(dataset: Dataset, ctx: DistContext, *, shuffle: bool, seed: int):
    """Deterministic order: DistributedSampler (call ``set_epoch``) or a seeded RandomSampler."""
    if ctx.distributed:
        return DistributedSampler(dataset, num_replicas=ctx.world_size, rank=ctx.rank, shuffle=shuffle,
                                  seed=seed, drop_last=False)
    if shuffle:
        return RandomSampler(dataset, generator=torch.Generator().manual_seed(seed))
    return SequentialSampler(dataset)


def set_sampler_epoch(sampler, epoch: int, seed: int) -> None:
    """Same shuffled order for the same (seed, epoch), also after a resume."""
    if isinstance(sampler, DistributedSampler):
        sampler.set_epoch(epoch)
    elif isinstance(sampler, RandomSampler) and sampler.generator is not None:
        sampler.generator.manual_seed(seed * 100_003 + epoch)


def barrier(ctx: DistContext) -> None:
    if ctx.distributed:
        dist.barrier()


def cleanup(ctx: DistContext) -> None:
    if ctx.distributed and dist.is_initialized():
        dist.destroy_process_group()
