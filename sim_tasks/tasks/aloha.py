"""ACT's two simulation tasks, on gym-aloha's scenes unchanged: TransferCube and Insertion.

Randomisation ranges, episode lengths, reward stages and scripted waypoints are ACT's (and
gym-aloha's, which shares the rewards and ranges). The stage logic checks contact pairs in the
(geom1, geom2) order MuJoCo reports them, exactly as ACT and gym-aloha do, so the rewards agree
step by step (``tests/sim_tasks/test_gym_aloha_crosscheck.py``).
"""

from __future__ import annotations

import numpy as np

from ..constants import LEFT_FINGER, RIGHT_FINGER, TABLE
from ..core import Task, Waypoint
from ..geometry import quat_axis_angle, quat_conj, quat_mul, quat_rotate

__all__ = ["TransferCube", "Insertion"]

_IDENTITY = (1.0, 0.0, 0.0, 0.0)


def _uniform_pose(rng: np.random.Generator, x: tuple[float, float], y: tuple[float, float], z: float = 0.05):
    return np.array([rng.uniform(*x), rng.uniform(*y), z, *_IDENTITY])


def _wp(t, xyz, quat, gripper) -> Waypoint:
    return Waypoint(int(t), tuple(float(v) for v in xyz), tuple(float(v) for v in quat), float(gripper))


class TransferCube(Task):
    """The right arm picks up the red cube and hands it to the left arm.

    Stages: 1 touched (right finger on the cube), 2 lifted (right finger on it, off the table),
    3 transfer attempted (left finger on it), 4 transferred (left finger on it, off the table).
    Cube position uniform in x [0, 0.2], y [0.4, 0.6], z 0.05.
    """

    name = "transfer_cube"
    episode_len = 400
    stage_names = ("touched", "lifted", "transfer attempted", "transferred")
    joint_xml = "bimanual_viperx_transfer_cube.xml"
    ee_xml = "bimanual_viperx_end_effector_transfer_cube.xml"
    object_joints = ("red_box_joint",)
    keep_scene_objects = True

    def sample_env_state(self, rng):
        return _uniform_pose(rng, (0.0, 0.2), (0.4, 0.6))

    def stage(self, env) -> int:
        pairs = env.contact_pairs()
        left = ("red_box", LEFT_FINGER) in pairs
        right = ("red_box", RIGHT_FINGER) in pairs
        table = ("red_box", TABLE) in pairs
        if left:
            return 4 if not table else 3
        if right:
            return 2 if not table else 1
        return 0

    replan_at = (250,)

    def waypoints(self, env_state, ee_left, ee_right, t=0, current=None):
        box = env_state[:3]
        pick = quat_mul(ee_right[3:], quat_axis_angle([0, 1, 0], -60))
        meet_left = quat_axis_angle([1, 0, 0], 90)
        meet = np.array([0.0, 0.5, 0.25])
        right = [
            _wp(0, ee_right[:3], ee_right[3:], 0),
            _wp(90, box + [0, 0, 0.08], pick, 1),  # above the cube
            _wp(130, box + [0, 0, -0.015], pick, 1),  # down
            _wp(170, box + [0, 0, -0.015], pick, 0),  # close
            _wp(200, box + [0, 0, 0.1], pick, 0),  # lift
            _wp(240, meet + [0.05, 0, 0], pick, 0),  # towards the meeting point
            _wp(250, meet, pick, 0),
            _wp(320, meet, pick, 0),
            _wp(330, meet, pick, 1),  # open: hand over
            _wp(370, meet + [0.1, 0, 0], pick, 1),  # retreat to the right
            _wp(400, meet + [0.1, 0, 0], pick, 1),
        ]
        wait = meet + [-0.15, 0, -0.02]
        left = [
            _wp(0, ee_left[:3], ee_left[3:], 0),
            _wp(100, wait, meet_left, 1),  # wait beside the meeting point
            _wp(250, wait, meet_left, 1),
        ]
        if t < 250:
            return left, right
        # Re-planned at step 250, with the cube held at the meeting point: grasp it where it is.
        grasp = current["env_state"][:3] + [0.01, 0, 0]
        left += [
            _wp(275, grasp + [-0.1, 0, 0], meet_left, 1),  # line up beside the cube
            _wp(300, grasp, meet_left, 1),  # slide the open fingers around it
            _wp(315, grasp, meet_left, 0),  # close the gripper
            _wp(360, meet + [-0.1, 0, -0.02], meet_left, 0),  # pull to the left
            _wp(400, meet + [-0.1, 0, -0.02], meet_left, 0),
        ]
        return left, right


