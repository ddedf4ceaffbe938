"""Figures of the cameras along a scripted demonstration: the top and wrist cameras with gym-aloha's
wrist cameras (20 degrees, level with the world) beside ours (``sim_tasks.constants.WRIST_FOVY``,
fixed to the grippers); with ``--zoom``, the top camera beside ``top_zoom``.

    MUJOCO_GL=egl .venv/bin/python scripts/wrist_cameras.py --task insertion \
        --out docs/figures/wrist_cameras_insertion.png
    MUJOCO_GL=egl .venv/bin/python scripts/wrist_cameras.py --task insertion --zoom \
        --out docs/figures/top_zoom_insertion.png
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
from PIL import Image

from fewt_io.atomic import atomic_write
from sim_tasks.constants import WRIST_FOVY
from sim_tasks.scripted import plan_episode
from sim_tasks.seeds import TRAIN
from sim_tasks.tasks import make_task

CAMERAS = ("top", "left_wrist", "right_wrist")


def strip(task_name: str, seed: int, steps: list[int], image_size: tuple[int, int], zoom: bool = False) -> np.ndarray:
    """Rows: ``steps``; columns: the three cameras with gym-aloha's wrist cameras, then with ours
    (with ``zoom``: ``top``, then ``top_zoom``)."""
    task = make_task(task_name)
    plan = plan_episode(task, seed)
    views = [(("top",), WRIST_FOVY), (("top_zoom",), WRIST_FOVY)] if zoom else [(CAMERAS, None), (CAMERAS, WRIST_FOVY)]
    halves = []
    for cameras, fovy in views:
        env = task.make_env(cameras=cameras, image_size=image_size, terminate_on_success=False, wrist_fovy=fovy)
        try:
            obs, _ = env.reset(options={"env_state": plan.env_state})
            rows = []
            for t, action in enumerate(plan.joint_actions):
                if t in steps:
                    rows.append(np.concatenate([obs["images"][c] for c in cameras], axis=1))
                obs, *_ = env.step(action)
        finally:
            env.close()
        halves.append(np.concatenate(rows, axis=0))
    gap = np.full((halves[0].shape[0], 8, 3), 255, np.uint8)
    return np.concatenate([halves[0], gap, halves[1]], axis=1)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="transfer_cube")
    p.add_argument("--seed", type=int, default=TRAIN.start + 3, help="a training-range seed")
    p.add_argument("--steps", type=int, nargs="+", default=[0, 100, 200, 280])
    p.add_argument("--zoom", action="store_true", help="top beside top_zoom instead of the wrist cameras")
    p.add_argument("--out", required=True)
    args = p.parse_args()
    if args.seed not in TRAIN:
        raise SystemExit(f"--seed {args.seed} is outside the training range [{TRAIN.start}, {TRAIN.stop})")
    image = strip(args.task, args.seed, args.steps, (120, 160), args.zoom)
    atomic_write(args.out, lambda tmp: Image.fromarray(image).save(tmp, format="PNG"))
    sys.stdout.write(f"{args.out}\n")


if __name__ == "__main__":
    main()
