"""The bimanual ViperX environments: joint-position control and end-effector (mocap) control.

The robot and the ALOHA scene come from the installed gym-aloha package's assets (never copied);
each task edits that scene with ``mujoco.MjSpec`` and defines its object randomisation, its reward
stages and its scripted waypoints (see ``sim_tasks.tasks``). Raw ``mujoco`` bindings only.

Stepping follows dm_control's (and so ACT's and gym-aloha's) legacy order, ``mj_step2`` then
``mj_step1`` per substep, so after a step the contacts and positions in ``MjData`` describe the
new state, which is what the reward reads.
"""

from __future__ import annotations

import atexit
import contextlib
import logging
import weakref
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from .constants import (
    CAMERAS,
    EE_START_LEFT,
    EE_START_RIGHT,
    FINGERS,
    N_SUBSTEPS,
    START_ARM_POSE,
    normalize_gripper_position,
    normalize_gripper_velocity,
    unnormalize_gripper_position,
)
from .egl_guard import guard_triton

if TYPE_CHECKING:
    from .scripted import EEPlan
from .geometry import quat_conj, quat_mul, quat_rotate

logger = logging.getLogger(__name__)

__all__ = ["Task", "BimanualEnv", "BimanualEEEnv", "aloha_assets_dir", "Waypoint", "env_for"]


def remove_scene_objects(spec: mujoco.MjSpec) -> None:
    """Delete the cube of gym-aloha's scene, and its keyframes (their qpos would no longer fit)."""
    spec.delete(spec.body("box"))
    for key in list(spec.keys):
        spec.delete(key)


def aloha_assets_dir() -> Path:
    """The ``assets`` folder of the installed gym-aloha package (robot meshes and scene XML)."""
    try:
        import gym_aloha
    except ImportError as err:  # pragma: no cover - gym-aloha is a dependency of the sim extra
        raise ImportError("sim_tasks needs the gym-aloha package for the ALOHA scene: pip install gym-aloha") from err
    path = Path(gym_aloha.__file__).parent / "assets"
    if not (path / "scene.xml").is_file():
        raise FileNotFoundError(f"gym-aloha's assets are missing at {path}")
    return path


@dataclass(frozen=True)
class Waypoint:
    """A scripted end-effector target: time step, position (3), quaternion (4, wxyz), gripper (0..1)."""

    t: int
    xyz: tuple[float, float, float]
    quat: tuple[float, float, float, float]
    gripper: float


def interpolate(trajectory: Sequence[Waypoint], t: int) -> np.ndarray:
    """Linear interpolation of ``[xyz, quat, gripper]`` (8) between waypoints at step ``t``.

    As ACT's scripted policies, the quaternion is interpolated linearly (MuJoCo normalises mocap
    quaternions).
    """
    if t <= trajectory[0].t:
        w = trajectory[0]
        return np.array([*w.xyz, *w.quat, w.gripper])
    for a, b in zip(trajectory[:-1], trajectory[1:]):
        if a.t <= t <= b.t:
            frac = (t - a.t) / max(b.t - a.t, 1)
            va, vb = np.array([*a.xyz, *a.quat, a.gripper]), np.array([*b.xyz, *b.quat, b.gripper])
            return va + frac * (vb - va)
    w = trajectory[-1]
    return np.array([*w.xyz, *w.quat, w.gripper])


