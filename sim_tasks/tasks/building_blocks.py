"""BuildingBlocks (paper Table IV): stack two blocks on a base block, one per arm.

Phases (stages): 1 grasp (the right gripper holds the first block off the table), 2 place (the
first block rests on the base, released), 3 place (the second block rests on the first, released).
Randomisation: base x in [-0.02, 0.02], y in [0.45, 0.55]; first block x in [0.08, 0.16];
second block x in [-0.16, -0.08]; both y in [0.4, 0.6] (no block starts touching the base).
Episode length 400 (Table IV).
"""

from __future__ import annotations

import mujoco
import numpy as np

from ..constants import RIGHT_FINGER, TABLE
from ..core import Task
from ..geometry import quat_axis_angle, quat_mul
from .aloha import _uniform_pose, _wp

__all__ = ["BuildingBlocks", "add_free_box", "add_locked_body", "add_target_pad", "set_inertia"]

HALF = 0.02  # half edge of the stacked blocks (as ACT's cube)
BASE_HALF = 0.03


def set_inertia(body: mujoco.MjsBody, mass: float, inertia, ipos=(0.0, 0.0, 0.0)) -> None:
    """Give ``body`` an explicit mass and diagonal inertia at ``ipos`` (its frame's origin by default)."""
    inertia = [inertia] * 3 if np.isscalar(inertia) else list(inertia)
    body.mass, body.ipos, body.inertia, body.explicitinertial = mass, list(ipos), inertia, True


def add_free_box(spec: mujoco.MjSpec, name: str, half: float | tuple[float, float, float], rgba, mass: float = 0.05):
    """A free-floating box body named ``name`` with geom ``name`` and joint ``{name}_joint``.

    The contact parameters are those of ACT's cube, so grasps behave as in TransferCube.
    """
    size = [half] * 3 if np.isscalar(half) else list(half)
    body = spec.worldbody.add_body(name=name, pos=[0, 0.5, 0.05])
    body.add_freejoint(name=f"{name}_joint")
    set_inertia(body, mass, 0.002)
    body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, size=size, rgba=rgba, condim=4,
                  solimp=[2, 1, 0.01, 0.5, 2], solref=[0.01, 1], friction=[1, 0.005, 0.0001])
    return body