class Insertion(Task):
    """Each arm picks up one object and the peg is inserted into the socket in mid-air.

    Stages: 1 both grippers touch their objects, 2 both lifted, 3 peg touches the socket (both off
    the table), 4 peg touches the pin (inserted). Peg x [0.1, 0.2], socket x [-0.2, -0.1], both
    y [0.4, 0.6], z 0.05.
    """

    name = "insertion"
    episode_len = 400
    stage_names = ("grasp", "lifted", "contact", "insert")
    joint_xml = "bimanual_viperx_insertion.xml"
    ee_xml = "bimanual_viperx_end_effector_insertion.xml"
    object_joints = ("red_peg_joint", "blue_socket_joint")
    keep_scene_objects = True
    _SOCKET = ("socket-1", "socket-2", "socket-3", "socket-4")
    replan_at = (285, 330)

    def sample_env_state(self, rng):
        peg = _uniform_pose(rng, (0.1, 0.2), (0.4, 0.6))
        socket = _uniform_pose(rng, (-0.2, -0.1), (0.4, 0.6))
        return np.concatenate([peg, socket])

    def stage(self, env) -> int:
        pairs = env.contact_pairs()
        right = ("red_peg", RIGHT_FINGER) in pairs
        left = any((s, LEFT_FINGER) in pairs for s in self._SOCKET)
        peg_table = ("red_peg", TABLE) in pairs
        socket_table = any((s, TABLE) in pairs for s in self._SOCKET)
        peg_socket = any(("red_peg", s) in pairs for s in self._SOCKET)
        if ("red_peg", "pin") in pairs:
            return 4
        if peg_socket and not peg_table and not socket_table:
            return 3
        if left and right:
            return 2 if not peg_table and not socket_table else 1
        return 0

    def waypoints(self, env_state, ee_left, ee_right, t=0, current=None):
        peg, socket = env_state[:3], env_state[7:10]
        pick_right = quat_mul(ee_right[3:], quat_axis_angle([0, 1, 0], -60))
        pick_left = quat_mul(ee_left[3:], quat_axis_angle([0, 1, 0], 60))
        meet = np.array([0.0, 0.5, 0.15])
        lift_right = 0.00715
        left = [
            _wp(0, ee_left[:3], ee_left[3:], 0),
            _wp(120, socket + [0, 0, 0.08], pick_left, 1),  # above the socket
            _wp(170, socket + [0, 0, -0.03], pick_left, 1),  # down
            _wp(220, socket + [0, 0, -0.03], pick_left, 0),  # close
            _wp(285, meet + [-0.1, 0, 0], pick_left, 0),  # towards the meeting point
        ]
        right = [
            _wp(0, ee_right[:3], ee_right[3:], 0),
            _wp(120, peg + [0, 0, 0.08], pick_right, 1),
            _wp(170, peg + [0, 0, -0.03], pick_right, 1),
            _wp(220, peg + [0, 0, -0.03], pick_right, 0),
            _wp(285, meet + [0.1, 0, lift_right], pick_right, 0),
        ]
        if t < 285:
            return left, right
        # Re-planned with both objects in the air (at 285, and again once lined up, since the peg
        # keeps turning in its grasp): turn each gripper so that its object lies level along x,
        # line the peg up with the socket's axis from where each really sits in its gripper, then
        # push it in.
        state = current["env_state"]
        peg_now, peg_quat = state[:3], state[3:7]
        socket_now, socket_quat = state[7:10], state[10:14]
        mocap_left, mocap_right = current["mocap_left"], current["mocap_right"]
        level_left = quat_mul(quat_conj(socket_quat), mocap_left[3:])
        level_right = quat_mul(quat_conj(peg_quat), mocap_right[3:])
        socket_offset = quat_rotate(quat_conj(socket_quat), socket_now - mocap_left[:3])
        peg_offset = quat_rotate(quat_conj(peg_quat), peg_now - mocap_right[:3])
        socket_mocap = meet + [-0.05, 0, 0]
        socket_target = socket_mocap + socket_offset
        lined_up = socket_target + [0.14, 0, 0] - peg_offset
        inserted = socket_target + [0.075, 0, 0] - peg_offset
        left += [_wp(320, socket_mocap, level_left, 0), _wp(400, socket_mocap, level_left, 0)]
        if t < 330:
            right += [_wp(320, lined_up, level_right, 0), _wp(400, lined_up, level_right, 0)]
        else:
            right += [_wp(330, lined_up, level_right, 0), _wp(370, inserted, level_right, 0),
                      _wp(400, inserted, level_right, 0)]
        return left, right
