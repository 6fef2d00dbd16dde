"""Data-parallel training under `torchrun`: one process per device, gradients averaged.

`torchrun --nproc_per_node=N ...` sets WORLD_SIZE, RANK and the rendezvous; `init_from_env`
then joins the group (gloo on CPU, nccl on GPU). Every rank draws the same order of samples from
the same seed and takes its share of each global batch, so N processes train on the same global
batches as one process would. Without torchrun, nothing here does anything.
"""

from __future__ import annotations

import os

import torch
import torch.distributed as dist
from torch import nn


def init_from_env(device: str) -> bool:
    """Join the process group torchrun describes; False when not launched by torchrun."""
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1:
        return False
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.startswith("cuda") else "gloo")
    if device.startswith("cuda"):
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
    return True


def rank_and_size() -> tuple[int, int]:
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def is_main() -> bool:
    return rank_and_size()[0] == 0


def wrap(module: nn.Module) -> nn.Module:
    """DistributedDataParallel around `module` when running in a group; `module` otherwise."""
    if rank_and_size()[1] == 1:
        return module
    return nn.parallel.DistributedDataParallel(module)


def total(*values: float) -> list[float]:
    """Sums over all ranks (for the loss and sample counts each rank saw)."""
    if rank_and_size()[1] == 1:
        return list(values)
    t = torch.tensor(values, dtype=torch.float64)
    dist.all_reduce(t)
    return t.tolist()


def shutdown() -> None:
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()
