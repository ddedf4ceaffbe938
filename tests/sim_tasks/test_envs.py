"""Environments: registration, reset/step/render, stage logic on constructed states, determinism."""

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import sim_tasks
from sim_tasks.assets import aloha_assets_dir
from sim_tasks.constants import LEFT_FINGER, RIGHT_FINGER, START_ARM_POSE
from sim_tasks.envs import BimanualEEEnv, BimanualEnv
from sim_tasks.tasks import TASKS, make_task

pytestmark = pytest.mark.mujoco


def test_registry_matches_tasks():
    # sim_tasks.catalog owns the episode lengths: the task classes and the registered specs read them there.
    for name, task in sim_tasks.ENVS.items():
        assert make_task(task).episode_len == sim_tasks.EPISODE_LEN[task]
        assert gym.spec(f"sim_tasks/{name}-v0").max_episode_steps == sim_tasks.EPISODE_LEN[task]
        assert (f"sim_tasks/{name}EE-v0" in gym.registry) != make_task(task).mobile
    assert set(sim_tasks.ENVS.values()) == set(TASKS) == set(sim_tasks.EPISODE_LEN)
    # ACT's sim episodes are 400 steps (its constants.py, SIM_TASK_CONFIGS); the mobile task adds its drive.
    assert make_task("transfer_cube").episode_len == make_task("insertion").episode_len == 400
    mobile = make_task("mobile_transfer_cube")
    assert mobile.episode_len == mobile.drive_steps + 400 and mobile.drive_steps > 0


def test_scene_comes_from_the_installed_gym_aloha():
    import gym_aloha

    assert str(aloha_assets_dir()).startswith(str(__import__("pathlib").Path(gym_aloha.__file__).parent))


@pytest.mark.parametrize("name", sorted(sim_tasks.ENVS))
def test_every_task_resets_steps_and_renders(name):
    env = gym.make(f"sim_tasks/{name}-v0", cameras=("top", "left_wrist"), image_size=(60, 80))
    obs, info = env.reset(seed=3)
    assert obs["qpos"].shape == (14,) and obs["qvel"].shape == (14,)
    assert set(obs["images"]) == {"top", "left_wrist"}
    assert obs["images"]["top"].shape == (60, 80, 3) and obs["images"]["top"].dtype == np.uint8
    assert obs["images"]["top"].std() > 0  # not blank
    np.testing.assert_allclose(obs["qpos"][:6], START_ARM_POSE[:6])
    action = np.concatenate([obs["qpos"], np.zeros(env.action_space.shape[0] - 14)])
    obs, reward, terminated, truncated, info = env.step(action)
    assert {"stage", "is_success", "env_state"} <= set(info) and reward == 0
    assert env.spec.max_episode_steps == sim_tasks.EPISODE_LEN[sim_tasks.ENVS[name]]
    env.close()


def test_no_cameras_means_no_renderer():
    env = BimanualEnv(make_task("transfer_cube"), cameras=())
    obs, _ = env.reset(seed=0)
    env.step(obs["qpos"])
    assert "images" not in obs and env._renderer is None
    env.close()


def test_del_needs_no_module_globals(monkeypatch):
    # At interpreter exit a module's globals may be None before its objects are collected; __del__
    # then must not look any of them up (an evaluation worker printed an AttributeError from it).
    import sim_tasks.envs as envs

    env = BimanualEnv(make_task("transfer_cube"), cameras=())
    env.close()
    monkeypatch.setattr(envs, "contextlib", None)
    env.__del__()  # raises AttributeError if it reaches for contextlib


def test_same_seed_same_state_and_env_state_option():
    env = BimanualEnv(make_task("insertion"), cameras=())
    _, a = env.reset(seed=11)
    _, b = env.reset(seed=11)
    _, c = env.reset(seed=12)
    np.testing.assert_array_equal(a["env_state"], b["env_state"])
    assert not np.allclose(a["env_state"], c["env_state"])
    _, d = env.reset(options={"env_state": a["env_state"]})
    np.testing.assert_array_equal(d["env_state"], a["env_state"])
    env.close()


