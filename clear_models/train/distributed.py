"""Multi-process training under ``torchrun``: DDP over gloo (CPU) or nccl (GPU), nothing otherwise.

``torchrun --nproc_per_node 2 -m pipelines.cli train vae --dataset D`` sets RANK / WORLD_SIZE;
each process reads its share of the batches (ArrayBatches by stride, ParquetStream by row group),
DDP averages the gradients, and rank 0 alone writes checkpoints, logs and the exported model.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist


@dataclass(frozen=True)
class Processes:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0  # the GPU of this process on its node (torchrun's LOCAL_RANK)

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def setup(device: str = "cpu") -> Processes:
    """Join the process group torchrun describes (env://); a plain run is one process. The backend follows
    where the tensors are, not what the machine has: NCCL for a CUDA run (each process on its LOCAL_RANK
    GPU), gloo for a CPU one — NCCL cannot reduce CPU tensors."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    if world <= 1:
        return Processes()
    cuda = torch.device(device).type == "cuda"
    if cuda:
        torch.cuda.set_device(local)
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if cuda else "gloo")
    return Processes(dist.get_rank(), dist.get_world_size(), local)


def wrap(model: torch.nn.Module, processes: Processes) -> torch.nn.Module:
    """DDP around a model already on its device (a CUDA model gets ``device_ids`` = its GPU)."""
    if not processes.distributed:
        return model
    from torch.nn.parallel import DistributedDataParallel

    from clear_models.device import device_of

    device = device_of(model)
    return DistributedDataParallel(model, device_ids=[device] if device.type == "cuda" else None)


def gather(value, processes: Processes) -> list:
    """Every rank's ``value`` (picklable), in rank order, on every rank."""
    if not processes.distributed:
        return [value]
    out = [None] * processes.world_size
    dist.all_gather_object(out, value)
    return out


def barrier(processes: Processes) -> None:
    if processes.distributed:
        dist.barrier()


def teardown(processes: Processes) -> None:
    if processes.distributed and dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()
