"""The task registry: name -> Task class."""

from .aloha import Insertion, TransferCube
from .building_blocks import BuildingBlocks
from .drawer_storage import DrawerStorage
from .lifted_curtain import LiftedCurtain
from .mobile import MobileTransferCube
from .strip_transfer import StripTransfer

TASKS = {
    "transfer_cube": TransferCube,
    "insertion": Insertion,
    "building_blocks": BuildingBlocks,
    "drawer_storage": DrawerStorage,
    "strip_transfer": StripTransfer,
    "lifted_curtain": LiftedCurtain,
    "mobile_transfer_cube": MobileTransferCube,
}

__all__ = [
    "TASKS",
    "BuildingBlocks",
    "DrawerStorage",
    "Insertion",
    "LiftedCurtain",
    "MobileTransferCube",
    "StripTransfer",
    "TransferCube",
    "make_task",
]


def make_task(name: str):
    """A task instance by name (``transfer_cube``, ``insertion``, ...)."""
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; choose from {sorted(TASKS)}")
    return TASKS[name]()
