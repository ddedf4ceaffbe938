"""Software EGL and triton in one process: no import order crashes (one subprocess per order)."""

import os
import subprocess
import sys
import textwrap

import pytest

pytest.importorskip("mujoco")
pytestmark = [pytest.mark.slow, pytest.mark.mujoco]

RENDER_SIM_TASKS = """
import gymnasium as gym
import sim_tasks
env = gym.make("sim_tasks/TransferCube-v0", image_size=(48, 64))
obs, _ = env.reset(seed=0)
assert obs["images"]["top"].std() > 0
env.close()
"""
RENDER_GYM_ALOHA = """
import gymnasium as gym
import gym_aloha
aloha = gym.make("gym_aloha/AlohaTransferCube-v0")
aloha.reset(seed=0)
aloha.close()
"""
RENDER_DM_CONTROL = """
from dm_control import mujoco as dm_mujoco
xml = "<mujoco><worldbody><light pos='0 0 1'/><geom size='0.1'/></worldbody></mujoco>"
physics = dm_mujoco.Physics.from_xml_string(xml)
assert physics.render(32, 32).std() >= 0
"""
# What a LeRobot user's script does: LeRobot's ACT policy (torch) and LeRobot's own env factory
# (gym_aloha, rendering), then our tasks, then a compiled function.
LEROBOT = """
import torch
from lerobot.envs.configs import AlohaEnv
from lerobot.envs.factory import make_env
from lerobot.policies.act.modeling_act import ACTPolicy
vec = make_env(AlohaEnv(task="AlohaTransferCube-v0"), n_envs=1)["aloha"][0]
obs, _ = vec.reset(seed=0)
assert obs["pixels"]["top"].std() > 0
vec.close()
"""
COMPILE = """
import torch
f = torch.compile(lambda x: torch.sin(x) * 2 + 1)
x = torch.randn(16)
torch.testing.assert_close(f(x), torch.sin(x) * 2 + 1)
"""
ORDERS = {
    "gym_aloha renders, then sim_tasks": RENDER_GYM_ALOHA + RENDER_SIM_TASKS + COMPILE,
    "dm_control renders, then sim_tasks": RENDER_DM_CONTROL + RENDER_SIM_TASKS + COMPILE,
    "sim_tasks, then gym_aloha, then torch.compile": RENDER_SIM_TASKS + RENDER_GYM_ALOHA + COMPILE,
    "torch.compile after rendering": "import torch\n" + RENDER_SIM_TASKS + COMPILE,
    "lerobot (policy and env factory), then sim_tasks, then torch.compile": LEROBOT + RENDER_SIM_TASKS + COMPILE,
}


@pytest.mark.parametrize("order", sorted(ORDERS))
def test_import_order_is_safe(order):
    if order.startswith("lerobot"):
        pytest.importorskip("lerobot")
    script = textwrap.dedent(ORDERS[order]) + "\nprint('ORDER-OK')\n"
    env = dict(os.environ, MUJOCO_GL="egl")
    env.pop("TORCHINDUCTOR_COMPILE_THREADS", None)  # the compile as a user's process runs it: in inductor's pool
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300, env=env)
    assert res.returncode == 0 and "ORDER-OK" in res.stdout, (res.returncode, res.stderr[-3000:])


def test_blocked_triton_says_why():
    script = RENDER_GYM_ALOHA + """
import sim_tasks
try:
    import triton
except ImportError as err:
    print("BLOCKED:", err)
"""
    env = dict(os.environ, MUJOCO_GL="egl")
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    if "BLOCKED:" not in res.stdout:
        pytest.skip("this machine's EGL does not use llvmpipe: triton needs no guard")
    assert "Import sim_tasks, or triton, before anything renders" in res.stdout
