"""The task registry: name -> Task class."""

from .aloha import Insertion, TransferCube
from .building_blocks import BuildingBlocks

TASKS = {
    "transfer_cube": TransferCube,
    "insertion": Insertion,
    "building_blocks": BuildingBlocks,
}

__all__ = ["TASKS", "BuildingBlocks", "TransferCube", "Insertion", "make_task"]


def make_task(name: str):
    """A task instance by name (``transfer_cube``, ``insertion``, ...)."""
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; choose from {sorted(TASKS)}")
    return TASKS[name]()
