"""Simulation speed: sim_tasks control steps vs gym-aloha's ``env.step``, and recording throughput.

Usage::

    MUJOCO_GL=egl .venv/bin/python benchmarks/bench_sim.py [--steps 100]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
import warnings

from _common import machine, table

os.environ.setdefault("MUJOCO_GL", "egl")


def _steps_per_second(env, steps: int, action_fn) -> float:
    obs, _ = env.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(steps):
        obs, *_ = env.step(action_fn(obs))
    return steps / (time.perf_counter() - t0)


def ours(steps: int) -> list[list[str]]:
    from sim_tasks import make_env

    rows = []
    for size in [(480, 640), (120, 160)]:
        three = ("top", "left_wrist", "right_wrist")
        for cams, samples in [((), None), (("top",), None), (("top",), 0), (three, None)]:
            env = make_env("transfer_cube", cameras=cams, image_size=size)
            scene_samples = int(env.model.vis.quality.offsamples)  # gym-aloha's scene.xml: 4
            if samples is not None:  # before the first frame creates the renderer's offscreen buffer
                env.model.vis.quality.offsamples = samples
            hold = None

            def act(obs, env=env):
                nonlocal hold
                hold = obs["qpos"] if hold is None else hold
                return hold

            sps = _steps_per_second(env, steps, act)
            env.close()
            aa = "" if samples is None else f", offsamples {samples} (the scene's: {scene_samples})"
            rows.append([f"sim_tasks TransferCube-v0, {len(cams)} camera(s){aa}", f"{size[0]}x{size[1]}",
                         f"{sps:.1f}", f"{1e3 / sps:.1f}"])
    return rows


def gym_aloha(steps: int) -> list[list[str]]:
    import gym_aloha  # noqa: F401
    import gymnasium as gym

    env = gym.make("gym_aloha/AlohaTransferCube-v0", obs_type="pixels_agent_pos", max_episode_steps=10**6)
    hold = None

    def act(obs):
        nonlocal hold
        hold = obs["agent_pos"] if hold is None else hold
        return hold

    sps = _steps_per_second(env, steps, act)
    env.close()
    return [["gym-aloha AlohaTransferCube-v0 (renders top, angle, vis; shadows on)", "480x640", f"{sps:.2f}",
             f"{1e3 / sps:.0f}"]]


def recording(episodes: int, workers: int) -> list[list[str]]:
    from sim_tasks.recording import RecordConfig, record

    rows = []
    for size in [(480, 640), (120, 160)]:
        with tempfile.TemporaryDirectory() as d:
            s = record(RecordConfig(task="transfer_cube", episodes=episodes, out=d, image_size=size,
                                    workers=workers, progress=False))
            rows.append([f"record transfer_cube, top camera, {workers} worker(s)", f"{size[0]}x{size[1]}",
                         f"{60 * episodes / s.seconds:.2f} episodes/min",
                         f"{s.size_bytes / episodes / 1e6:.0f} MB/episode"])
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--aloha-steps", type=int, default=20)
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    warnings.filterwarnings("ignore")
    print(machine())
    rows = ours(args.steps) + gym_aloha(args.aloha_steps)
    print()
    print(table(["environment", "image", "steps/s", "ms/step"], rows))
    ref = float(rows[-1][2])
    one_cam = float(rows[1][2])
    print(f"\none camera at 480x640: {one_cam / ref:.1f}x gym-aloha's steps/s")
    print()
    print(table(["recording", "image", "throughput", "size"], recording(args.episodes, args.workers)))


if __name__ == "__main__":
    main()