@pytest.mark.parametrize("seed", range(20))
def test_object_randomisation_ranges(seed):
    rng = np.random.default_rng(seed)
    box = make_task("transfer_cube").sample_env_state(rng)
    assert 0.0 <= box[0] <= 0.2 and 0.4 <= box[1] <= 0.6 and box[2] == 0.05
    peg_socket = make_task("insertion").sample_env_state(rng)
    assert 0.1 <= peg_socket[0] <= 0.2 and -0.2 <= peg_socket[7] <= -0.1


def _place(env, xyz):
    env.reset(options={"env_state": np.array([*xyz, 1, 0, 0, 0])})


def test_transfer_stage_logic_on_constructed_states():
    env = BimanualEnv(make_task("transfer_cube"), cameras=())
    _place(env, (0.1, 0.5, 0.02))
    mujoco.mj_step1(env.model, env.data)
    assert env.task.stage(env) == 0  # resting on the table, untouched
    # Constructed contacts: override the contact list the stage logic reads.
    cases = [
        ({("red_box", RIGHT_FINGER), ("red_box", "table")}, 1),
        ({("red_box", RIGHT_FINGER)}, 2),
        ({("red_box", LEFT_FINGER), ("red_box", "table")}, 3),
        ({("red_box", LEFT_FINGER)}, 4),
        ({(RIGHT_FINGER, "red_box")}, 0),  # ACT and gym-aloha only count the (box, finger) order
    ]
    for pairs, expected in cases:
        env.contact_pairs = lambda pairs=pairs: pairs
        assert env.task.stage(env) == expected, pairs
    env.close()


def test_insertion_stage_logic_on_constructed_states():
    env = BimanualEnv(make_task("insertion"), cameras=())
    env.reset(seed=0)
    cases = [
        ({("red_peg", RIGHT_FINGER), ("socket-1", LEFT_FINGER), ("red_peg", "table")}, 1),
        ({("red_peg", RIGHT_FINGER), ("socket-3", LEFT_FINGER)}, 2),
        ({("red_peg", "socket-2")}, 3),
        ({("red_peg", "socket-2"), ("socket-1", "table")}, 0),
        ({("red_peg", "pin")}, 4),
    ]
    for pairs, expected in cases:
        env.contact_pairs = lambda pairs=pairs: pairs
        assert env.task.stage(env) == expected, pairs
    env.close()


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match=r"unknown cameras \['vis'\]"):
        BimanualEnv(make_task("transfer_cube"), cameras=("vis",))
    with pytest.raises(ValueError, match="unknown task 'stack'"):
        make_task("stack")
    env = BimanualEnv(make_task("transfer_cube"), cameras=())
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(14,\)"):
        env.step(np.zeros(13))
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.full(14, np.nan))
    env.close()


def _settle(env, env_state, steps=30):
    obs, _ = env.reset(options={"env_state": env_state})
    stages = []
    for _ in range(steps):
        obs, reward, *_ = env.step(obs["qpos"])
        stages.append(reward)
    return stages


