"""This process's place in a torchrun job, and the device it trains on."""
from __future__ import annotations

import dataclasses
import os

import torch

__all__ = ["DistInfo", "pick_device"]


@dataclasses.dataclass
class DistInfo:
    """This process's place in a torchrun job (rank 0 of 1 without torchrun)."""

    rank: int = 0
    local_rank: int = 0
    world_size: int = 1

    @classmethod
    def from_env(cls) -> "DistInfo":
        try:
            return cls(int(os.environ.get("RANK", 0)), int(os.environ.get("LOCAL_RANK", 0)),
                       int(os.environ.get("WORLD_SIZE", 1)))
        except ValueError as e:
            raise ValueError(f"pointfusion train: RANK/LOCAL_RANK/WORLD_SIZE must be integers ({e})") from e

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def pick_device(name: str, info: DistInfo) -> torch.device:
    """The device of ``device = name`` for this process (under torchrun: ``cuda:LOCAL_RANK``)."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ValueError(f"pointfusion train: device={name!r} but CUDA is not available "
                             f"(torch {torch.__version__}, CUDA build {torch.version.cuda})")
        if info.distributed or name == "cuda":
            return torch.device("cuda", info.local_rank if info.distributed else torch.cuda.current_device())
        return torch.device(name)
    return torch.device("cpu")
