"""LEAP hand agents: floating (6 dummy root joints) and on an xArm6, in three dexterity variants.

Registered uids: ``floating_leap_hand``, ``floating_leap_hand_mid``, ``floating_leap_hand_low``,
``xarm6_leap_hand``, ``xarm6_leap_hand_mid``, ``xarm6_leap_hand_low``.

Default control mode ``dexsingrasp``: the 22-D DexSinGrasp action (6 palm + 16 fingers; 6 + 13 for
"mid", 6 + 6 for "low"). Also ``pd_joint_pos``, ``pd_joint_delta_pos`` (+-0.02 per step from the
current position, ManiSkill's convention) and ``pd_joint_target_delta_pos`` (from the previous
target) over all 22 active joints, so ManiSkill's own tools (its benchmark harness defaults to
``pd_joint_delta_pos``) work.

PD gains and friction (why these):
* Fingers: stiffness 100, damping 5, torque limit 0.95 N m: the original method's position drive,
  and the real LEAP motors' current limit. Finger links weigh 3-50 g, so the drive is overdamped
  (time constant about d / k = 0.05 s) and settles within a few control steps without ringing.
* Floating root: stiffness (50, 50, 150) N/m on x, y, z and 100 on the rotations, damping 20: the
  original's dummy-joint drive. With the hand's 0.75 kg this is an overdamped system whose slow
  pole is about 2.8 1/s, so the palm reaches a new target within about 1.5 s and never overshoots
  into the clutter. z is stiffer so lifting a 0.36 kg target sags less than 2.5 cm.
* Friction 1.0 (static and dynamic) on every hand link, as Isaac Gym's default used by the paper;
  ManiSkill's default 0.3 is too slippery to lift a cube with a fingertip grasp.
* Hand gravity is off (ManiSkill's ``balance_passive_force``), as in the original floating hand;
  on the arm it compensates the arm's gravity the same way.
* Self-collisions inside the hand are disabled: the primitive boxes fitted to neighbouring link
  extents touch at the joints, and the original hand ran without self-collision as well.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import sapien
import torch
from mani_skill.agents.base_agent import BaseAgent, Keyframe
from mani_skill.agents.controllers.pd_joint_pos import PDJointPosControllerConfig
from mani_skill.agents.registration import register_agent
from mani_skill.utils.geometry.rotation_conversions import quaternion_multiply

from dexsingrasp_ms import control as ctl
from dexsingrasp_ms import robot_description as rd
from dexsingrasp_ms import scene_config as sc
from dexsingrasp_ms.agents.controllers import (
    PalmDeltaControllerConfig,
    PalmEEControllerConfig,
    SmoothedFingerControllerConfig,
    _TargetJointController,
    check_finite,
)
from dexsingrasp_ms.geometry import quat_apply
from dexsingrasp_ms.pose_reader import PoseReader

ASSET_DIR = Path(__file__).resolve().parents[2] / "assets" / "leap_xarm"

#: Hand joints by hardware motor id 0..15 (per finger: MCP abduction, MCP flexion, PIP, DIP).
HAND_JOINTS = rd.HAND_JOINT_NAMES
ROOT_JOINTS = rd.ROOT_JOINT_NAMES
ARM_JOINTS = rd.XARM_JOINT_NAMES

PALM_LINK = "palm_lower"
FINGERTIP_LINKS = rd.FINGERTIP_LINKS
HAND_LINKS = rd.HAND_LINK_NAMES

#: Palm reference point in ``palm_lower`` (the original method's palm point).
PALM_POINT_OFFSET = ctl.PALM_POINT_OFFSET
#: Fingertip reference point: tip link origin + 0.02 along the tip's local z.
FINGERTIP_POINT_OFFSET = (0.0, 0.0, 0.02)

#: The 21 points the reward's d^J uses: 17 link origins + the 4 fingertip points.
REWARD_POINTS: list[tuple[str, tuple[float, float, float]]] = [(name, (0.0, 0.0, 0.0)) for name in HAND_LINKS] + [
    (name, FINGERTIP_POINT_OFFSET) for name in FINGERTIP_LINKS
]
REWARD_POINT_NAMES = HAND_LINKS + [f"{name}_point" for name in FINGERTIP_LINKS]

#: Motor ids of the joints per role.
ABDUCTION_JOINTS = [0, 4, 8]
FINGER_FLEXION_JOINTS = [[1, 2, 3], [5, 6, 7], [9, 10, 11]]
THUMB_JOINTS = [12, 13, 14, 15]


def coupling_matrix(dexterity: str) -> np.ndarray:
    """(16, k) map from finger actions to normalised joint targets for a dexterity variant.

    * ``full``: 16 actions, identity.
    * ``mid``: 13 actions; the abduction joints 0, 4, 8 are fixed (held at 0 rad).
    * ``low``: 6 actions; index, middle and ring each move their 3 flexion joints together with one
      action (abduction fixed); the thumb keeps 3: swing (12), rotation (13), and one action for its
      two flexion joints (14, 15).
    """
    if dexterity == "full":
        return np.eye(16, dtype=np.float32)
    if dexterity == "mid":
        cols = [j for j in range(16) if j not in ABDUCTION_JOINTS]
        m = np.zeros((16, len(cols)), dtype=np.float32)
        for c, j in enumerate(cols):
            m[j, c] = 1.0
        return m
    if dexterity == "low":
        groups = FINGER_FLEXION_JOINTS + [[12], [13], [14, 15]]
        m = np.zeros((16, len(groups)), dtype=np.float32)
        for c, joints in enumerate(groups):
            m[joints, c] = 1.0
        return m
    raise ValueError(f"unknown dexterity {dexterity!r}; expected 'full', 'mid' or 'low'")


@dataclass(frozen=True)
class ActionConfig:
    """Parameters of the DexSinGrasp action shared by both agents."""

    palm_step_scale: float = ctl.PALM_STEP_SCALE
    """Palm translation target moves ``palm_step_scale * dt * a`` metres a control step."""
    enable_rotation: bool = False
    """Use the rotation part of the palm action (the original method keeps it off)."""
    finger_smoothing: float = ctl.FINGER_SMOOTHING
    """lambda of the finger target smoothing."""
    lock_rotation: bool = ctl.LOCK_ROTATION
    """floating hand with ``enable_rotation`` off: lock the palm's roll, pitch and yaw joints (PhysX
    limits [0, 0]; on by default), so that fingertip loads (the presses) do not tilt the palm: their
    drives alone let the load tilt it, whatever their stiffness, since the load passes through the
    light dummy links. ``False``: the compliant palm, held by those drives only. Each policy file
    records the palm it expects (:mod:`dexsingrasp_ms.hand_options`), and the evaluator and the
    trainers build the env with it (docs/notes/scripted_presets.md has the measured tilts)."""
    body_damping: float = sc.HAND_BODY_DAMPING
    """linear and angular damping (1/s) of the hand's bodies (every link of the floating hand, the palm and
    finger links on the arm). 0 by default (the shipped policies' setting); the original sets 100
    (``scene_config.ORIGINAL_HAND_BODY_DAMPING``), which slows the floating palm under the same actions
    (docs/notes/scripted_presets.md has the measurement)."""

    def __post_init__(self):
        for name, ok, need in (
            ("palm_step_scale", self.palm_step_scale > 0, "> 0"),
            ("finger_smoothing", 0 < self.finger_smoothing <= 1, "in (0, 1]"),
            ("body_damping", self.body_damping >= 0, ">= 0"),
        ):
            value = getattr(self, name)
            if not (np.isfinite(value) and ok):
                raise ValueError(f"action_config {name} must be finite and {need}, got {value!r}")


def _materials(links: list[str]) -> dict:
    return dict(
        _materials=dict(hand=dict(static_friction=1.0, dynamic_friction=1.0, restitution=0.0)),
        link={name: dict(material="hand", patch_radius=0.02, min_patch_radius=0.005) for name in links},
    )


class _LeapHandBase(BaseAgent):
    dexterity: str = "full"
    action_config: ActionConfig = ActionConfig()
    urdf_config = _materials(HAND_LINKS)
    disable_self_collisions = True
    palm_joints: list[str] = ROOT_JOINTS

    @classmethod
    def with_action_config(cls, **overrides) -> type:
        """A subclass of this agent with some :class:`ActionConfig` fields changed."""
        cfg = replace(cls.action_config, **overrides)
        return type(cls.__name__, (cls,), dict(action_config=cfg))

    def _finger_config(self) -> SmoothedFingerControllerConfig:
        return SmoothedFingerControllerConfig(
            joint_names=HAND_JOINTS,
            coupling=coupling_matrix(self.dexterity),
            smoothing=self.action_config.finger_smoothing,
        )

    def _palm_config(self):
        raise NotImplementedError

    @property
    def _controller_configs(self):
        all_joints = self.palm_joints + HAND_JOINTS
        # the same drives as the dexsingrasp mode's controllers (one source: dexsingrasp_ms.control)
        stiffness = list(self._palm_pd[0]) + [ctl.FINGER_STIFFNESS] * 16
        damping = list(self._palm_pd[1]) + [ctl.FINGER_DAMPING] * 16
        force = list(self._palm_pd[2]) + [ctl.FINGER_FORCE_LIMIT] * 16
        return dict(
            dexsingrasp=dict(palm=self._palm_config(), fingers=self._finger_config()),
            pd_joint_pos=PDJointPosControllerConfig(
                all_joints, None, None, stiffness, damping, force, normalize_action=False
            ),
            pd_joint_delta_pos=PDJointPosControllerConfig(
                all_joints, -0.02, 0.02, stiffness, damping, force, use_delta=True
            ),
            pd_joint_target_delta_pos=PDJointPosControllerConfig(
                all_joints, -0.02, 0.02, stiffness, damping, force, use_delta=True, use_target=True
            ),
        )

    def _after_loading_articulation(self):
        # the joints' nominal limits, kept for observations and the scripted policies before any
        # joint is locked (a locked joint's PhysX limits are [0, 0])
        self._nominal_qlimits = self.robot.get_qlimits()[0].clone()
        damping = float(self.action_config.body_damping)
        if damping != 0.0:
            for link in self._damped_links():
                for obj in link._objs:  # one per sub-scene
                    obj.linear_damping = damping
                    obj.angular_damping = damping

    def _damped_links(self) -> list:
        """The links that carry the original hand's body damping: the hand's (palm and fingers)."""
        return [self.robot.links_map[n] for n in HAND_LINKS]

    def _after_init(self):
        self.palm_link = self.robot.links_map[PALM_LINK]
        self.hand_links = [self.robot.links_map[n] for n in HAND_LINKS]
        self.fingertip_links = [self.robot.links_map[n] for n in FINGERTIP_LINKS]
        # the 21 reward points as (index into hand_links, offset in that link's frame)
        self._point_link_index = torch.tensor([HAND_LINKS.index(n) for n, _ in REWARD_POINTS], device=self.device)
        self._point_offsets = torch.tensor([off for _, off in REWARD_POINTS], dtype=torch.float32, device=self.device)
        self._palm_offset = torch.tensor(PALM_POINT_OFFSET, dtype=torch.float32, device=self.device)
        # hand_keypoints(): the palm point (on the palm link, index 0) first, then the 21 points
        self._keypoint_links = torch.cat([self._point_link_index.new_zeros(1), self._point_link_index])
        self._keypoint_offsets = torch.cat([self._palm_offset[None], self._point_offsets])
        self._pose_reader = None  # built lazily: GPU body indices exist only after the sim starts
        self._box_cache = None  # collision_boxes(): (pose reader, link index, local p, local q, half sizes)
        # Joint order of observations and of the 22-D action: palm joints, then motors 0..15.
        assert self.hand_links[0] is self.palm_link  # hand_link_poses()[:, 0] is the palm's pose
        names = [j.name for j in self.robot.active_joints]
        self.obs_joint_indices = torch.tensor(
            [names.index(n) for n in self.palm_joints + HAND_JOINTS], device=self.device
        )
        #: (22, 2) nominal limits of the observation's joints (its [-1, 1] scaling)
        self.obs_qlimits = self._nominal_qlimits.to(self.device)[self.obs_joint_indices]
        #: (22,) each: their lower ends and half spans, the arguments of ``observation.scale_joint_pos``
        self.obs_qlo = self.obs_qlimits[:, 0]
        self.obs_qhalf_span = 0.5 * (self.obs_qlimits[:, 1] - self.obs_qlimits[:, 0])

    def set_action(self, action):
        """ManiSkill's ``BaseAgent.set_action`` with its NaN check done in torch (``np.isnan`` on a tensor
        converts it to NumPy first, a large share of the control cost of one CPU env), extended to inf:
        the one finiteness check of a step (the controllers skip theirs)."""
        if not self.scene.gpu_sim_enabled and isinstance(action, torch.Tensor):
            check_finite(action, "action")
            self.controller.set_action(action)
        else:
            super().set_action(action)

    # ------------------------------------------------------------------ batched kinematic queries
    def hand_link_poses(self) -> torch.Tensor:
        """(B, 17, 7) poses of ``hand_links`` (``HAND_LINKS`` order; the palm link first), one read."""
        if self._pose_reader is None:
            self._pose_reader = PoseReader(self.scene, self.hand_links)
        return self._pose_reader()

    def hand_keypoints(self, link_poses: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """World positions of the palm reference point (B, 3) and the 21 reward points (B, 21, 3).

        The 21 points are the 17 link origins, then the 4 fingertip points (``REWARD_POINT_NAMES``).
        ``link_poses``: this step's :meth:`hand_link_poses` if the caller has read them already.
        """
        raw = self.hand_link_poses() if link_poses is None else link_poses
        # the palm point (palm link, index 0) and the 21 points in one batched rotation: every
        # point's arithmetic is the same as rotating it alone, in half the tensor ops
        sel = raw[:, self._keypoint_links]  # (B, 22, 7): each point's link pose, one gather
        points = sel[..., :3] + quat_apply(sel[..., 3:], self._keypoint_offsets.expand(raw.shape[0], -1, -1))
        return points[:, 0], points[:, 1:]

    def collision_boxes(self) -> tuple[torch.Tensor, torch.Tensor]:
        """World poses (B, K, 7) ``[x, y, z, qw, qx, qy, qz]`` and half sizes (K, 3) of the robot's collision boxes.

        For robot self-filtering of a point cloud: pass ``(poses[i], half_sizes)`` as ``robot_boxes``
        to :func:`~dexsingrasp_ms.perception.process_rgbd` (or the (1, K, 7) poses of a one-env
        scene as they are), which drops the points inside the boxes grown by a margin.

        One box per collision shape of every link of ``self.robot.links``, in link then shape
        order (``self.collision_box_links`` names each box's link). The hand links have exactly one
        box each (the URDFs' box collisions: centre = the collision origin in the link frame, half
        the URDF size), so the floating hand gives K = 17 and the boxes are the hand's collision
        geometry exactly. The xArm's links (``xarm6_leap_hand``, K = 25) add two boxes (link2,
        link3) and six cylinders, which enter as their bounding boxes (half sizes (half length,
        radius, radius) along SAPIEN's x-aligned cylinder axis; capsules and spheres likewise).
        Links without collision shapes (the floating hand's root and dummy links) give none.

        The local shapes are read once from the built SAPIEN links (the first sub-scene's; every
        sub-scene builds the same robot) and cached; each call composes them with the batched link
        poses, so it costs one pose read plus a few batched tensor ops.
        """
        if self._box_cache is None:
            self._box_cache = self._build_box_cache()
        reader, link_idx, local_p, local_q, half = self._box_cache
        raw = reader()[:, link_idx]  # (B, K, 7) pose of each box's link
        lp, lq = raw[..., :3], raw[..., 3:]
        b = raw.shape[0]
        centres = lp + quat_apply(lq, local_p.expand(b, -1, -1))
        quats = quaternion_multiply(lq, local_q.expand(b, -1, -1))
        return torch.cat([centres, quats], dim=-1), half

    def _build_box_cache(self):
        links, link_idx, local_p, local_q, half, names = [], [], [], [], [], []
        for link in self.robot.links:
            shapes = link._objs[0].collision_shapes  # a PhysxArticulationLinkComponent (a PhysxRigidBody)
            boxes = []
            for shape in shapes:
                if isinstance(shape, sapien.physx.PhysxCollisionShapeBox):
                    h = [float(v) for v in shape.half_size]
                elif isinstance(shape, sapien.physx.PhysxCollisionShapeCylinder):
                    h = [shape.half_length, shape.radius, shape.radius]
                elif isinstance(shape, sapien.physx.PhysxCollisionShapeCapsule):
                    h = [shape.half_length + shape.radius, shape.radius, shape.radius]
                elif isinstance(shape, sapien.physx.PhysxCollisionShapeSphere):
                    h = [shape.radius] * 3
                else:  # meshes, planes: none in our URDFs
                    continue
                boxes.append((shape.local_pose, h))
            if not boxes:
                continue
            links.append(link)
            for pose, h in boxes:
                link_idx.append(len(links) - 1)
                local_p.append([float(v) for v in pose.p])
                local_q.append([float(v) for v in pose.q])
                half.append(h)
                names.append(link.name)
        self.collision_box_links = names

        def tensor(rows, width):
            return torch.tensor(rows, dtype=torch.float32, device=self.device).reshape(-1, width)

        index = torch.tensor(link_idx, dtype=torch.long, device=self.device)
        return PoseReader(self.scene, links), index, tensor(local_p, 3), tensor(local_q, 4), tensor(half, 3)

    def palm_point(self) -> torch.Tensor:
        """(B, 3) world position of the palm reference point."""
        pose = self.palm_link.pose
        return pose.p + quat_apply(pose.q, self._palm_offset.expand(pose.p.shape[0], 3))

    def drive_targets(self) -> torch.Tensor:
        """(B, 22) drive targets in observation order.

        On the CPU, when the controllers are this package's target-keeping joint controllers whose
        joints are the observation's joints in order (the floating hands), their ``_target_qpos``
        are the drive targets: every write of a target goes through ``set_drive_target`` with
        exactly those float32 values (``set_drive_targets_fast``), so no PhysX read is needed.
        Otherwise read straight from the PhysX joints: ManiSkill's ``get_drive_targets`` wraps
        every active joint's target in its own tensor first (twice the time, for the same float32s).
        """
        robot = self.robot
        if self.scene.gpu_sim_enabled:
            return robot.get_drive_targets()[:, self.obs_joint_indices]
        held = self._held_target_controllers()
        if held and all(c._target_qpos is not None for c in held):
            return torch.cat([c._target_qpos for c in held], dim=1)
        px = getattr(self, "_px_obs_joints", None)
        if px is None:
            px = self._px_obs_joints = [robot.active_joints[i]._objs[0] for i in self.obs_joint_indices.tolist()]
        targets = np.concatenate([j.get_drive_target() for j in px])
        return torch.from_numpy(targets)[None].to(self.device)

    def _held_target_controllers(self) -> tuple:
        """The current controller's sub-controllers if each keeps its drive targets
        (``_TargetJointController``) and together they drive the observation's joints in order;
        else (). Memoised per controller object (a control-mode switch gives a new one)."""
        ctrl = self.controller
        memo = getattr(self, "_held_memo", None)
        if memo is not None and memo[0] is ctrl:
            return memo[1]
        subs = tuple(getattr(ctrl, "controllers", {}).values()) or (ctrl,)
        held = ()
        if all(isinstance(c, _TargetJointController) for c in subs):
            order = torch.cat([torch.as_tensor(c.active_joint_indices).long().cpu() for c in subs])
            if torch.equal(order, self.obs_joint_indices.long().cpu()):
                held = subs
        self._held_memo = (ctrl, held)
        return held

    def joint_state(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """qpos, qvel, qf (B, 22) in observation order, and the (22, 2) limits."""
        idx = self.obs_joint_indices
        robot = self.robot
        return robot.get_qpos()[:, idx], robot.get_qvel()[:, idx], robot.get_qf()[:, idx], self.obs_qlimits


# ------------------------------------------------------------------------------------------- floating
@register_agent()
class FloatingLeapHand(_LeapHandBase):
    """LEAP hand on 6 dummy joints (x, y, z prismatic; roll, pitch, yaw revolute), fixed world root.

    Place the root where the palm should start (``initial_pose``): all-zero qpos is the start.
    """

    uid = "floating_leap_hand"
    urdf_path = str(ASSET_DIR / "floating_leap_hand_right.urdf")
    keyframes = dict(rest=Keyframe(pose=sapien.Pose(p=[0, 0, 0.3]), qpos=np.zeros(22)))
    _palm_pd = (ctl.FLOATING_PALM_STIFFNESS, ctl.FLOATING_PALM_DAMPING, ctl.FLOATING_PALM_FORCE_LIMIT)

    def _damped_links(self) -> list:
        """Every link, the 6 dummy root links too: the original's floating hand is one asset, all of
        whose bodies carry the damping."""
        return list(self.robot.links)

    def _after_loading_articulation(self):
        super()._after_loading_articulation()
        cfg = self.action_config
        if cfg.lock_rotation and not cfg.enable_rotation:
            for joint in self.robot.active_joints:
                if joint.name in ROOT_JOINTS[3:]:  # roll, pitch, yaw
                    for obj in joint._objs:  # one per sub-scene
                        obj.set_limits([[0.0, 0.0]])

    def _palm_config(self):
        cfg = self.action_config
        return PalmDeltaControllerConfig(
            joint_names=ROOT_JOINTS,
            palm_step_scale=cfg.palm_step_scale,
            enable_rotation=cfg.enable_rotation,
        )


@register_agent()
class FloatingLeapHandMid(FloatingLeapHand):
    uid = "floating_leap_hand_mid"
    dexterity = "mid"


@register_agent()
class FloatingLeapHandLow(FloatingLeapHand):
    uid = "floating_leap_hand_low"
    dexterity = "low"


# ------------------------------------------------------------------------------------------- xArm6
#: xArm6 qpos that puts the palm 0.3 m above the table centre, palm down, fingers along +x, when
#: the arm base stands at ``XARM_BASE_POSE`` (solved once by IK; see ``tests/test_agents.py``).
XARM_BASE_POSE = sapien.Pose(p=[-0.45, 0.0, 0.0])
XARM_REST_QPOS = np.array([-0.10219, -0.19177, -0.71672, -0.0001, 0.90849, -1.67289])


@register_agent()
class XArm6LeapHand(_LeapHandBase):
    """The LEAP hand on our xArm6 at the flange; the palm action goes through end-effector IK."""

    uid = "xarm6_leap_hand"
    urdf_path = str(ASSET_DIR / "xarm6_leap_hand_right.urdf")
    urdf_config = _materials(HAND_LINKS + [f"link{i}" for i in range(1, 7)])
    palm_joints = ARM_JOINTS
    _palm_pd = (ctl.XARM_STIFFNESS, ctl.XARM_DAMPING, ctl.XARM_FORCE_LIMIT)
    keyframes = dict(rest=Keyframe(pose=XARM_BASE_POSE, qpos=np.concatenate([XARM_REST_QPOS, np.zeros(16)])))

    def _palm_config(self):
        cfg = self.action_config
        return PalmEEControllerConfig(
            joint_names=ARM_JOINTS,
            ee_link=PALM_LINK,
            urdf_path=self.urdf_path,
            palm_step_scale=cfg.palm_step_scale,
            enable_rotation=cfg.enable_rotation,
        )


@register_agent()
class XArm6LeapHandMid(XArm6LeapHand):
    uid = "xarm6_leap_hand_mid"
    dexterity = "mid"


@register_agent()
class XArm6LeapHandLow(XArm6LeapHand):
    uid = "xarm6_leap_hand_low"
    dexterity = "low"


AGENT_UIDS = {
    ("floating", "full"): "floating_leap_hand",
    ("floating", "mid"): "floating_leap_hand_mid",
    ("floating", "low"): "floating_leap_hand_low",
    ("xarm6", "full"): "xarm6_leap_hand",
    ("xarm6", "mid"): "xarm6_leap_hand_mid",
    ("xarm6", "low"): "xarm6_leap_hand_low",
}
#: the tasks' agent when ``robot_uids`` is not given
DEFAULT_ROBOT_UID = AGENT_UIDS[("floating", "full")]


def resolve_robot_uid(robot_uids: str = DEFAULT_ROBOT_UID, dexterity: str | None = None) -> str:
    """The agent uid the env kwargs ``robot_uids`` and ``dexterity`` build: ``dexterity`` ("full",
    "mid", "low") picks that variant of the chosen hand (floating or xArm6); None keeps ``robot_uids``."""
    if dexterity is None:
        return robot_uids
    base = "xarm6" if robot_uids.startswith("xarm6") else "floating"
    if (base, dexterity) not in AGENT_UIDS:
        raise ValueError(f"unknown dexterity {dexterity!r}; expected 'full', 'mid' or 'low'")
    return AGENT_UIDS[(base, dexterity)]