def test_new_tasks_stage_logic_on_constructed_states():
    from sim_tasks.tasks.building_blocks import BASE_HALF, HALF
    from sim_tasks.tasks.drawer_storage import T
    from sim_tasks.tasks.lifted_curtain import LiftedCurtain
    from sim_tasks.tasks.strip_transfer import N_SEG, SEG, THICK

    ident = [1, 0, 0, 0]
    # BuildingBlocks: a stacked tower is stage 3; blocks side by side on the table are stage 0.
    env = BimanualEnv(make_task("building_blocks"), cameras=())
    tower = np.array([0, 0.5, BASE_HALF, *ident, 0, 0.5, 2 * BASE_HALF + HALF, *ident,
                      0, 0.5, 2 * BASE_HALF + 3 * HALF, *ident])
    assert _settle(env, tower)[-1] == 3
    apart = np.array([0, 0.5, BASE_HALF, *ident, 0.15, 0.5, HALF, *ident, -0.15, 0.5, HALF, *ident])
    assert max(_settle(env, apart)) == 0
    env.close()
    # DrawerStorage: the cube resting on the drawer floor is stage 3; on the table beside it, 0.
    env = BimanualEnv(make_task("drawer_storage"), cameras=())
    inside = np.array([-0.1, 0.5, 2 * T + 0.02, *ident, -0.1, 0.5, 0.0])
    assert _settle(env, inside)[-1] == 3
    outside = np.array([0.1, 0.5, 0.02, *ident, -0.1, 0.5, 0.0])
    assert max(_settle(env, outside)) == 0
    env.close()
    # StripTransfer: laid flat over the pad is stage 3, beside it 0.
    task = make_task("strip_transfer")
    env = BimanualEnv(task, cameras=())
    flat = np.zeros(2 * (N_SEG - 1))
    on_pad = np.concatenate([[-0.1 - (N_SEG - 1) * SEG, 0.5, THICK], ident, flat, [-0.1, 0.5]])
    assert _settle(env, on_pad)[-1] == 3
    off_pad = np.concatenate([[0.05, 0.5, THICK], ident, flat, [-0.1, 0.5]])
    assert max(_settle(env, off_pad)) == 0
    env.close()
    # LiftedCurtain: the stage follows the curtain's hinge angle.
    env = BimanualEnv(LiftedCurtain(), cameras=())
    env.reset(options={"env_state": np.array([0.03, 0.5, 0.02, *ident, -0.08, -1.3, -0.17, 0.5])})
    assert env.task.stage(env) == 1
    env.reset(options={"env_state": np.array([0.03, 0.5, 0.02, *ident, -0.08, -0.2, -0.17, 0.5])})
    assert env.task.stage(env) == 0
    env.close()


def test_mobile_base_drives_and_reports_imu():
    env = gym.make("sim_tasks/MobileTransferCube-v0", cameras=(), image_size=(60, 80)).unwrapped
    obs, info = env.reset(seed=0)
    assert obs["imu"].shape == (6,) and env.action_space.shape == (16,)
    np.testing.assert_allclose(info["base_pose"], [0, -0.3, 0], atol=1e-9)
    np.testing.assert_allclose(obs["imu"][3:], [0, 0, 9.81], atol=0.05)  # at rest: gravity only
    action = np.concatenate([obs["qpos"], [0.2, 0.0]])
    for _ in range(25):
        obs, *_, info = env.step(action)
    assert info["base_pose"][1] > -0.3 + 0.05  # it drove forward
    assert obs["imu"][1] == pytest.approx(0.2, abs=0.02)  # the velocimeter reads the commanded speed
    with pytest.raises(ValueError, match=r"shape \(16,\)"):
        env.step(np.zeros(14))
    env.close()


def test_ee_env_takes_over_a_joint_env_state_without_a_jump():
    task = make_task("insertion")
    joint, ee = BimanualEnv(task, cameras=()), BimanualEEEnv(task, cameras=())
    obs, _ = joint.reset(seed=0)
    action = obs["qpos"].copy()
    action[[1, 2]] += [0.2, -0.3]  # move the arms away from the start pose
    for _ in range(30):
        joint.step(action)
    ee.reset(seed=1)  # other objects: they must be taken over as well
    obs, info = ee.sync_from(joint)
    np.testing.assert_array_equal(ee.data.qpos, joint.data.qpos)
    np.testing.assert_array_equal(info["env_state"], task.env_state(joint.model, joint.data))
    link = ee.model.body("vx300s_right/gripper_link").id
    before = ee.data.xpos[link].copy()
    hold = np.concatenate([obs["mocap_left"], [0.0], obs["mocap_right"], [0.0]])
    ee.step(hold)  # the mocaps sit on their welds: holding them moves nothing
    assert np.linalg.norm(ee.data.xpos[link] - before) < 2e-3
    with pytest.raises(ValueError, match="cannot sync"):
        BimanualEEEnv(make_task("transfer_cube"), cameras=()).sync_from(joint)


def _camera_in_gripper_frame(env, camera: str, link: str) -> np.ndarray:
    """The camera's position and axes in its gripper link's frame, flattened."""
    cam, body = env.model.camera(camera).id, env.data.body(link)
    rot = body.xmat.reshape(3, 3)
    return np.concatenate([rot.T @ (env.data.cam_xpos[cam] - body.xpos),
                           (rot.T @ env.data.cam_xmat[cam].reshape(3, 3)).ravel()])