def add_locked_body(spec: mujoco.MjSpec, name: str, mass: float = 1.0, pos=(0, 0, 0), axes: str = "xy"):
    """A body placed on the table through stiffly damped slides (``{name}_x``, ``{name}_y`` or the
    names given by ``axes``), so its placement can be randomised through ``env_state``."""
    body = spec.worldbody.add_body(name=name, pos=list(pos))
    for axis in axes:
        vec = {"x": [1, 0, 0], "y": [0, 1, 0]}[axis]
        body.add_joint(name=f"{name}_{axis}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=vec, damping=1e4, armature=10)
    set_inertia(body, mass, 0.01)
    return body


def add_target_pad(spec: mujoco.MjSpec, half: tuple[float, float]) -> None:
    """A visual-only green pad (``target``, joints ``target_x``/``target_y``) marking where to place."""
    pad = add_locked_body(spec, "target", pos=(0, 0, 0.0005))
    pad.add_geom(name="target_pad", type=mujoco.mjtGeom.mjGEOM_BOX, size=[*half, 0.0005],
                 rgba=[0.2, 0.75, 0.3, 1], contype=0, conaffinity=0)


class BuildingBlocks(Task):
    """Stack the red block (right arm) and then the blue block (left arm) on the green base."""

    name = "building_blocks"
    episode_len = 400
    stage_names = ("grasp", "place", "place second")
    object_joints = ("base_block_joint", "block_a_joint", "block_b_joint")
    replan_at = (150, 300)
    # Each placing is planned from the joint replay's grasp (see Task.sync_at): over seeds 0-99,
    # 99/100 succeed without it, 100/100 with it.
    sync_at = (150, 300)

    def add_objects(self, spec: mujoco.MjSpec) -> None:
        add_free_box(spec, "base_block", BASE_HALF, [0.2, 0.7, 0.2, 1], mass=0.5)
        add_free_box(spec, "block_a", HALF, [0.9, 0.1, 0.1, 1])
        add_free_box(spec, "block_b", HALF, [0.1, 0.2, 0.9, 1])

    def sample_env_state(self, rng):
        base = _uniform_pose(rng, (-0.02, 0.02), (0.45, 0.55), z=BASE_HALF)
        a = _uniform_pose(rng, (0.08, 0.16), (0.4, 0.6), z=HALF)
        b = _uniform_pose(rng, (-0.16, -0.08), (0.4, 0.6), z=HALF)
        return np.concatenate([base, a, b])

    def stage(self, env) -> int:
        a, b, base = env.body_pos("block_a"), env.body_pos("block_b"), env.body_pos("base_block")
        touch = env.touching
        a_on_base = touch("block_a", "base_block") and a[2] > base[2] + BASE_HALF and not touch("block_a", TABLE)
        a_free = not env.gripping("block_a", "right")
        b_on_a = touch("block_b", "block_a") and b[2] > a[2] + HALF and not touch("block_b", TABLE)
        b_free = not env.gripping("block_b", "left")
        if a_on_base and b_on_a and b_free:
            return 3
        if a_on_base and a_free:
            return 2
        if touch("block_a", RIGHT_FINGER) and not touch("block_a", TABLE) and a[2] > 0.05:
            return 1
        return 0

    def waypoints(self, env_state, ee_left, ee_right, t=0, current=None):
        a0, b0 = env_state[7:10], env_state[14:17]
        pick_right = quat_mul(ee_right[3:], quat_axis_angle([0, 1, 0], -60))
        pick_left = quat_mul(ee_left[3:], quat_axis_angle([0, 1, 0], 60))
        right = [
            _wp(0, ee_right[:3], ee_right[3:], 0),
            _wp(90, a0 + [0, 0, 0.08], pick_right, 1),
            _wp(130, a0 + [0, 0, 0.015], pick_right, 1),
            _wp(150, a0 + [0, 0, 0.015], pick_right, 0),
        ]
        left = [_wp(0, ee_left[:3], ee_left[3:], 0), _wp(100, ee_left[:3] + [0, 0, 0.05], ee_left[3:], 0)]
        if t < 150:
            return left, right
        # Re-planned with the first block in hand: put it where its own centre lands on the base.
        state = current["env_state"]
        base_now, a_now = state[:3], state[7:10]
        grip = a_now - current["mocap_right"][:3]
        top = base_now + [0, 0, BASE_HALF + HALF + 0.005] - grip
        right += [
            _wp(170, a0 + [0, 0, 0.12], pick_right, 0),  # lift
            _wp(205, top + [0, 0, 0.06], pick_right, 0),  # above the base
            _wp(230, top, pick_right, 0),  # lower onto it
            _wp(240, top, pick_right, 1),  # release
            _wp(265, top + [0, 0, 0.08], pick_right, 1),  # back off
            _wp(310, ee_right[:3] + [0, 0, 0.05], ee_right[3:], 1),
            _wp(400, ee_right[:3] + [0, 0, 0.05], ee_right[3:], 1),
        ]
        left += [
            _wp(210, b0 + [0, 0, 0.08], pick_left, 1),
            _wp(250, b0 + [0, 0, 0.015], pick_left, 1),
            _wp(270, b0 + [0, 0, 0.015], pick_left, 0),
            _wp(300, b0 + [0, 0, 0.14], pick_left, 0),
        ]
        if t < 300:
            return left, right
        # Re-planned with the second block in hand and the first one placed.
        a_placed, b_now = state[7:10], state[14:17]
        grip = b_now - current["mocap_left"][:3]
        top = a_placed + [0, 0, 2 * HALF + 0.005] - grip
        left += [
            _wp(330, top + [0, 0, 0.06], pick_left, 0),
            _wp(355, top, pick_left, 0),
            _wp(365, top, pick_left, 1),
            _wp(390, top + [0, 0, 0.08], pick_left, 1),
            _wp(400, top + [0, 0, 0.08], pick_left, 1),
        ]
        return left, right
