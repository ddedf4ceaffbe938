"""The ALOHA scene from the installed gym-aloha package (never copied), and the edits every task needs.

gym-aloha's ``assets`` folder holds the robot meshes and the scene XML; a task loads one of its
scenes as a ``mujoco.MjSpec`` and edits it (see :meth:`sim_tasks.task.Task.build_spec`).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import mujoco
import numpy as np

__all__ = ["add_top_zoom_camera", "aloha_assets_dir", "fix_mocap_welds", "joint_dof_size", "joint_qpos_size",
           "mount_wrist_cameras", "remove_scene_objects"]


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
def fix_mocap_welds(spec: mujoco.MjSpec, solimp: Sequence[float]) -> None:
    for eq in spec.equalities:
        if eq.type == mujoco.mjtEq.mjEQ_WELD and eq.name2 in _WELD_RELPOSE:
            data = np.array(eq.data)
            data[3:10] = _WELD_RELPOSE[eq.name2]
            eq.data = data
            eq.solimp = tuple(solimp)


def joint_qpos_size(jtype: int) -> int:
    """How many qpos values a joint of this type has (free 7, ball 4, hinge and slide 1)."""
    return {mujoco.mjtJoint.mjJNT_FREE: 7, mujoco.mjtJoint.mjJNT_BALL: 4}.get(jtype, 1)


def joint_dof_size(jtype: int) -> int:
    """How many degrees of freedom (qvel values) a joint of this type has (free 6, ball 3, else 1)."""
    return {mujoco.mjtJoint.mjJNT_FREE: 6, mujoco.mjtJoint.mjJNT_BALL: 3}.get(jtype, 1)


def mount_wrist_cameras(spec: mujoco.MjSpec, names: Sequence[str], fovy: float) -> None:
    """Fix each wrist camera rigidly to its gripper link, as a real wrist camera is, with ``fovy``.

    gym-aloha's wrist cameras use ``mode="targetbody"``: they sit on the gripper link and aim at a
    point between the fingers, but MuJoCo keeps their image's up direction level with the world, so
    the image does not roll when the gripper rotates. Here each keeps its position and its line of
    sight in the gripper link's frame (the fingers in the middle of the frame), and its image's up
    is the gripper link's ``+z``, in ``mode="fixed"``.
    """
    for cam in spec.cameras:
        if cam.name not in names:
            continue
        target = spec.body(cam.targetbody) if cam.targetbody else None
        if target is None or target.parent.name != cam.parent.name:
            raise ValueError(f"wrist camera {cam.name!r} is expected to aim at a body beside it on its gripper link; "
                             f"it targets {cam.targetbody!r}")
        back = np.asarray(cam.pos, dtype=float) - np.asarray(target.pos, dtype=float)  # the camera's +z
        z = back / np.linalg.norm(back)
        up = np.array([0.0, 0.0, 1.0])
        y = up - (up @ z) * z
        y /= np.linalg.norm(y)
        x = np.cross(y, z)
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, np.stack([x, y, z], axis=1).ravel())
        cam.mode = mujoco.mjtCamLight.mjCAMLIGHT_FIXED
        cam.targetbody = ""
        cam.quat = quat
        cam.fovy = float(fovy)



def add_top_zoom_camera(spec: mujoco.MjSpec, offset: Sequence[float], fovy: float) -> None:
    """Add ``top_zoom`` beside gym-aloha's ``top`` camera: on the same body, moved by ``offset`` in its
    frame, looking straight down as ``top`` does (``sim_tasks.constants.TOP_ZOOM_FOVY`` says why).

    ``top`` aims at the table below it (``mode="targetbody"``), which leaves its frame level with
    the body's: ``top_zoom`` keeps that frame fixed.
    """
    top = spec.camera("top")
    if top is None:
        raise ValueError("the scene has no 'top' camera to place 'top_zoom' beside")
    top.parent.add_camera(name="top_zoom", pos=np.asarray(top.pos, dtype=float) + np.asarray(offset, dtype=float),
                          quat=[1.0, 0.0, 0.0, 0.0], fovy=float(fovy), mode=mujoco.mjtCamLight.mjCAMLIGHT_FIXED)
