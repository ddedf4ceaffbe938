"""Training beside other work: 150 steps of the cpu recipe alone, beside a busy process, beside a torch job.

Each row runs ``fewt train --scale cpu --steps 150`` as a user would (wall time from the command's
start, start-up included) in three conditions:

- alone;
- beside one single-threaded busy process (a Python spin loop: a notebook cell, a recording worker);
- beside a second two-thread torch job (matrix products, as a second training run or an evaluation).

The other process starts in its own session, as one started from another terminal, a notebook
server or a scheduler does: with the kernel's autogroup scheduling (on by default) the CPU is then
shared between sessions, not between threads. ``--same-session`` keeps it in the benchmark's session,
where each thread gets an equal share.

Rows: the defaults (``TrainConfig.share_cpu``: the thread count follows the cores other processes
leave free), ``--no-share-cpu`` (a fixed thread count, the behaviour before), and any
``--compare NAME=VALUE[,NAME=VALUE]`` environment of the training process (e.g. libgomp's wait
policy), all in one run. Goal: at least 40% of the speed alone in both shared cases, without losing
speed alone.

    MUJOCO_GL=egl .venv/bin/python benchmarks/bench_shared_cpu.py [--compare OMP_WAIT_POLICY=PASSIVE]
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import ROOT, machine, table

BUSY = "while True: pass"
TORCH_JOB = ("import torch; torch.set_num_threads(2); a = torch.randn(512, 512)\n"
             "while True: a = torch.tanh(a @ a / 512)")


def record(out: Path) -> None:
    """Two TransferCube demonstrations at the cpu recipe's 120x160 (the step time does not depend on how many)."""
    subprocess.run([sys.executable, "-m", "fewt_policy.cli", "record", "--task", "transfer_cube", "--episodes", "2",
                    "--out", str(out), "--size", "120x160"], check=True, capture_output=True, cwd=ROOT)


def train_seconds(data: Path, out: Path, steps: int, env: dict[str, str], args: list[str],
                  beside: str | None, own_session: bool, timeout: float) -> float | None:
    """Wall seconds of one ``fewt train`` run, with ``beside`` (Python code) running in another process;
    None when it ran past ``timeout``."""
    other = subprocess.Popen([sys.executable, "-c", beside], start_new_session=own_session) if beside else None
    try:
        time.sleep(1.0 if beside else 0.0)  # let the other process reach its loop
        t0 = time.perf_counter()
        try:
            subprocess.run([sys.executable, "-m", "fewt_policy.cli", "train", "--preset", "fewt", "--scale", "cpu",
                            "--data", str(data), "--out", str(out), "--steps", str(steps), "--overwrite",
                            "--val-every", str(10 * steps), "--save-every", str(10 * steps), *args],
                           check=True, capture_output=True, cwd=ROOT, env={**os.environ, **env}, timeout=timeout)
        except subprocess.TimeoutExpired:
            return None
        return time.perf_counter() - t0
    finally:
        if other is not None:
            other.kill()
            other.wait()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=150)
    parser.add_argument("--compare", action="append", default=[], metavar="NAME=VALUE[,NAME=VALUE]",
                        help="an environment of the training process to add as a row (repeatable)")
    parser.add_argument("--timeout", type=float, default=600, help="seconds a training run may take")
    parser.add_argument("--same-session", action="store_true",
                        help="run the other process in this session (threads share the CPU equally)")
    args = parser.parse_args()
    # a SIGTERM (kill, a scheduler) unwinds through the finally blocks, so no busy process outlives the run
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    settings = [("defaults", {}, []), ("--no-share-cpu", {}, ["--no-share-cpu"])]
    for c in args.compare:
        env = dict(kv.split("=", 1) for kv in c.split(","))
        settings.append((" ".join(f"{k}={v}" for k, v in env.items()) + " --no-share-cpu", env, ["--no-share-cpu"]))
    conditions = {"alone": None, "beside a busy process": BUSY, "beside a 2-thread torch job": TORCH_JOB}
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "data"
        record(data)
        rows = []
        for label, env, extra in settings:
            times = {name: train_seconds(data, Path(tmp) / "run", args.steps, env, extra, code,
                                         not args.same_session, args.timeout)
                     for name, code in conditions.items()}
            alone = times["alone"]
            rows.append([label] + [f"> {args.timeout:.0f} s (< {alone / args.timeout:.0%})" if t is None
                                   else f"{t:.0f} s ({alone / t:.0%})" for t in times.values()])
    print(machine())
    where = "in this session" if args.same_session else "in its own session"
    print(f"{args.steps} steps of fewt --scale cpu, wall time of fewt train (speed relative to alone); "
          f"the other process {where}")
    print(table(["training environment", *conditions], rows))


if __name__ == "__main__":
    main()
