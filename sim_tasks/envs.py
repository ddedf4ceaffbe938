"""The bimanual ViperX environments: joint-position control and end-effector (mocap) control.

An environment runs one task (:class:`sim_tasks.task.Task`): the task builds the scene from the
installed gym-aloha package's assets (never copied) and gives the reward stages; the environment
steps, renders and observes. Raw ``mujoco`` bindings only.

Stepping follows dm_control's (and so ACT's and gym-aloha's) legacy order, ``mj_step2`` then
``mj_step1`` per substep, so after a step the contacts and positions in ``MjData`` describe the
new state, which is what the reward reads.
"""

from __future__ import annotations

import atexit
import contextlib
import logging
import weakref
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from fewt_io.episodes import CAMERA_SIZE

from .assets import add_top_zoom_camera, mount_wrist_cameras
from .constants import (
    CAMERAS,
    EE_START_LEFT,
    EE_START_RIGHT,
    FINGERS,
    N_SUBSTEPS,
    START_ARM_POSE,
    TOP_ZOOM_FOVY,
    TOP_ZOOM_OFFSET,
    WRIST_CAMERAS,
    WRIST_FOVY,
    normalize_gripper_position,
    normalize_gripper_velocity,
    unnormalize_gripper_position,
)
from .egl_guard import guard_triton
from .geometry import quat_conj, quat_mul, quat_rotate

if TYPE_CHECKING:
    from .task import Task

logger = logging.getLogger(__name__)

__all__ = ["BimanualEEEnv", "BimanualEnv"]

_ARM_JOINTS = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate", "left_finger",
               "right_finger")

# Environments holding a renderer: closed at interpreter exit, before EGL is torn down (a renderer
# released later, from __del__, prints "Exception ignored in Renderer.__del__" with a traceback).
_LIVE_ENVS: weakref.WeakSet = weakref.WeakSet()
_exit_hook_registered = False


def _close_renderers() -> None:
    for env in list(_LIVE_ENVS):
        with contextlib.suppress(Exception):
            env.close()


def _register_exit_hook() -> None:
    """Register :func:`_close_renderers` once, after the first renderer exists.

    mujoco's EGL backend registers ``eglTerminate`` with atexit when it creates its first context;
    atexit runs its callbacks last-in first-out, so a hook registered at import would run after EGL
    was gone and fail to close anything.
    """
    global _exit_hook_registered
    if not _exit_hook_registered:
        atexit.register(_close_renderers)
        _exit_hook_registered = True


