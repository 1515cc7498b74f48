"""Where training runs: one CPU, a GPU where one is present, several processes under ``torchrun``.

The same ``cell train`` command runs everywhere. :func:`placement` reads torch's own launcher's environment
(``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``, set by ``torchrun --nproc_per_node N``): with more than one
process it joins the process group (NCCL between GPUs, Gloo between CPU processes) and the model is
wrapped in :class:`~torch.nn.parallel.DistributedDataParallel` (:func:`wrap`), which averages the gradients
of every process at each step. Each process takes its own share of every epoch's windows
(:func:`shard`: the same permutation, every ``world``-th window, padded so that every process makes the same
number of steps — a process that stopped early would leave the others waiting in the all-reduce); the
validation runs whole on every process (so the early stop agrees), and only the first process writes
checkpoints and the manifest (:attr:`Placement.main`). One process on a machine with CUDA trains on the
GPU; ``device="cpu"`` insists on the CPU.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypeVar

import torch
from torch import nn

T = TypeVar("T")


@dataclass(frozen=True)
class Placement:
    """This process's device, its rank among ``world`` processes, and the backend joining them (None: one)."""

    device: torch.device
    rank: int = 0
    world: int = 1
    backend: str | None = None

    @property
    def main(self) -> bool:
        """Whether this process writes the run's files (rank 0)."""
        return self.rank == 0

    def describe(self) -> dict[str, object]:
        """What the manifest records."""
        return {"device": str(self.device), "world": self.world, "backend": self.backend,
                "cuda": torch.cuda.get_device_name(self.device) if self.device.type == "cuda" else None}


def placement(device: str | None = None) -> Placement:
    """This process's placement (module docstring); ``device`` "cpu" or "cuda" insists, None takes a GPU
    where CUDA has one. Raises ValueError for "cuda" without a GPU."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    cuda = torch.cuda.is_available() and device != "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda: torch sees no GPU")
    dev = torch.device(f"cuda:{local}" if cuda else "cpu")
    if cuda:
        torch.cuda.set_device(dev)
    backend = None
    if world > 1:
        backend = "nccl" if cuda else "gloo"
        if not torch.distributed.is_initialized():
            torch.distributed.init_process_group(backend=backend)
    return Placement(dev, rank, world, backend)


def wrap(model: nn.Module, where: Placement) -> nn.Module:
    """``model`` on its device, inside DistributedDataParallel when there are several processes."""
    model = model.to(where.device)
    if where.world == 1:
        return model
    ids = [where.device.index] if where.device.type == "cuda" else None
    return nn.parallel.DistributedDataParallel(model, device_ids=ids)


def unwrap(model: nn.Module) -> nn.Module:
    """The model inside a DistributedDataParallel wrapper (the model itself when there is none)."""
    inner = getattr(model, "module", model)
    assert isinstance(inner, nn.Module)
    return inner


def shard(order: Sequence[T], where: Placement) -> list[T]:
    """This process's share of an epoch's ``order``: every ``world``-th item from its rank, the order padded
    from its start to a multiple of ``world`` so that every process gets as many."""
    items = list(order)
    if where.world == 1 or not items:
        return items
    pad = (-len(items)) % where.world
    items += (items * (pad // len(items) + 1))[:pad]
    return items[where.rank::where.world]


def mean_over_processes(value: float, where: Placement) -> float:
    """The mean of ``value`` over every process (the value itself for one)."""
    if where.world == 1:
        return value
    t = torch.tensor([value], dtype=torch.float64, device=where.device)
    torch.distributed.all_reduce(t)
    return float(t.item()) / where.world


def close(where: Placement) -> None:
    """Leave the process group, if this process joined one."""
    if where.world > 1 and torch.distributed.is_initialized():
        torch.distributed.destroy_process_group()
