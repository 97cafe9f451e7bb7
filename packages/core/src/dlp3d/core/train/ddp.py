"""Multi-process data-parallel training (torch DDP) under ``torchrun``.

``torchrun --nproc-per-node N dlp3d-eval train ...`` starts N processes with ``RANK``, ``WORLD_SIZE`` and
``LOCAL_RANK`` set; :func:`init_distributed` then joins the process group (gloo on CPU, NCCL on CUDA, one
GPU per process chosen by ``LOCAL_RANK``).

``TrainConfig.batch_size`` is the GLOBAL batch. Every process computes the same global batch of a step (see
:func:`dlp3d.core.train.trainer.batch_indices`) and takes its contiguous 1/N shard; DDP averages the
gradients, so N processes follow the trajectory of one process with the same global batch: exactly for
losses that are a mean over samples, up to floating-point summation order. (A loss that computes a batch
statistic, e.g. a class-balance weight, sees the shard instead of the whole batch.)

Only rank 0 writes checkpoints, metrics and the progress bar.
"""

from __future__ import annotations

import datetime
import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

__all__ = [
    "DistInfo",
    "init_distributed",
    "shard",
    "all_mean",
    "barrier",
    "gather_objects",
    "broadcast_object",
    "shutdown",
]


@dataclass(frozen=True)
class DistInfo:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    initialized_here: bool = False

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1


def init_distributed(device: torch.device) -> DistInfo:
    """Joins the process group if launched by torchrun (``WORLD_SIZE`` > 1); a no-op for one process."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistInfo()
    rank = int(os.environ["RANK"])
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    if dist.is_initialized():
        return DistInfo(dist.get_rank(), dist.get_world_size(), local_rank, False)
    backend = "nccl" if device.type == "cuda" else "gloo"
    if device.type == "cuda":
        torch.cuda.set_device(local_rank)
    dist.init_process_group(backend=backend, timeout=datetime.timedelta(minutes=30))
    return DistInfo(rank, world, local_rank, True)


def shard(indices: list[int], info: DistInfo) -> list[int]:
    """This process's contiguous, equal-sized part of a global batch (``len(indices)`` % world == 0)."""
    if not info.enabled:
        return indices
    n = len(indices) // info.world_size
    return indices[info.rank * n : (info.rank + 1) * n]


def all_mean(t: torch.Tensor, info: DistInfo) -> torch.Tensor:
    """Mean of ``t`` over processes (identity for one process)."""
    if not info.enabled:
        return t
    t = t.clone()
    dist.all_reduce(t, op=dist.ReduceOp.SUM)
    return t / info.world_size


def barrier(info: DistInfo) -> None:
    if info.enabled:
        dist.barrier()


def gather_objects(obj, info: DistInfo) -> list:
    """Every process's ``obj`` (a picklable value), in rank order, returned in every process."""
    if not info.enabled:
        return [obj]
    out = [None] * info.world_size
    dist.all_gather_object(out, obj)
    return out


def broadcast_object(obj, info: DistInfo):
    """Rank 0's ``obj`` in every process."""
    if not info.enabled:
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=0)
    return box[0]


def shutdown(info: DistInfo) -> None:
    if info.initialized_here and dist.is_initialized():
        dist.destroy_process_group()