class BimanualEnv(gym.Env):
    """Joint-position control of the bimanual ViperX rig, 50 Hz (10 physics substeps).

    Observation: ``{"qpos": (14,), "qvel": (14,), "images": {cam: uint8 (H, W, 3)}}`` in ACT's layout
    (6 left joints, left gripper normalised 0 = closed ... 1 = open, 6 right joints, right gripper);
    without cameras there is no ``"images"`` entry.
    Action: 14 absolute joint targets with normalised grippers, exactly as ACT's.
    Reward: the instantaneous stage; ``info`` holds ``stage`` (the highest reached so far),
    ``is_success`` and ``env_state``.

    Args:
        task: The task.
        cameras: Cameras to render (any of ``top``, ``angle``, ``left_wrist``, ``right_wrist`` and
            ``top_zoom``, the work area seen from above at 2.5x ``top``'s pixels per cm:
            ``sim_tasks.constants.TOP_ZOOM_FOVY``); none means no rendering at all.
        image_size: ``(H, W)`` of every rendered image.
        shadows: Render shadows (off by default: much faster on a CPU; docs/benchmarks.md).
        reflections: Render reflections (off by default).
        terminate_on_success: End the episode when the last stage is reached (as gym-aloha).
        wrist_fovy: Vertical field of view of the wrist cameras, in degrees, which are then fixed
            rigidly to the grippers (:func:`sim_tasks.assets.mount_wrist_cameras`). ``None`` keeps
            gym-aloha's cameras: 20 degrees, which show only the fingers, and level with the world.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}
    ee = False

    def __init__(
        self,
        task: Task,
        cameras: Sequence[str] = ("top",),
        image_size: tuple[int, int] = CAMERA_SIZE,
        shadows: bool = False,
        reflections: bool = False,
        terminate_on_success: bool = True,
        render_mode: str | None = "rgb_array",
        wrist_fovy: float | None = WRIST_FOVY,
    ) -> None:
        super().__init__()
        cameras = tuple(cameras)
        unknown = [c for c in cameras if c not in CAMERAS]
        if unknown:
            raise ValueError(f"unknown cameras {unknown}; choose from {CAMERAS}")
        if len(image_size) != 2 or any(int(s) <= 0 for s in image_size):
            raise ValueError(f"image_size must be (H, W) with positive sizes; got {image_size!r}")
        if wrist_fovy is not None and not 0 < wrist_fovy < 180:
            raise ValueError(f"wrist_fovy must be in (0, 180) degrees or None; got {wrist_fovy!r}")
        self.task = task
        self.cameras = cameras
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.shadows, self.reflections = shadows, reflections
        self.terminate_on_success = terminate_on_success
        self.render_mode = render_mode

        spec = task.build_spec(self.ee)
        self.wrist_fovy = wrist_fovy
        if wrist_fovy is not None:
            mount_wrist_cameras(spec, WRIST_CAMERAS, wrist_fovy)
        add_top_zoom_camera(spec, TOP_ZOOM_OFFSET, TOP_ZOOM_FOVY)
        h, w = self.image_size
        spec.visual.global_.offheight = max(spec.visual.global_.offheight, h)
        spec.visual.global_.offwidth = max(spec.visual.global_.offwidth, w)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        # The rig's 16 joints (per arm: 6 joints and 2 finger slides) and their actuators, found by
        # name, so scenes that add joints before them (a mobile base) keep ACT's layout.
        joints = [f"vx300s_{side}/{j}" for side in ("left", "right") for j in _ARM_JOINTS]
        self._arm_qpos = np.array([self.model.joint(j).qposadr[0] for j in joints])
        self._arm_dof = np.array([self.model.joint(j).dofadr[0] for j in joints])
        by_joint = {self.model.actuator_trnid[i, 0]: i for i in range(self.model.nu)
                    if self.model.actuator_trntype[i] == mujoco.mjtTrn.mjTRN_JOINT}
        self._arm_ctrl = np.array([by_joint.get(self.model.joint(j).id, -1) for j in joints])
        self._geom_names = [self.model.geom(i).name for i in range(self.model.ngeom)]
        self._renderer: mujoco.Renderer | None = None
        self._max_stage_reached = 0
        self._rng = np.random.default_rng()

        n_action = 16 if self.ee else 14
        self.action_space = spaces.Box(-np.inf, np.inf, (n_action,), np.float64)
        obs_spaces = {
            "qpos": spaces.Box(-np.inf, np.inf, (14,), np.float64),
            "qvel": spaces.Box(-np.inf, np.inf, (14,), np.float64),
        }
        if cameras:  # without cameras there is no "images" entry (gymnasium rejects an empty Dict)
            obs_spaces["images"] = spaces.Dict({c: spaces.Box(0, 255, (h, w, 3), np.uint8) for c in cameras})
        self.observation_space = spaces.Dict(obs_spaces)

    # -- helpers ---------------------------------------------------------------------------------

    def contact_pairs(self) -> set[tuple[str, str]]:
        """Geom name pairs in contact, ordered as MuJoCo reports them (geom1, geom2)."""
        names = self._geom_names
        con = self.data.contact
        return {(names[con.geom1[i]], names[con.geom2[i]]) for i in range(self.data.ncon)}

    def touching(self, a: str, b: str) -> bool:
        """Whether geoms ``a`` and ``b`` touch, in either order."""
        pairs = self.contact_pairs()
        return (a, b) in pairs or (b, a) in pairs

    def gripping(self, geom: str, side: str) -> bool:
        """Whether either finger of the ``side`` (``"left"``/``"right"``) arm touches ``geom``."""
        pairs = self.contact_pairs()
        return any((geom, f) in pairs or (f, geom) in pairs for f in FINGERS[side])

    def body_pos(self, name: str) -> np.ndarray:
        """World position of a body."""
        return self.data.xpos[self.model.body(name).id].copy()

    def qpos(self) -> np.ndarray:
        q = self.data.qpos[self._arm_qpos]
        return np.concatenate(
            [q[0:6], [normalize_gripper_position(q[6])], q[8:14], [normalize_gripper_position(q[14])]]
        )

    def qvel(self) -> np.ndarray:
        v = self.data.qvel[self._arm_dof]
        return np.concatenate(
            [v[0:6], [normalize_gripper_velocity(v[6])], v[8:14], [normalize_gripper_velocity(v[14])]]
        )

    def _renderer_for(self) -> mujoco.Renderer:
        if self._renderer is None:
            guard_triton()
            h, w = self.image_size
            self._renderer = mujoco.Renderer(self.model, height=h, width=w)
            _register_exit_hook()
            _LIVE_ENVS.add(self)
        return self._renderer

    def render_camera(self, camera: str) -> np.ndarray:
        """Render one camera to ``uint8 (H, W, 3)``."""
        r = self._renderer_for()
        r.update_scene(self.data, camera=camera)
        # Note: update_scene resets the flags, so they are set again for every frame.
        r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = self.shadows
        r.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = self.reflections
        return r.render().copy()

    def _obs(self) -> dict[str, Any]:
        obs: dict[str, Any] = {"qpos": self.qpos(), "qvel": self.qvel()}
        if self.cameras:
            obs["images"] = {c: self.render_camera(c) for c in self.cameras}
        return obs

    def _info(self) -> dict[str, Any]:
        return {
            "stage": self._max_stage_reached,
            "is_success": self._max_stage_reached >= self.task.max_stage,
            "env_state": self.task.env_state(self.model, self.data),
        }

    # -- gymnasium API ---------------------------------------------------------------------------

    def _reset_robot(self) -> None:
        self.data.qpos[self._arm_qpos] = START_ARM_POSE
        self.data.qvel[self._arm_dof] = 0
        if not self.ee:
            self.data.ctrl[self._arm_ctrl] = START_ARM_POSE

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode; ``options={"env_state": array}`` sets the objects instead of sampling."""
        super().reset(seed=seed)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        mujoco.mj_resetData(self.model, self.data)
        self._reset_robot()
        env_state = (options or {}).get("env_state")
        if env_state is None:
            env_state = self.task.sample_env_state(self._rng)
        self.task.set_env_state(self.model, self.data, np.asarray(env_state, dtype=np.float64))
        mujoco.mj_forward(self.model, self.data)
        self._max_stage_reached = 0
        return self._obs(), self._info()

    def _apply_action(self, action: np.ndarray) -> None:
        if action.shape != (14,):
            raise ValueError(f"action must have shape (14,); got {action.shape}")
        gl, gr = unnormalize_gripper_position(action[6]), unnormalize_gripper_position(action[13])
        self.data.ctrl[self._arm_ctrl] = np.concatenate([action[0:6], [gl, -gl], action[7:13], [gr, -gr]])

    def _physics_step(self) -> None:
        for _ in range(N_SUBSTEPS):
            mujoco.mj_step2(self.model, self.data)
            mujoco.mj_step1(self.model, self.data)

    def step(self, action):
        """Apply one 50 Hz action; returns ``(obs, reward, terminated, truncated, info)``."""
        action = np.asarray(action, dtype=np.float64)
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action has non-finite values: {action}")
        self._apply_action(action)
        self._physics_step()
        reward = self.task.stage(self)
        self._max_stage_reached = max(self._max_stage_reached, reward)
        info = self._info()
        terminated = bool(self.terminate_on_success and info["is_success"])
        return self._obs(), float(reward), terminated, False, info

    def render(self):
        """The first requested camera (or ``top``), as gymnasium's ``rgb_array``."""
        return self.render_camera(self.cameras[0] if self.cameras else "top")

    def close(self) -> None:
        """Release the renderer (and its EGL context) deterministically."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __del__(self) -> None:  # best effort; close() is the real API
        # Note: no module globals here. At interpreter exit they may already be None (a worker process's
        # `contextlib.suppress` raised AttributeError from here after its rollouts had closed every env).
        try:  # noqa: SIM105 - contextlib is a module global
            self.close()
        except Exception:
            pass


class BimanualEEEnv(BimanualEnv):
    """End-effector control: each gripper link is welded to a mocap body.

    Action (16): ``[left xyz (3), left quat wxyz (4), left gripper (1), right xyz, right quat, right
    gripper]``; ``info`` and ``obs`` additionally hold ``mocap_left``/``mocap_right`` (7 each) and
    ``gripper_ctrl`` (the normalised commanded grippers, left then right).
    """

    ee = True

    def _reset_robot(self) -> None:
        super()._reset_robot()
        self.data.mocap_pos[0], self.data.mocap_quat[0] = EE_START_LEFT[:3], EE_START_LEFT[3:]
        self.data.mocap_pos[1], self.data.mocap_quat[1] = EE_START_RIGHT[:3], EE_START_RIGHT[3:]
        closed = unnormalize_gripper_position(0.0)
        self.data.ctrl[:4] = [closed, -closed, closed, -closed]

    def _apply_action(self, action: np.ndarray) -> None:
        if action.shape != (16,):
            raise ValueError(f"action must have shape (16,); got {action.shape}")
        self.data.mocap_pos[0], self.data.mocap_quat[0] = action[0:3], action[3:7]
        self.data.mocap_pos[1], self.data.mocap_quat[1] = action[8:11], action[11:15]
        gl, gr = unnormalize_gripper_position(action[7]), unnormalize_gripper_position(action[15])
        self.data.ctrl[:4] = [gl, -gl, gr, -gr]

    def sync_from(self, other: BimanualEnv) -> tuple[dict[str, Any], dict[str, Any]]:
        """Take over the physical state of a joint-position environment of the same task.

        Joint positions, velocities and the solver's warm start are copied; each mocap body is put
        where its weld holds it now, so nothing jumps. The highest stage starts again from 0.
        Returns ``(obs, info)`` as :meth:`reset` does.
        """
        if other.task.name != self.task.name or other.model.nq != self.model.nq or other.model.nv != self.model.nv:
            raise ValueError(f"cannot sync {self.task.name!r} from an environment of {other.task.name!r}")
        m, d = self.model, self.data
        d.qpos[:], d.qvel[:], d.qacc_warmstart[:] = other.data.qpos, other.data.qvel, other.data.qacc_warmstart
        d.time = other.data.time
        mujoco.mj_kinematics(m, d)
        for i in np.flatnonzero(m.eq_type == mujoco.mjtEq.mjEQ_WELD):
            mocap = m.body_mocapid[m.eq_obj1id[i]]
            if mocap < 0:
                continue
            # relpose: body2's pose in body1's frame, so body1 = body2 * relpose^-1.
            pos_rel, quat_rel = m.eq_data[i, 3:6], m.eq_data[i, 6:10]
            body2 = m.eq_obj2id[i]
            quat = quat_mul(d.xquat[body2], quat_conj(quat_rel))
            d.mocap_quat[mocap] = quat
            d.mocap_pos[mocap] = d.xpos[body2] - quat_rotate(quat, pos_rel)
        mujoco.mj_forward(m, d)
        self._max_stage_reached = 0
        return self._obs(), self._info()

    def mocap_pose(self, side: int) -> np.ndarray:
        return np.concatenate([self.data.mocap_pos[side], self.data.mocap_quat[side]]).copy()

    def gripper_ctrl(self) -> np.ndarray:
        return normalize_gripper_position(self.data.ctrl[[0, 2]]).copy()

    def _obs(self) -> dict[str, Any]:
        obs = super()._obs()
        obs.update(mocap_left=self.mocap_pose(0), mocap_right=self.mocap_pose(1), gripper_ctrl=self.gripper_ctrl())
        return obs

