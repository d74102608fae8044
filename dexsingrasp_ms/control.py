"""Constants of the DexSinGrasp action and drives, in one place: the controllers
(``agents/controllers.py``), the agents' ``pd_joint_*`` modes (``agents/leap_hand.py``), the scripted
policies that integrate the controllers' targets themselves (``policies/``) and the observation's
velocity scale (``envs/``) all read them from here; so does :func:`step_palm_target`, the palm
target's update, which the policies and ``rl/palm_target.py`` replay outside the controller.

Values follow the original method (``docs/reference_facts.md``).
"""

from __future__ import annotations

import torch

from dexsingrasp_ms.robot_description import HAND_JOINT_EFFORT
from dexsingrasp_ms.scene_config import CONTROL_FREQ

#: The palm translation target moves ``PALM_STEP_SCALE / control_freq * a`` metres a control step.
PALM_STEP_SCALE = 20.0
#: ... which at the tasks' 60 Hz is 1/3 m per unit action.
PALM_STEP = PALM_STEP_SCALE / CONTROL_FREQ


#: Rotation target step per unit action is ``ROT_STEP_SCALE / control_freq`` radians (rotation is off by default).
ROT_STEP_SCALE = 3.0
#: ... which at the tasks' 60 Hz is 0.05 rad per unit action.
ROT_STEP = ROT_STEP_SCALE / CONTROL_FREQ
#: Floating hand with rotation off: its palm's roll, pitch and yaw joints are locked by default
#: (``ActionConfig.lock_rotation``; a policy's recorded hand states it, :mod:`dexsingrasp_ms.hand_options`).
LOCK_ROTATION = True
#: lambda of the finger target smoothing ``target = lambda * new + (1 - lambda) * previous``.
FINGER_SMOOTHING = 0.1

#: Finger joint drives (all 16 joints): stiffness, damping, torque limit (N m).
FINGER_STIFFNESS = 100.0
FINGER_DAMPING = 5.0
FINGER_FORCE_LIMIT = HAND_JOINT_EFFORT  # the drive may use the motor's whole torque, 0.95 N m

#: Floating root drives (x, y, z, roll, pitch, yaw): stiffness, damping, force limit.
FLOATING_PALM_STIFFNESS = (50.0, 50.0, 150.0, 100.0, 100.0, 100.0)
FLOATING_PALM_DAMPING = (20.0,) * 6
FLOATING_PALM_FORCE_LIMIT = (1e3,) * 6

#: xArm6 joint drives: stiffness, damping, force limit.
XARM_STIFFNESS = (1000.0,) * 6
XARM_DAMPING = (100.0,) * 6
XARM_FORCE_LIMIT = (50.0, 50.0, 32.0, 32.0, 32.0, 20.0)

#: Palm reference point in the ``palm_lower`` frame (the original method's palm point).
PALM_POINT_OFFSET = (-0.01, -0.05, -0.04)

#: The observation's ``joint_vel`` and ``object_angvel`` are this times the velocities.
VELOCITY_OBS_SCALE = 0.2


def step_palm_target(
    target: torch.Tensor, action: torch.Tensor, lower: torch.Tensor, upper: torch.Tensor
) -> torch.Tensor:
    """The palm translation target after one control step of ``action`` (B, 3): ``target + PALM_STEP * a``
    (``a`` clipped to [-1, 1]), clamped to the joint limits ``lower`` / ``upper``, as the palm controller
    moves it."""
    return torch.maximum(torch.minimum(target + action.clamp(-1.0, 1.0) * PALM_STEP, upper), lower)

