"""torchrun / DistributedDataParallel plumbing shared by the training stages.

Under ``torchrun`` (WORLD_SIZE > 1) the process group is initialised from the
environment (gloo on CPU, nccl on GPU); otherwise everything is a single-process no-op.
The agent's rollouts call several model methods per step rather than one ``forward``, so
its gradients are averaged explicitly with :func:`all_reduce_grads` after ``backward``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
import torch.nn as nn


@dataclass(frozen=True)
class DistContext:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    owns_group: bool = False  # we initialised the process group (and so destroy it)

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def barrier(self) -> None:
        if self.world_size > 1:
            dist.barrier()


def init_distributed(device_type: str) -> DistContext:
    """A DDP context from torchrun's env (WORLD_SIZE > 1), else a single-process one."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistContext()
    owns = not dist.is_initialized()
    if owns:
        dist.init_process_group(backend="nccl" if device_type == "cuda" else "gloo")
    return DistContext(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")), owns)


def device_for(ctx: DistContext, device: str) -> torch.device:
    """This rank's device: cuda:<local rank> under torchrun on GPU, else ``device``."""
    return torch.device(f"cuda:{ctx.local_rank}") if device == "cuda" and ctx.world_size > 1 else torch.device(device)


def all_reduce_grads(model: nn.Module, ctx: DistContext) -> None:
    """Average every parameter's gradient over the ranks (missing gradients count as 0)."""
    if ctx.world_size <= 1:
        return
    for p in model.parameters():
        if p.grad is None:
            p.grad = torch.zeros_like(p)
        dist.all_reduce(p.grad, op=dist.ReduceOp.SUM)
        p.grad /= ctx.world_size


def broadcast_parameters(model: nn.Module, ctx: DistContext) -> None:
    """Start every rank from rank 0's weights."""
    if ctx.world_size > 1:
        for t in model.state_dict().values():
            dist.broadcast(t, src=0)


def teardown(ctx: DistContext) -> None:
    if ctx.owns_group and dist.is_initialized():
        dist.destroy_process_group()
