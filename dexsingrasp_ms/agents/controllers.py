"""Controllers of the DexSinGrasp action: palm delta translation and smoothed finger targets.

Both are ManiSkill controllers (subclasses of ``BaseController``), batched over ``num_envs`` and
stateful through their targets, which ``get_state``/``set_state`` expose so that ManiSkill's
``get_state``/``set_state`` and trajectory replay restore them.

* :class:`PalmDeltaController` drives the 6 dummy root joints of the floating hand. Each step the
  translation target moves by ``palm_step_scale * dt * a`` metres (``20 / 60 = 0.333`` m for
  ``a = 1`` at 60 Hz, as in the original method) and is clamped to the joint limits. The rotation
  part of the action is ignored unless ``enable_rotation`` is set.
* :class:`PalmEEController` does the same for the xArm6 through ManiSkill's end-effector IK.
* :class:`SmoothedFingerController` maps an action in ``[-1, 1]^k`` linearly onto the finger joint
  limits through a (16 x k) coupling matrix (identity for the full hand; fewer columns for the
  lower-dexterity hands, whose fixed joints are held at ``fixed_qpos``) and smooths the result:
  ``target = lambda * new + (1 - lambda) * previous`` with ``lambda = 0.1``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence, Union

import numpy as np
import torch
from gymnasium import spaces
from mani_skill.agents.controllers.base_controller import BaseController, ControllerConfig
from mani_skill.agents.controllers.pd_ee_pose import PDEEPosController, PDEEPosControllerConfig
from mani_skill.agents.controllers.pd_joint_pos import PDJointPosController
from mani_skill.utils.geometry.rotation_conversions import (
    euler_angles_to_matrix,
    matrix_to_quaternion,
    quaternion_multiply,
)
from mani_skill.utils.structs import Pose

from dexsingrasp_ms import control as ctl
from dexsingrasp_ms.scalars import scalar


def check_action(action: torch.Tensor, num_envs: int, dim: int, name: str) -> torch.Tensor:
    """Validate a batched action's shape ``(num_envs, dim)``. Raises ValueError naming it. (NaN/inf:
    :func:`check_finite`, done once per step for the whole action by the agent.)"""
    if not isinstance(action, torch.Tensor):
        action = torch.as_tensor(np.asarray(action, dtype=np.float32))
    if action.ndim == 1:
        action = action[None]
    if tuple(action.shape) != (num_envs, dim):
        raise ValueError(f"{name}: expected an action of shape ({num_envs}, {dim}), got {tuple(action.shape)}")
    return action


def check_finite(action: torch.Tensor, name: str) -> None:
    """Raise ValueError naming ``name`` and the action dimensions that hold NaN or inf."""
    # 0 x is 0 for every finite x and NaN for NaN and inf: the sum is 0 exactly when every entry is
    # finite (two tensor ops and one read, where ``isfinite(...).all()`` takes five and one read)
    if float((action * 0.0).sum()) != 0.0:
        bad = (~torch.isfinite(action.reshape(-1, action.shape[-1]))).nonzero()[:, -1].unique().tolist()
        raise ValueError(f"{name} has NaN/inf entries at dimensions {bad}: {action}")


def set_drive_targets_fast(controller, targets: torch.Tensor) -> None:
    """``controller.set_drive_targets(targets)``, straight into the SAPIEN joints on the CPU.

    ManiSkill's CPU path goes through its joint wrapper (a tensor conversion, a reshape and a
    numpy round trip per joint: ~4 us a joint, 22 joints twice a step); this hands each PhysX
    joint its float32 target as a Python float (exact), the same values in a twentieth of the
    time. The GPU path is ManiSkill's (one scatter into PhysX's buffer).
    """
    if controller.scene.gpu_sim_enabled:
        controller.articulation.set_joint_drive_targets(targets, controller.joints, controller.active_joint_indices)
        return
    px = getattr(controller, "_px_joints", None)
    if px is None:
        px = controller._px_joints = [j._objs[0] for j in controller.joints]
    for joint, value in zip(px, targets[0].tolist(), strict=True):
        joint.set_drive_target(value)


class _TargetJointController(PDJointPosController):
    """A PD joint position controller whose target persists across steps (state = target qpos)."""

    def set_drive_targets(self, targets):
        set_drive_targets_fast(self, targets)

    def _initialize_action_space(self):
        raise NotImplementedError

    def reset(self):
        # Targets restart at the current qpos of the envs being reset (partial resets supported).
        BaseController.reset(self)
        self._step = 0
        qpos = self.qpos.clone()
        if self._target_qpos is None:
            self._target_qpos = qpos
        else:
            mask = self.scene._reset_mask
            self._target_qpos[mask] = qpos[mask]
        self._start_qpos = self._target_qpos.clone()
        self.set_drive_targets(self._target_qpos)

    def _preprocess_action(self, action):
        return check_action(action, self.scene.num_envs, self.single_action_space.shape[0], type(self).__name__)

    def before_simulation_step(self):
        self._step += 1  # targets are set once per control step (no interpolation)

    def get_state(self) -> dict:
        return {"target_qpos": self._target_qpos}

    def set_state(self, state: dict):
        self._target_qpos = state["target_qpos"].clone()
        self.set_drive_targets(self._target_qpos)


# --------------------------------------------------------------------------------------------- #
# Palm (floating hand)
# --------------------------------------------------------------------------------------------- #
class PalmDeltaController(_TargetJointController):
    config: "PalmDeltaControllerConfig"

    def _initialize_action_space(self):
        self.single_action_space = spaces.Box(-1.0, 1.0, shape=(6,), dtype=np.float32)
        limits = self.articulation.get_qlimits()[0, self.active_joint_indices]
        self._lower, self._upper = limits[:, 0].to(self.device), limits[:, 1].to(self.device)
        dt = 1.0 / self._control_freq
        step = torch.zeros(6, device=self.device)
        step[:3] = self.config.palm_step_scale * dt
        if self.config.enable_rotation:
            step[3:] = self.config.rot_step_scale * dt
        self._step_size_per_unit = step

    @property
    def translation_step(self) -> float:
        """Metres the translation target moves for an action of 1."""
        return float(self._step_size_per_unit[0])

    def set_action(self, action):
        # (no per-step ``_start_qpos = qpos`` read as in ManiSkill: it only feeds target interpolation,
        # which these controllers do not do)
        action = self._preprocess_action(action).to(self.device)
        self._step = 0
        target = self._target_qpos + action.clamp(-1, 1) * self._step_size_per_unit
        self._target_qpos = torch.clamp(target, self._lower, self._upper)
        self.set_drive_targets(self._target_qpos)


@dataclass
class PalmDeltaControllerConfig(ControllerConfig):
    stiffness: Union[float, Sequence[float]] = ctl.FLOATING_PALM_STIFFNESS
    damping: Union[float, Sequence[float]] = ctl.FLOATING_PALM_DAMPING
    force_limit: Union[float, Sequence[float]] = ctl.FLOATING_PALM_FORCE_LIMIT
    friction: Union[float, Sequence[float]] = 0.0
    palm_step_scale: float = ctl.PALM_STEP_SCALE
    """Translation target step per unit action is ``palm_step_scale / control_freq`` metres."""
    enable_rotation: bool = False
    rot_step_scale: float = ctl.ROT_STEP_SCALE
    """Rotation target step per unit action is ``rot_step_scale / control_freq`` radians."""
    drive_mode: str = "force"
    lower: None = None
    upper: None = None
    controller_cls = PalmDeltaController


# --------------------------------------------------------------------------------------------- #
# Palm (xArm6, through end-effector IK)
# --------------------------------------------------------------------------------------------- #
class PalmEEController(PDEEPosController):
    """Palm delta pose on an arm: the palm link's target pose moves like the floating hand's."""

    config: "PalmEEControllerConfig"

    def _initialize_action_space(self):
        self.single_action_space = spaces.Box(-1.0, 1.0, shape=(6,), dtype=np.float32)
        dt = 1.0 / self._control_freq
        self._pos_step = self.config.palm_step_scale * dt
        self._rot_step = self.config.rot_step_scale * dt if self.config.enable_rotation else 0.0

    @property
    def translation_step(self) -> float:
        return float(self._pos_step)

    def set_drive_targets(self, targets):
        set_drive_targets_fast(self, targets)

    def _preprocess_action(self, action):
        return check_action(action, self.scene.num_envs, 6, type(self).__name__)

    def set_action(self, action):
        action = self._preprocess_action(action).to(self.device).clamp(-1, 1)
        self._step = 0
        self._start_qpos = self.qpos
        prev = self._target_pose
        p = prev.p + action[:, :3] * self._pos_step
        # clamp to the palm workspace, given in the world frame (the arm base is not rotated)
        root = self.root_link.pose.p
        lo = torch.as_tensor(self.config.workspace_lower, device=self.device) - root
        hi = torch.as_tensor(self.config.workspace_upper, device=self.device) - root
        p = torch.maximum(torch.minimum(p, hi), lo)
        q = prev.q
        if self._rot_step > 0:
            dq = matrix_to_quaternion(euler_angles_to_matrix(action[:, 3:] * self._rot_step, "XYZ"))
            q = quaternion_multiply(dq, q)
        self._target_pose = Pose.create_from_pq(p, q)
        self._solve_ik()
        self.set_drive_targets(self._target_qpos)

    def before_simulation_step(self):
        self._step += 1

    def _solve_ik(self):
        """Joint targets towards the palm target, at most ``max_lead`` metres ahead of the palm:
        one IK step towards a far target can flip the wrist into another branch."""
        current = self.ee_pose_at_base.p
        lead = self._target_pose.p - current
        norm = lead.norm(dim=-1, keepdim=True).clamp(min=1e-9)
        p = current + lead * (norm.clamp(max=self.config.max_lead) / norm)
        qpos = self.kinematics.compute_ik(
            pose=Pose.create_from_pq(p, self._target_pose.q),
            q0=self.articulation.get_qpos(),
            is_delta_pose=False,
            current_pose=self.ee_pose_at_base,
            solver_config=self.config.delta_solver_config,
        )
        if qpos is not None:
            self._target_qpos = qpos

    def get_state(self) -> dict:
        return {"target_pose": self._target_pose.raw_pose, "target_qpos": self._target_qpos}

    def set_state(self, state: dict):
        raw = state["target_pose"]
        self._target_pose = Pose.create_from_pq(raw[:, :3], raw[:, 3:])
        self._target_qpos = state["target_qpos"].clone()
        self.set_drive_targets(self._target_qpos)


@dataclass
class PalmEEControllerConfig(PDEEPosControllerConfig):
    pos_lower: float = -1.0
    pos_upper: float = 1.0
    stiffness: Union[float, Sequence[float]] = ctl.XARM_STIFFNESS
    damping: Union[float, Sequence[float]] = ctl.XARM_DAMPING
    force_limit: Union[float, Sequence[float]] = ctl.XARM_FORCE_LIMIT
    palm_step_scale: float = ctl.PALM_STEP_SCALE
    enable_rotation: bool = False
    rot_step_scale: float = ctl.ROT_STEP_SCALE
    max_lead: float = 0.05
    """Largest distance (m) the palm target may run ahead of the palm (IK stays in one branch)."""
    workspace_lower: tuple = (-0.25, -0.25, -0.02)
    workspace_upper: tuple = (0.25, 0.25, 0.55)
    """World-frame box the palm target is clamped to (the floating hand's dummy-joint range)."""
    use_target: bool = True
    normalize_action: bool = False
    controller_cls = PalmEEController


# --------------------------------------------------------------------------------------------- #
# Fingers
# --------------------------------------------------------------------------------------------- #
class SmoothedFingerController(_TargetJointController):
    config: "SmoothedFingerControllerConfig"

    def _initialize_action_space(self):
        n = len(self.config.joint_names)
        coupling = np.asarray(self.config.coupling, dtype=np.float32)
        if coupling.ndim != 2 or coupling.shape[0] != n:
            raise ValueError(f"coupling must be ({n}, k), got {coupling.shape}")
        k = coupling.shape[1]
        self.single_action_space = spaces.Box(-1.0, 1.0, shape=(k,), dtype=np.float32)
        limits = self.articulation.get_qlimits()[0, self.active_joint_indices].to(self.device)
        self._lower, self._upper = limits[:, 0], limits[:, 1]
        self._coupling = torch.as_tensor(coupling, device=self.device)
        self._coupling_t = self._coupling.T  # (a view: the same matmul as ``@ coupling.T``, one op less)
        self._half_range = 0.5 * (self._upper - self._lower)  # ((u + 1) * 0.5) * range bit for bit: halving is exact
        self._actuated = self._coupling.abs().sum(1) > 0
        self._fixed = torch.as_tensor(
            np.broadcast_to(np.asarray(self.config.fixed_qpos, dtype=np.float32), (n,)).copy(),
            device=self.device,
        )

    def action_to_joint_target(self, action: torch.Tensor) -> torch.Tensor:
        """The unsmoothed joint target of an action in [-1, 1]^k: a linear map onto the limits."""
        u = (action.clamp(-1, 1) @ self._coupling_t).clamp(-1, 1)
        target = self._lower + (u + scalar(1.0, u.device)) * self._half_range
        return torch.where(self._actuated, target, self._fixed)

    def reset(self):
        super().reset()
        mask = self.scene._reset_mask
        # Fixed joints are held at their fixed value from the first step on.
        held = torch.where(self._actuated, self._target_qpos, self._fixed)
        self._target_qpos[mask] = held[mask]
        self.set_drive_targets(self._target_qpos)

    def set_action(self, action):
        action = self._preprocess_action(action).to(self.device)
        self._step = 0
        lam = self.config.smoothing
        new = self.action_to_joint_target(action)
        self._target_qpos = scalar(lam, new.device) * new + scalar(1.0 - lam, new.device) * self._target_qpos
        self.set_drive_targets(self._target_qpos)


@dataclass
class SmoothedFingerControllerConfig(ControllerConfig):
    coupling: np.ndarray = None
    """(n_joints, n_actions) matrix from normalised actions to normalised joint targets."""
    fixed_qpos: Union[float, Sequence[float]] = 0.0
    """Target of the joints no action drives (rows of ``coupling`` that are all zero)."""
    smoothing: float = ctl.FINGER_SMOOTHING
    """lambda of ``target = lambda * new + (1 - lambda) * previous``."""
    stiffness: Union[float, Sequence[float]] = ctl.FINGER_STIFFNESS
    damping: Union[float, Sequence[float]] = ctl.FINGER_DAMPING
    force_limit: Union[float, Sequence[float]] = ctl.FINGER_FORCE_LIMIT
    friction: Union[float, Sequence[float]] = 0.0
    drive_mode: str = "force"
    lower: None = None
    upper: None = None
    extra: dict = field(default_factory=dict)
    controller_cls = SmoothedFingerController
