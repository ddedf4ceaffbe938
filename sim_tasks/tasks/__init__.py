"""The task registry: name -> Task class."""

from .aloha import Insertion, TransferCube

TASKS = {
    "transfer_cube": TransferCube,
    "insertion": Insertion,
}

__all__ = ["TASKS", "TransferCube", "Insertion", "make_task"]


def make_task(name: str):
    """A task instance by name (``transfer_cube``, ``insertion``, ...)."""
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; choose from {sorted(TASKS)}")
    return TASKS[name]()
