"""Replay our scripted episodes in gym-aloha's own environments: the stage rewards must agree.

gym-aloha (dm_control physics, the same scene files) is the independent reference for ACT's
TransferCube and Insertion rewards. Its rendering is switched off for speed.
"""

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")
pytest.importorskip("gym_aloha")
pytestmark = pytest.mark.mujoco


def _gym_aloha_rewards(env_id, pose, actions, monkeypatch):
    from sim_tasks.egl_guard import guard_triton

    guard_triton()  # before dm_control opens an EGL context (see its note), whatever ran before
    import gym_aloha  # noqa: F401 - registers the environments
    import gym_aloha.env as aloha_env
    from dm_control.mujoco import Physics

    def no_render(self, height=480, width=640, camera_id=-1):
        return np.zeros((1, 1, 3), np.uint8)

    monkeypatch.setattr(Physics, "render", no_render)
    if "TransferCube" in env_id:
        monkeypatch.setattr(aloha_env, "sample_box_pose", lambda seed=None: pose.copy())
    else:
        monkeypatch.setattr(aloha_env, "sample_insertion_pose", lambda seed=None: (pose[:7].copy(), pose[7:].copy()))
    env = gym.make(env_id, max_episode_steps=len(actions)).unwrapped
    env.reset(seed=0)
    rewards = []
    for a in actions:
        _, r, terminated, _, _ = env.step(np.asarray(a, dtype=np.float64))
        rewards.append(r)
    env.close()
    return np.asarray(rewards, dtype=np.float64)


@pytest.mark.slow
@pytest.mark.parametrize("task_name, env_id, seeds", [
    ("transfer_cube", "gym_aloha/AlohaTransferCube-v0", [0, 1]),
    ("insertion", "gym_aloha/AlohaInsertion-v0", [1]),
])
def test_stage_rewards_equal_gym_aloha_step_by_step(task_name, env_id, seeds, monkeypatch):
    from sim_tasks.scripted import plan_episode, replay_episode
    from sim_tasks.tasks import make_task

    task = make_task(task_name)
    for seed in seeds:
        ep = replay_episode(task, plan_episode(task, seed), cameras=())
        assert ep.success, (seed, ep.max_stage)  # every stage visited, the last one included
        ref = _gym_aloha_rewards(env_id, ep.env_state[0], ep.action, monkeypatch)
        np.testing.assert_array_equal(ep.reward, ref)