class Task(ABC):
    """One manipulation task on the bimanual rig.

    Subclasses set the class attributes and implement the scene edit, the randomisation, the stage
    logic and the scripted waypoints.
    """

    name: str = ""
    episode_len: int = 400
    mobile: bool = False  # a mobile base (16-D actions with base velocity, IMU observations)
    stage_names: tuple[str, ...] = ()
    joint_xml: str = "bimanual_viperx_transfer_cube.xml"
    ee_xml: str = "bimanual_viperx_end_effector_transfer_cube.xml"
    object_joints: tuple[str, ...] = ()
    keep_scene_objects: bool = False  # TransferCube / Insertion use gym-aloha's scenes unchanged
    #: Impedance of the mocap welds in the end-effector scene (planning only; see the note
    #: above ``_fix_mocap_welds``).
    weld_solimp: tuple[float, ...] = (0.99, 0.999, 0.001, 0.5, 2.0)
    #: Steps at which the end-effector plan continues from the state the joint-position replay has
    #: reached (empty: plan the whole episode in the end-effector scene). See
    #: :func:`sim_tasks.scripted.plan_episode`.
    sync_at: tuple[int, ...] = ()

    @property
    def max_stage(self) -> int:
        return len(self.stage_names)

    # -- scene ---------------------------------------------------------------------------------

    def build_spec(self, ee: bool) -> mujoco.MjSpec:
        """The scene as an ``MjSpec``: gym-aloha's rig with this task's objects."""
        spec = mujoco.MjSpec.from_file(str(aloha_assets_dir() / (self.ee_xml if ee else self.joint_xml)))
        if ee:
            _fix_mocap_welds(spec, self.weld_solimp)
        if not self.keep_scene_objects:
            remove_scene_objects(spec)
            self.add_objects(spec)
        return spec

    def add_objects(self, spec: mujoco.MjSpec) -> None:  # noqa: B027 - optional hook
        """Add this task's bodies to the scene (tasks with their own objects override this)."""

    # -- state ---------------------------------------------------------------------------------

    @abstractmethod
    def sample_env_state(self, rng: np.random.Generator) -> np.ndarray:
        """Initial object state (the free-joint qpos of every object, concatenated)."""

    def set_env_state(self, model: mujoco.MjModel, data: mujoco.MjData, env_state: np.ndarray) -> None:
        """Write ``env_state`` into the objects' joints."""
        offset = 0
        for name in self.object_joints:
            joint = model.joint(name)
            n = _joint_qpos_size(joint.type[0])
            data.qpos[joint.qposadr[0] : joint.qposadr[0] + n] = env_state[offset : offset + n]
            data.qvel[joint.dofadr[0] : joint.dofadr[0] + _joint_dof_size(joint.type[0])] = 0
            offset += n
        if offset != len(env_state):
            raise ValueError(f"{self.name}: env_state has {len(env_state)} values; the objects take {offset}")

    def env_state(self, model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
        """The objects' joint qpos, concatenated (ACT's ``env_state``)."""
        parts = []
        for name in self.object_joints:
            joint = model.joint(name)
            n = _joint_qpos_size(joint.type[0])
            parts.append(data.qpos[joint.qposadr[0] : joint.qposadr[0] + n])
        return np.concatenate(parts).copy() if parts else np.zeros(0)

    # -- reward and script ---------------------------------------------------------------------

    @abstractmethod
    def stage(self, env: BimanualEnv) -> int:
        """The instantaneous stage (the step reward) of the current state, 0 .. max_stage."""

    #: Steps at which the scripted policy re-plans from the objects' current state (a reactive
    #: script: e.g. the hand-over grasp aims at where the cube really is, not where it should be).
    replan_at: tuple[int, ...] = ()

    def replan_info(self, env: BimanualEnv) -> dict[str, np.ndarray]:
        """Extra state for re-planning (e.g. body positions); merged into ``current``."""
        return {}

    def scripted_plan(self, seed: int, env_state: np.ndarray | None = None) -> EEPlan | None:
        """A task whose demonstration is not one end-effector rollout of :meth:`waypoints` returns it here.

        ``None`` (the default) lets :func:`sim_tasks.scripted.plan_episode` roll :meth:`waypoints`
        out in the end-effector scene.
        """
        return None

    @abstractmethod
    def waypoints(
        self,
        env_state: np.ndarray,
        ee_left: np.ndarray,
        ee_right: np.ndarray,
        t: int = 0,
        current: dict[str, np.ndarray] | None = None,
    ) -> tuple[list[Waypoint], list[Waypoint]]:
        """Scripted end-effector trajectories (left, right).

        ``env_state``, ``ee_left`` and ``ee_right`` (7: xyz, quat) are always the episode's initial
        ones. The policy is planned at ``t = 0`` and re-planned at every step of :attr:`replan_at`
        with ``current`` = ``{"env_state", "mocap_left", "mocap_right", "stage"}`` (the objects'
        state, the end-effector targets and the highest stage now, plus :meth:`replan_info`); only
        waypoints from ``t`` on are used then.
        """


_ARM_JOINTS = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate", "left_finger",
               "right_finger")


