"""Scripted-demonstration success per task over seeds (plan + joint replay, no rendering).

Usage::

    MUJOCO_GL=egl .venv/bin/python benchmarks/scripted_success.py [--seeds 50] [--first-seed 0] \
        [--tasks transfer_cube insertion] [--weld-solimp 0.9,0.95,0.001,0.5,2] [--no-sync]

``--weld-solimp`` and ``--no-sync`` override the tasks' planning settings (``Task.weld_solimp``,
``Task.sync_at``) for ablations; the mobile task plans with TransferCube's own settings.
"""

from __future__ import annotations

import argparse
import time
from collections import Counter

from _common import machine, table


def main() -> None:
    from sim_tasks.scripted import plan_episode, replay_episode
    from sim_tasks.tasks import TASKS, make_task

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=50, help="how many seeds")
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--tasks", nargs="+", default=sorted(TASKS))
    parser.add_argument("--weld-solimp", type=lambda s: tuple(float(v) for v in s.split(",")), default=None,
                        help="planning weld impedance for every task, e.g. 0.9,0.95,0.001,0.5,2")
    parser.add_argument("--no-sync", action="store_true", help="plan without syncing with the joint replay")
    args = parser.parse_args()
    print(machine())
    rows = []
    for name in args.tasks:
        task = make_task(name)
        if args.weld_solimp is not None:
            task.weld_solimp = args.weld_solimp
        if args.no_sync:
            task.sync_at = ()
        t0 = time.perf_counter()
        stages, failed = Counter(), []
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            ep = replay_episode(task, plan_episode(task, seed), cameras=())
            stages[ep.max_stage] += 1
            if not ep.success:
                failed.append(seed)
        ok = args.seeds - len(failed)
        rows.append([name, f"{ok}/{args.seeds} ({100 * ok / args.seeds:.0f}%)",
                     ", ".join(f"{k}: {v}" for k, v in sorted(stages.items())), str(failed or "-"),
                     f"{time.perf_counter() - t0:.0f}"])
    print()
    print(table(["task", "scripted success (replayed)", "highest stage: episodes", "failed seeds", "s"], rows))


if __name__ == "__main__":
    main()
