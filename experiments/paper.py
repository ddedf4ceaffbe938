"""The paper's Table III, the numbers every study here is read beside.

Success rates in %, 50 rollouts per cell in the paper, three stages per task named in our stage names
(``sim_tasks``' ``stage_names``): TransferCube's touched / lifted / transferred and Insertion's grasp /
contact / insert. One tuple per preset: TransferCube's three stages, then Insertion's.
"""

from __future__ import annotations

PAPER_STAGES = {"transfer_cube": ("touched", "lifted", "transferred"), "insertion": ("grasp", "contact", "insert")}
PAPER = {
    "act": (97, 90, 86, 93, 90, 32),
    "ema_act": (98, 96, 96, 92, 90, 40),
    "fe_ema_act": (100, 100, 100, 94, 94, 58),
    "ts_dwt_act": (100, 98, 98, 96, 92, 42),
    "ema_ts_dwt_act": (98, 96, 96, 92, 90, 36),
    "fewt": (100, 98, 98, 96, 94, 62),
}
PAPER_TASKS = tuple(PAPER_STAGES)  # the order of each PAPER tuple's stages


def paper_stages(preset: str, task: str) -> dict[str, int]:
    """The paper's ``{stage: %}`` for ``preset`` on ``task``."""
    if task not in PAPER_STAGES:
        raise ValueError(f"the paper's Table III has no task {task!r}; it has {PAPER_TASKS}")
    if preset not in PAPER:
        raise ValueError(f"the paper's Table III has no preset {preset!r}; it has {sorted(PAPER)}")
    first = 3 * PAPER_TASKS.index(task)
    return dict(zip(PAPER_STAGES[task], PAPER[preset][first:first + 3], strict=True))