def test_wrist_cameras_are_fixed_to_the_grippers_and_see_what_they_hold():
    from sim_tasks.constants import WRIST_FOVY
    from sim_tasks.geometry import project
    from sim_tasks.scripted import plan_episode
    from sim_tasks.seeds import TRAIN

    task = make_task("transfer_cube")
    theirs = mujoco.MjModel.from_xml_path(str(aloha_assets_dir() / task.joint_xml))
    plan = plan_episode(task, TRAIN.start + 3)
    size = (120, 160)
    spreads, red_after_grasp = {}, []
    for fovy in (None, WRIST_FOVY):
        env = task.make_env(cameras=("right_wrist",), image_size=size, terminate_on_success=False, wrist_fovy=fovy)
        try:
            want = theirs.cam_fovy[theirs.camera("right_wrist").id] if fovy is None else fovy
            assert env.model.cam_fovy[env.model.camera("right_wrist").id] == pytest.approx(want)
            obs, info = env.reset(options={"env_state": plan.env_state})
            poses = []
            for action in plan.joint_actions[:230]:
                poses.append(_camera_in_gripper_frame(env, "right_wrist", "vx300s_right/gripper_link"))
                if fovy is not None and info["stage"] >= 2:  # the right gripper has lifted the cube
                    u, v = project(env.model, env.data, "right_wrist", env.data.body("box").xpos[None], size)[0]
                    assert 0 <= u < size[1] and 0 <= v < size[0]
                    patch = obs["images"]["right_wrist"][int(v) - 1:int(v) + 2, int(u) - 1:int(u) + 2].astype(int)
                    red_after_grasp.append(bool((patch[..., 0] > 150).all() and (patch[..., 1:] < 100).all()))
                obs, _, _, _, info = env.step(action)
            spreads[fovy] = np.ptp(np.array(poses), axis=0).max()
        finally:
            env.close()
    assert spreads[WRIST_FOVY] < 1e-9  # ours: rigid on the gripper link
    assert spreads[None] > 0.1  # gym-aloha's: its image stays level while the gripper turns
    assert len(red_after_grasp) > 20 and all(red_after_grasp)  # the held cube is where the geometry puts it
    with pytest.raises(ValueError, match="wrist_fovy"):
        task.make_env(cameras=(), wrist_fovy=180)


def test_top_zoom_shows_the_work_area_where_a_pinhole_camera_over_it_would():
    """``top_zoom`` against the closed form of a downward pinhole camera at (0, 0.5, 0.8) with
    TOP_ZOOM_FOVY; the cube covers (tan 39 / tan 18)^2 = 6.2x the pixels it does in ``top``."""
    from sim_tasks.constants import TOP_ZOOM_FOVY

    size = (120, 160)
    env = make_task("transfer_cube").make_env(cameras=("top", "top_zoom"), image_size=size)
    try:
        obs, _ = env.reset(seed=5)
        x, y, z = env.data.body("box").xpos
        focal = (size[0] / 2) / np.tan(np.radians(TOP_ZOOM_FOVY) / 2)
        top_of_cube = 0.8 - (z + 0.02)  # depth of the cube's top face (half-size 0.02)
        u, v = size[1] / 2 + focal * x / top_of_cube, size[0] / 2 - focal * (y - 0.5) / top_of_cube
        image = obs["images"]["top_zoom"].astype(int)
        red = (image[..., 0] > 150) & (image[..., 1] < 100) & (image[..., 2] < 100)
        assert red[int(v) - 1 : int(v) + 2, int(u) - 1 : int(u) + 2].all()
        top = obs["images"]["top"].astype(int)
        red_top = (top[..., 0] > 150) & (top[..., 1] < 100) & (top[..., 2] < 100)
        ratio = red.sum() / red_top.sum()
        expected = (np.tan(np.radians(39)) / np.tan(np.radians(TOP_ZOOM_FOVY / 2))) ** 2
        assert ratio == pytest.approx(expected, rel=0.25)
    finally:
        env.close()