# Note: the end-effector scenes weld each gripper link to a mocap body without a relative pose, so
# MuJoCo 3.x derives it from the reference configuration: the mocap point then sits 0.1347 m in
# front of the gripper link. ACT's scripted waypoints (and its mocap start poses, 0.1 m inside the
# links' start positions) assume 0.1 m, the centre between the fingers; with 0.1347 m every grasp
# lands about 3 cm too high and the scripted demos fail (tonyzhaozh/act#45, act-plus-plus#12). We
# set the relative pose explicitly.
_WELD_RELPOSE = {
    "vx300s_left/gripper_link": (-0.1, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0),
    "vx300s_right/gripper_link": (0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0),
}


# Note: the scenes' weld impedance (solimp 0.25) is too weak against the arm joints' frictionloss
# (30-60) in MuJoCo 3.x: the grippers trail their targets by up to 6 cm after a fast move and miss
# the hand-over, and sag 2 cm near the table. ``Task.weld_solimp``'s default (0.99-0.999) tracks
# within 1 mm; LiftedCurtain keeps a softer one (0.9-0.95), whose compliance its swing of the
# hinged curtain needs. This only affects the end-effector rollout; the recorded replay uses the
# joint-position scene.
def _fix_mocap_welds(spec: mujoco.MjSpec, solimp: Sequence[float]) -> None:
    for eq in spec.equalities:
        if eq.type == mujoco.mjtEq.mjEQ_WELD and eq.name2 in _WELD_RELPOSE:
            data = np.array(eq.data)
            data[3:10] = _WELD_RELPOSE[eq.name2]
            eq.data = data
            eq.solimp = tuple(solimp)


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


def _joint_qpos_size(jtype: int) -> int:
    return {mujoco.mjtJoint.mjJNT_FREE: 7, mujoco.mjtJoint.mjJNT_BALL: 4}.get(jtype, 1)


def _joint_dof_size(jtype: int) -> int:
    return {mujoco.mjtJoint.mjJNT_FREE: 6, mujoco.mjtJoint.mjJNT_BALL: 3}.get(jtype, 1)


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
        cameras: Cameras to render (any of ``top``, ``angle``, ``left_wrist``, ``right_wrist``); none
            means no rendering at all.
        image_size: ``(H, W)`` of every rendered image.
        shadows: Render shadows (off by default: 4x faster on a CPU).
        reflections: Render reflections (off by default).
        terminate_on_success: End the episode when the last stage is reached (as gym-aloha).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}
    ee = False

    def __init__(
        self,
        task: Task,
        cameras: Sequence[str] = ("top",),
        image_size: tuple[int, int] = (480, 640),
        shadows: bool = False,
        reflections: bool = False,
        terminate_on_success: bool = True,
        render_mode: str | None = "rgb_array",
    ) -> None:
        super().__init__()
        cameras = tuple(cameras)
        unknown = [c for c in cameras if c not in CAMERAS]
        if unknown:
            raise ValueError(f"unknown cameras {unknown}; choose from {CAMERAS}")
        if len(image_size) != 2 or any(int(s) <= 0 for s in image_size):
            raise ValueError(f"image_size must be (H, W) with positive sizes; got {image_size!r}")
        self.task = task
        self.cameras = cameras
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.shadows, self.reflections = shadows, reflections
        self.terminate_on_success = terminate_on_success
        self.render_mode = render_mode

        spec = task.build_spec(self.ee)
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


def env_for(task: Task, ee: bool = False, **kwargs: Any) -> BimanualEnv:
    """The environment class a task runs in (joint, end-effector, or mobile)."""
    if task.mobile:
        if ee:
            raise ValueError(f"{task.name} has no end-effector variant")
        from .tasks.mobile import MobileBimanualEnv

        return MobileBimanualEnv(task, **kwargs)
    return (BimanualEEEnv if ee else BimanualEnv)(task, **kwargs)
