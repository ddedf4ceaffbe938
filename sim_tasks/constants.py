"""Constants of the ALOHA bimanual ViperX rig (values from ACT / gym-aloha)."""

from __future__ import annotations

import numpy as np

DT = 0.02  # control period: 50 Hz
PHYSICS_TIMESTEP = 0.002  # MuJoCo's default, so 10 substeps per control step
N_SUBSTEPS = round(DT / PHYSICS_TIMESTEP)

CAMERAS = ("top", "angle", "left_wrist", "right_wrist", "top_zoom")
WRIST_CAMERAS = ("left_wrist", "right_wrist")
# gym-aloha mounts a camera on each gripper link (0.16 m above it, 0.1 m behind, aimed at a point
# 0.15 m ahead between the fingers) with a vertical field of view of 20 degrees: it shows only the
# fingers and whatever they hold, and the object only in the last steps before the grasp. At 60
# degrees the frame shows the fingers in its middle, the table around them from the start of the
# approach, and the other arm's gripper and object at a hand-over or an insertion
# (docs/sim_tasks.md shows both).
WRIST_FOVY = 60.0
# gym-aloha's top camera looks straight down from 0.8 m over the table's centre (y = 0.6) with a
# 78 degree field of view: the area where every ALOHA task's objects start (x in [-0.2, 0.2], y in
# [0.4, 0.6]) fills only about 37x19 pixels of a 120x160 image. ``top_zoom`` is ours, not the
# real rig's: the same downward view from over the centre of that area (y = 0.5), at 36 degrees.
# At 4:3 the table from x = -0.35 to 0.35 m fills its width, at 2.5x the top camera's pixels per
# cm, and the grippers' start poses lie at its left and right edges. It renders the work area as
# a crop of a 2.5x larger top image would, at the cost of one camera.
TOP_ZOOM_OFFSET = (0.0, -0.1, 0.0)  # from the top camera, in its body's frame
TOP_ZOOM_FOVY = 36.0
# The fields of view that are ours, not gym-aloha's, as (episode attribute, value) by camera: a
# recording stores them, and an episode recorded with another value is recorded again.
OWN_FOVY = {"left_wrist": ("wrist_fovy", WRIST_FOVY), "right_wrist": ("wrist_fovy", WRIST_FOVY),
            "top_zoom": ("top_zoom_fovy", TOP_ZOOM_FOVY)}

# qpos[:16] of the rig: per arm 6 joints + the two finger slides.
START_ARM_POSE = np.array(
    [0, -0.96, 1.16, 0, -0.3, 0, 0.02239, -0.02239, 0, -0.96, 1.16, 0, -0.3, 0, 0.02239, -0.02239]
)

# Finger slide limits of the puppet grippers (left finger; right finger = -left).
PUPPET_GRIPPER_POSITION_OPEN = 0.05800
PUPPET_GRIPPER_POSITION_CLOSE = 0.01844

# End-effector (mocap) start poses used by ACT's scripted data generation.
EE_START_LEFT = np.array([-0.31718881 + 0.1, 0.5, 0.29525084, 1.0, 0.0, 0.0, 0.0])
EE_START_RIGHT = np.array([0.31718881 - 0.1, 0.49999888, 0.29525084, 1.0, 0.0, 0.0, 0.0])

LEFT_FINGER = "vx300s_left/10_left_gripper_finger"
RIGHT_FINGER = "vx300s_right/10_right_gripper_finger"
TABLE = "table"
# Both finger geoms of each arm. ACT's rewards check only LEFT_FINGER (left arm) and RIGHT_FINGER
# (right arm); the new tasks count an object as held when either finger of the arm touches it.
FINGERS = {
    "left": (LEFT_FINGER, "vx300s_left/10_right_gripper_finger"),
    "right": ("vx300s_right/10_left_gripper_finger", RIGHT_FINGER),
}



def normalize_gripper_position(x):
    """Finger slide position (m) -> 0 (closed) ... 1 (open)."""
    return (x - PUPPET_GRIPPER_POSITION_CLOSE) / (PUPPET_GRIPPER_POSITION_OPEN - PUPPET_GRIPPER_POSITION_CLOSE)


def unnormalize_gripper_position(x):
    """0 (closed) ... 1 (open) -> finger slide position (m)."""
    return x * (PUPPET_GRIPPER_POSITION_OPEN - PUPPET_GRIPPER_POSITION_CLOSE) + PUPPET_GRIPPER_POSITION_CLOSE


def normalize_gripper_velocity(x):
    """Finger slide velocity (m/s) -> normalised units per second."""
    return x / (PUPPET_GRIPPER_POSITION_OPEN - PUPPET_GRIPPER_POSITION_CLOSE)
