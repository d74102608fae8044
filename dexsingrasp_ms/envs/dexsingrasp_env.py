"""DexSinGrasp tasks: singulate a target cube out of clutter with a LEAP hand, grasp it, lift it.

One parameterised task class, registered as ``DexSinGrasp-SO``, ``-D4``, ``-D6``, ``-D8``, ``-R4``,
``-R6`` and ``-R8`` (300 control steps).

**Scene.** A 1 x 1 m table whose top is at ``TABLE_HEIGHT``; a 9 cm target cube at the table
centre; up to 8 neighbours. Dense D-n: 9 cm cubes in n of the 8 outer cells of a 3 x 3 grid at
10 cm spacing (1 cm gaps), drawn per episode. Random R-n: a pre-generated arrangement of 1x1 /
1x2 / 1x3 cuboids with yaw (``split`` "train" or "test"), drawn per episode, from the loose sets by
default (``arrangements="loose"``: R-4 / R-6 placed at random around the target, gaps 1-5 cm; R-8
certified singulation-necessary) or ``"tight"`` (every target side filled first, gaps 1.0-1.8 cm, a
harder variant beyond the paper) or a path to an ``.npz`` of the generator. Every 1x1 cube weighs
0.365 kg (500 kg/m^3), the 1x2 / 1x3 pieces are at 1000 kg/m^3. Every sub-scene holds
the same actors (8 neighbour slots x the piece types the task uses), so layouts change by moving
poses only: unused pieces rest on a parking shelf under the table, out of every camera's view.

**Robot.** ``robot_uids`` picks the floating hand or the xArm6 hand (``dexterity`` "full", "mid",
"low" picks the variant); the palm starts 0.3 m above the table, all joints at 0.

**Success.** Target centre within 0.05 m of the goal (0, 0, 0.305) above the table, latched for
the rest of the episode. ``info`` has ``success``, ``fail`` (never: episodes end on timeout),
``elapsed_steps``, ``first_success_step`` (-1 until success; the AS metric), the reward terms and,
with physics randomisation on, ``physics_draws`` (the episode's (B,) values per randomised key).

**Observations.** ``state``: the 168-D teacher vector (see :mod:`dexsingrasp_ms.envs.observation`,
``OBS_SLICES``); ``state_dict``: the same pieces by name; ``pointcloud``: the fused cloud of two
side cameras, cropped to the clutter, table removed, exactly ``num_points`` (1024) points per env,
plus the non-privileged pieces.

**Student options** (point-cloud mode only). ``student_obs=True``: the cloud leaves out the robot
(as a deployment self-filters it) and ``obs["student_state"]`` (B, 147) holds the student's
non-visual pieces (``STUDENT_STATE_PIECES``: the robot and action pieces, the cloud centroid
instead of the object state, hand-cloud distances, time; no singulation distances).
``student_encoder=PATH`` (an encoder or student checkpoint; implies ``student_obs``) adds
``obs["student"]`` (B, 275) = those pieces + the frozen encoder's 128-D cloud feature: the paper's
student observation, computed by the same code for data, evaluation and deployment.
``privileged_state=True`` adds the teacher's 168-D vector as ``obs["state"]`` (data collection).

**Reproducibility.** On ``physx_cpu`` a seeded ``reset(seed=s)`` rebuilds the scene (ManiSkill's
``reconfigure``; its cost: docs/environment.md), so seed ``s`` gives the same episode whatever ran before: PhysX keeps
contact state across pose-only resets (the same seed and actions after another episode match
bit for bit until the first finger contact, then drift apart), and neither waking, re-adding the
bodies nor PhysX's enhanced determinism clears it. ``rebuild_on_seeded_reset=False`` keeps
pose-only resets (faster, history-dependent); unseeded resets and partial (``env_idx``) resets
only move poses.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import sapien
import torch
from mani_skill.agents.registration import REGISTERED_AGENTS
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs.pose import Pose
from mani_skill.utils.structs.types import GPUMemoryConfig, SceneConfig, SimConfig

from dexsingrasp_ms import control as ctl
from dexsingrasp_ms import scene_config as sc
from dexsingrasp_ms.agents.leap_hand import AGENT_UIDS, DEFAULT_ROBOT_UID, ActionConfig, resolve_robot_uid
from dexsingrasp_ms.clutter.dense import DENSE_CELLS, sample_dense_cells
from dexsingrasp_ms.clutter.specs import MAX_NEIGHBOURS, TYPE_HALF_SIZES
from dexsingrasp_ms.envs import domain_randomization as dr_physics
from dexsingrasp_ms.envs import observation as ob
from dexsingrasp_ms.envs.pointcloud import CropBox, process_pointcloud
from dexsingrasp_ms.envs.reward import (
    RewardConfig,
    hand_target_distances,
    min_neighbour_displacement,
    singulation_stage_reward,
    singulation_stage_success,
    singulation_term,
    unified_reward,
)
from dexsingrasp_ms.geometry import box_surface_points, quat_apply, quat_to_euler_xyz, yaw_to_quat
from dexsingrasp_ms.pose_reader import PoseReader
from dexsingrasp_ms.scalars import scalar
from dexsingrasp_ms.tasks import CUBOID_TASKS, MAX_EPISODE_STEPS, TASK_SPECS, arrangement_file

#: Cuboid task id suffix -> (layout kind, number of neighbours), read from the task registry.
TASKS: dict[str, tuple[str, int]] = {k: (TASK_SPECS[k].layout, TASK_SPECS[k].num_neighbours) for k in CUBOID_TASKS}
CUBE_HALF = float(TYPE_HALF_SIZES[0][0])
#: Paper cameras (eye, look-at) relative to the table centre.
CAMERAS = {
    "left": ((-0.34, -0.04, 0.18), (0.20, 0.01, 0.0)),
    "right": ((0.34, 0.03, 0.21), (-0.38, -0.04, 0.0)),
}
PARK_SHELF_TOP = -0.30


def park_position(slot: int, ptype: int) -> tuple[float, float, float]:
    """Resting place of an unused piece on the parking shelf under the table."""
    y = (-0.36, -0.15, 0.15)[ptype]
    return (-0.385 + 0.11 * slot, y, PARK_SHELF_TOP + float(TYPE_HALF_SIZES[ptype][2]))


class DexSinGraspEnv(BaseEnv):
    SUPPORTED_ROBOTS = list(AGENT_UIDS.values())
    SUPPORTED_REWARD_MODES = ["dense", "normalized_dense", "sparse", "none"]
    SUPPORTED_OBS_MODES = ["state", "state_dict", "pointcloud", "none", "sensor_data", "rgb", "depth", "rgbd"]
    #: clutter kinds this class builds (``layout=``); a subclass with other clutter names its own
    LAYOUTS = ("dense", "random")

    def __init__(
        self,
        *args,
        layout: str = "dense",
        num_neighbours: int = 8,
        robot_uids: str = DEFAULT_ROBOT_UID,
        dexterity: str | None = None,
        split: str = "train",
        arrangements: str = "loose",
        reward_config: dict | None = None,
        action_config: dict | None = None,
        domain_randomization: dict | None = None,
        num_points: int = 1024,
        pointcloud_sampler: str = "voxel",
        pointcloud_source: str = "render",
        camera_resolution: tuple[int, int] = (160, 120),
        student_obs: bool = False,
        student_encoder: str | None = None,
        privileged_state: bool = False,
        reconfiguration_freq: int | None = None,
        rebuild_on_seeded_reset: bool = True,
        **kwargs,
    ):
        self.rebuild_on_seeded_reset = bool(rebuild_on_seeded_reset)
        if layout not in self.LAYOUTS:
            raise ValueError(f"layout must be one of {self.LAYOUTS}, got {layout!r}")
        if not 0 <= num_neighbours <= MAX_NEIGHBOURS:
            raise ValueError(f"num_neighbours must be in [0, {MAX_NEIGHBOURS}], got {num_neighbours}")
        if split not in ("train", "test"):
            raise ValueError(f"split must be 'train' or 'test', got {split!r}")
        arrangement_file(arrangements)  # a bad name raises here, naming it
        if layout == "random" and num_neighbours not in (4, 6, 8):
            raise ValueError(f"random layouts exist for 4, 6 or 8 neighbours, got {num_neighbours}")
        robot_uids = resolve_robot_uid(robot_uids, dexterity)
        if robot_uids not in self.SUPPORTED_ROBOTS:
            raise ValueError(f"unsupported robot_uids {robot_uids!r}; supported: {self.SUPPORTED_ROBOTS}")
        obs_mode = kwargs.get("obs_mode", "state")
        if obs_mode is not None and obs_mode not in self.SUPPORTED_OBS_MODES:
            raise ValueError(f"unsupported obs_mode {obs_mode!r}; supported: {self.SUPPORTED_OBS_MODES}")
        if student_encoder is not None:
            student_obs = True
        for name, on in (("student_obs", student_obs), ("privileged_state", privileged_state)):
            if on and obs_mode != "pointcloud":
                raise ValueError(
                    f"{name} adds to point-cloud observations; it needs obs_mode='pointcloud', got {obs_mode!r}"
                )
        self.student_obs = bool(student_obs)
        self.privileged_state = bool(privileged_state)
        self.student_encoder_path = student_encoder
        self._student_encoder = None
        if student_encoder is not None:
            from dexsingrasp_ms.cloud_encoder import load_encoder

            self._student_encoder = load_encoder(student_encoder)  # errors name the file
        self.layout = layout
        self.num_neighbours = num_neighbours
        self.split = split
        self.arrangements = arrangements
        self.reward_cfg = RewardConfig(**(reward_config or {}))
        self.action_cfg = replace(ActionConfig(), **(action_config or {}))
        self.dr = dict(object_pos_noise=0.0, object_yaw_noise=0.0, hand_pos_noise=0.0)
        self.dr.update({k: None for k in dr_physics.PHYSICS_KEYS})
        if domain_randomization:
            unknown = set(domain_randomization) - set(self.dr)
            if unknown:
                raise ValueError(f"unknown domain_randomization keys {sorted(unknown)}; known: {sorted(self.dr)}")
            self.dr.update(domain_randomization)
        self.dr.update(dr_physics.check_noises(self.dr))
        self._physics_ranges = dr_physics.check_ranges(self.dr)
        self.physics_draws: dict[str, torch.Tensor] = {}
        if isinstance(num_points, bool) or not isinstance(num_points, (int, np.integer)) or num_points < 1:
            raise ValueError(f"num_points must be a positive integer, got {num_points!r}")
        self.num_points = int(num_points)
        if pointcloud_sampler not in ("voxel", "fps"):
            raise ValueError(f"pointcloud_sampler must be 'voxel' or 'fps', got {pointcloud_sampler!r}")
        self.pointcloud_sampler = pointcloud_sampler
        if pointcloud_source not in ("render", "mesh"):
            raise ValueError(f"pointcloud_source must be 'render' or 'mesh', got {pointcloud_source!r}")
        self.pointcloud_source = pointcloud_source
        self._mesh_cloud = None
        self.camera_resolution = tuple(camera_resolution)
        self.piece_types = [] if num_neighbours == 0 else ([0, 1, 2] if layout == "random" else [0])
        if layout == "random":
            from dexsingrasp_ms.clutter.arrangements import load_random_arrangements

            self._arrangements_np = load_random_arrangements(num_neighbours, split, arrangement_file(arrangements))
        if reconfiguration_freq is None:
            reconfiguration_freq = 0  # layouts change by poses; nothing needs rebuilding
        super().__init__(*args, robot_uids=robot_uids, reconfiguration_freq=reconfiguration_freq, **kwargs)

    def reset(self, seed=None, options=None):
        """ManiSkill's reset; on the CPU simulator a seeded full reset rebuilds the scene (see the
        module docstring, *Reproducibility*)."""
        if (
            seed is not None
            and self.rebuild_on_seeded_reset
            and getattr(self, "scene", None) is not None  # (the first reset builds it anyway)
            and not self.gpu_sim_enabled
            and "env_idx" not in (options or {})
            and "reset_to_env_states" not in (options or {})
        ):
            options = dict(options or {})
            options.setdefault("reconfigure", True)
        return super().reset(seed=seed, options=options)

    # ------------------------------------------------------------------------------- configuration
    @property
    def _default_sim_config(self):
        return SimConfig(
            sim_freq=sc.SIM_FREQ,
            control_freq=sc.CONTROL_FREQ,
            scene_config=SceneConfig(
                solver_position_iterations=sc.SOLVER_POSITION_ITERATIONS,
                solver_velocity_iterations=sc.SOLVER_VELOCITY_ITERATIONS,
                contact_offset=sc.CONTACT_OFFSET,
                rest_offset=sc.REST_OFFSET,
                bounce_threshold=2.0,
            ),
            gpu_memory_config=GPUMemoryConfig(
                max_rigid_contact_count=2**21, max_rigid_patch_count=2**19, found_lost_pairs_capacity=2**25
            ),
        )

    def camera_configs(self) -> list[CameraConfig]:
        """The two side cameras, placed as in the paper (what both point-cloud sources see)."""
        w, h = self.camera_resolution
        h_table = sc.TABLE_HEIGHT
        cfgs = []
        for name, (eye, target) in CAMERAS.items():
            pose = sapien_utils.look_at(
                eye=[eye[0], eye[1], eye[2] + h_table], target=[target[0], target[1], target[2] + h_table]
            )
            cfgs.append(CameraConfig(name, pose, width=w, height=h, fov=1.2, near=0.01, far=2.0))
        return cfgs

    @property
    def _default_sensor_configs(self):
        # the mesh source computes the cameras' view itself: no camera is rendered
        return [] if self.pointcloud_source == "mesh" else self.camera_configs()

    @property
    def _default_human_render_camera_configs(self):
        pose = sapien_utils.look_at(eye=[0.55, -0.45, 0.55], target=[0.0, 0.0, 0.1])
        return CameraConfig("render_camera", pose, width=512, height=512, fov=1.0, near=0.01, far=10.0)

    # ----------------------------------------------------------------------------------- loading
    def _load_agent(self, options: dict):
        cls = REGISTERED_AGENTS[self.robot_uids].agent_cls
        if self.action_cfg != cls.action_config:
            cls = cls.with_action_config(**self.action_cfg.__dict__)
        pose = cls.keyframes["rest"].pose
        pose = sapien.Pose(p=np.asarray(pose.p) + [0, 0, sc.TABLE_HEIGHT], q=pose.q)
        self.agent = cls(self.scene, self._control_freq, self._control_mode, initial_pose=pose)

    def render_material(self, color) -> sapien.render.RenderMaterial:
        """The env's one render material per colour: creating one costs ~20 ms, and every scene
        rebuild (each seeded reset on the CPU) would otherwise make one per actor."""
        cache = self.__dict__.setdefault("_render_materials", {})
        key = tuple(float(c) for c in color)
        if key not in cache:
            cache[key] = sapien.render.RenderMaterial(base_color=list(key))
        return cache[key]

    def _box(self, name, half, density, color, pose, static=False, friction=sc.FRICTION):
        builder = self.scene.create_actor_builder()
        mat = sapien.pysapien.physx.PhysxMaterial(static_friction=friction, dynamic_friction=friction, restitution=0.0)
        builder.add_box_collision(half_size=half, material=mat, density=density)
        builder.add_box_visual(half_size=half, material=self.render_material(color))
        builder.initial_pose = pose
        self.__dict__.setdefault("_body_colours", {})[name] = tuple(float(c) for c in color)
        return builder.build_static(name=name) if static else builder.build(name=name)

    def _load_table(self):
        h = sc.TABLE_HEIGHT
        tx, ty, tz = sc.TABLE_SIZE
        table_pose = sapien.Pose(p=[0, 0, h - tz / 2])
        self.table = self._box("table", [tx / 2, ty / 2, tz / 2], 1000, [0.75, 0.7, 0.62, 1], table_pose, static=True)

    def _load_scene(self, options: dict):
        """The table, then the task's clutter (:meth:`_load_clutter`), then the per-env buffers every
        task shares (:meth:`_init_task_buffers`), then this build's physics randomisation."""
        self._load_table()
        static = self._load_clutter()
        self._init_task_buffers(static)
        self._randomize_physics()

    def _load_clutter(self) -> list:
        """Build the target and neighbour actors and the task's layout tables; returns the static
        actors besides the table that the point cloud leaves out. Cuboid tasks: the target cube,
        one actor per (slot, piece type), parked on a shelf below the table while unused."""
        h = sc.TABLE_HEIGHT
        shelf_pose = sapien.Pose(p=[0, 0, h + PARK_SHELF_TOP - 0.01])
        self.park_shelf = self._box("park_shelf", [0.48, 0.48, 0.01], 1000, [0.3, 0.3, 0.3, 1], shelf_pose, static=True)
        self.target = self._box(
            "target", [CUBE_HALF] * 3, sc.TARGET_DENSITY, [0.55, 0.2, 0.75, 1], sapien.Pose(p=[0, 0, h + CUBE_HALF])
        )
        # pieces[s][k]: neighbour slot s, piece type self.piece_types[k]
        self.pieces = []
        colours = ([0.2, 0.55, 0.85, 1], [0.25, 0.7, 0.45, 1], [0.9, 0.6, 0.2, 1])
        for s in range(MAX_NEIGHBOURS if self.piece_types else 0):
            row = []
            for t in self.piece_types:
                park = park_position(s, t)
                row.append(
                    self._box(
                        f"piece_{s}_type{t}", TYPE_HALF_SIZES[t].tolist(), sc.PIECE_DENSITY[t], colours[t],
                        sapien.Pose(p=[park[0], park[1], h + park[2]]),
                    )
                )  # fmt: skip
            self.pieces.append(row)
        self._target_surface = torch.as_tensor(box_surface_points([CUBE_HALF] * 3, 1024), device=self.device)
        self._park = torch.tensor(
            [[park_position(s, t) for t in self.piece_types] for s in range(len(self.pieces))], device=self.device
        ).reshape(len(self.pieces), len(self.piece_types), 3) + torch.tensor([0, 0, h], device=self.device)
        if self.layout == "random":
            self._arrangements = torch.as_tensor(np.array(self._arrangements_np), device=self.device)
        if self.piece_types != list(range(len(self.piece_types))):
            raise RuntimeError(f"piece types must be 0..T-1 in order (neighbour_positions), got {self.piece_types}")
        return [self.park_shelf]

    def _init_task_buffers(self, static_actors: list) -> None:
        """Per-env buffers of every task (goal, episode start, success latch, previous action)."""
        b, dev = self.num_envs, self.device
        self._table_offset = torch.tensor([0, 0, sc.TABLE_HEIGHT], device=dev)  # table frame = world - this
        self._goal = torch.tensor(sc.GOAL_POS, device=dev) + self._table_offset
        self._goal_b = self._goal[None]  # (1, 3), broadcast against (B, 3)
        self._pose_reader = None
        self._exclude_seg_ids = torch.tensor([int(a.per_scene_id[0]) for a in [self.table, *static_actors]], device=dev)
        self._prev_action = torch.zeros(b, 22, device=dev)
        self._slot_type = torch.full((b, MAX_NEIGHBOURS), -1, dtype=torch.long, device=dev)
        self._neigh_init = torch.zeros(b, MAX_NEIGHBOURS, 3, device=dev)
        self._target_init = torch.zeros(b, 3, device=dev)
        self._success = torch.zeros(b, dtype=torch.bool, device=dev)
        self._first_success = torch.full((b,), -1, dtype=torch.long, device=dev)
        self._layout_changed()

    def _layout_changed(self) -> None:
        """Recompute what the step reads of ``_slot_type`` (which only resets and ``set_state_dict``
        write): the active-neighbour mask and the gather index of each slot's active piece."""
        self._neigh_mask = self._slot_type >= 0
        # pieces[s][k] has type piece_types[k] == k (asserted at load), so a slot's active piece is
        # its type's index; an unused slot (-1) reads its first (parked) piece
        self._neigh_kind = self._slot_type.clamp(min=0)[..., None, None].expand(-1, -1, 1, 3)  # (B, 8, 1, 3)

    def _randomize_physics(self) -> None:
        """Draw and apply this build's physics randomisation (:mod:`.domain_randomization`);
        ``physics_draws`` holds the (B,) values per enabled key. Called at the end of
        ``_load_scene``: after the robot and the table exist, before a GPU simulation is set up."""
        self._drive_gains = None  # the robot was (re)built
        self.physics_draws = {}
        if not any(r is not None for r in self._physics_ranges.values()):
            return
        rng = getattr(self, "_batched_episode_rng", None)
        if rng is None:
            from mani_skill.envs.utils.randomization.batched_rng import BatchedRNG

            rng = BatchedRNG.from_seeds(list(range(self.num_envs)))
        draws = dr_physics.sample_physics(rng, self._physics_ranges, self.num_envs)
        if "hand_friction" in draws:
            dr_physics.set_friction(list(self.agent.robot.links), draws["hand_friction"])
        if "table_friction" in draws:
            dr_physics.set_friction(self.table, draws["table_friction"])
        if "joint_stiffness_scale" in draws or "joint_damping_scale" in draws:
            from dexsingrasp_ms.agents.leap_hand import HAND_JOINTS

            fingers = [j for j in self.agent.robot.active_joints if j.name in HAND_JOINTS]
            dr_physics.scale_drives(fingers, draws.get("joint_stiffness_scale"), draws.get("joint_damping_scale"))
        self.physics_draws = {k: torch.as_tensor(v, dtype=torch.float32, device=self.device) for k, v in draws.items()}

    # ------------------------------------------------------------------------------ episodes
    def sample_layout(self, n_envs: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """A batch of cuboid layouts: neighbour xy (n, 8, 2), yaw (n, 8), piece type (n, 8) with -1 unused."""
        if self.layout not in DexSinGraspEnv.LAYOUTS:
            raise ValueError(f"sample_layout draws cuboid layouts; this task's layout is {self.layout!r}")
        k, dev = self.num_neighbours, self.device
        xy = torch.zeros(n_envs, MAX_NEIGHBOURS, 2, device=dev)
        yaw = torch.zeros(n_envs, MAX_NEIGHBOURS, device=dev)
        types = torch.full((n_envs, MAX_NEIGHBOURS), -1, dtype=torch.long, device=dev)
        if k == 0:
            return xy, yaw, types
        if self.layout == "dense":
            cells = sample_dense_cells(k, n_envs, device=dev)
            xy[:, :k] = torch.as_tensor(DENSE_CELLS, dtype=torch.float32, device=dev)[cells]
            types[:, :k] = 0
        else:
            idx = torch.randint(len(self._arrangements), (n_envs,), device=dev)
            arr = self._arrangements[idx, 1:]  # (n, 8, 4): x, y, yaw, type
            xy, yaw, types = arr[..., :2].clone(), arr[..., 2].clone(), arr[..., 3].round().long()
        if self.dr["object_pos_noise"] > 0:
            xy = xy + (torch.rand_like(xy) * 2 - 1) * self.dr["object_pos_noise"]
        if self.dr["object_yaw_noise"] > 0:
            yaw = yaw + (torch.rand_like(yaw) * 2 - 1) * self.dr["object_yaw_noise"]
        return xy, yaw, types

    def episode_layout(self, seed: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The cuboid layout (xy (1, 8, 2), yaw (1, 8), types (1, 8)) that ``reset(seed=seed)`` of a
        single env places, drawn without resetting or stepping: ManiSkill runs
        ``_initialize_episode`` under ``torch.manual_seed(seed)``, and :meth:`sample_layout` is its
        first draw. Torch's RNG state (and the env's) is left as it was."""
        if self.num_envs != 1:
            raise ValueError(f"episode_layout is the layout of a single env's seeded reset; num_envs={self.num_envs}")
        dev = torch.device(self.device)
        with torch.random.fork_rng(devices=[dev.index or 0] if dev.type == "cuda" else []):
            torch.manual_seed(int(seed))
            return self.sample_layout(1)

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        """Place the clutter (:meth:`_place_clutter`), restart the shared per-env buffers, reset the robot."""
        with torch.device(self.device):
            n = len(env_idx)
            target_init, neigh_init, slot_type = self._place_clutter(env_idx)
            self._slot_type[env_idx] = slot_type
            self._layout_changed()
            self._neigh_init[env_idx] = neigh_init
            self._target_init[env_idx] = target_init
            self._prev_action[env_idx] = 0.0
            self._success[env_idx] = False
            self._first_success[env_idx] = -1
            self._reset_robot(n)

    def _place_clutter(self, env_idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Pose the clutter of the envs ``env_idx`` at rest for a new episode; returns the target's
        initial centre (n, 3), the neighbour slots' initial centres (n, 8, 3) and their piece types
        (n, 8), -1 for unused slots. Cuboid tasks: a :meth:`sample_layout` draw, unused pieces parked."""
        with torch.device(self.device):
            n = len(env_idx)
            h = sc.TABLE_HEIGHT
            xy, yaw, types = self.sample_layout(n)
            self.target.set_pose(
                Pose.create_from_pq(torch.tensor([0.0, 0.0, h + CUBE_HALF], device=self.device).expand(n, 3))
            )
            for s, row in enumerate(self.pieces):
                for k, (t, actor) in enumerate(zip(self.piece_types, row, strict=False)):
                    active = (types[:, s] == t)[:, None]
                    pos = torch.cat([xy[:, s], torch.full((n, 1), h + float(TYPE_HALF_SIZES[t][2]))], dim=1)
                    p = torch.where(active, pos, self._park[s, k].expand(n, 3))
                    q = torch.where(
                        active, yaw_to_quat(yaw[:, s]), torch.tensor([1.0, 0, 0, 0], device=self.device).expand(n, 4)
                    )
                    actor.set_pose(Pose.create_from_pq(p, q))
                    actor.set_linear_velocity(torch.zeros(n, 3))
                    actor.set_angular_velocity(torch.zeros(n, 3))
            for actor in [self.target]:
                actor.set_linear_velocity(torch.zeros(n, 3))
                actor.set_angular_velocity(torch.zeros(n, 3))
            neigh_init = torch.cat([xy, torch.full((n, MAX_NEIGHBOURS, 1), h + CUBE_HALF)], dim=-1)
            target_init = torch.tensor([0.0, 0.0, h + CUBE_HALF], device=self.device).expand(n, 3)
            return target_init, neigh_init, types

    def _reset_robot(self, n: int):
        """Put the robot of the n envs being reset at its rest keyframe (optional hand noise)."""
        h = sc.TABLE_HEIGHT
        kf = self.agent.keyframes["rest"]
        root = torch.tensor(np.asarray(kf.pose.p) + [0.0, 0.0, h], dtype=torch.float32, device=self.device)
        root = root.expand(n, 3).clone()
        qpos = torch.as_tensor(kf.qpos, dtype=torch.float32, device=self.device).expand(n, -1).clone()
        if self.dr["hand_pos_noise"] > 0 and self.robot_uids.startswith("floating"):
            qpos[:, :3] += (torch.rand(n, 3, device=self.device) * 2 - 1) * self.dr["hand_pos_noise"]
        quat = torch.tensor(kf.pose.q, dtype=torch.float32, device=self.device).expand(n, 4)
        self.agent.robot.set_pose(Pose.create_from_pq(root, quat))
        self.agent.robot.set_qpos(qpos)
        self.agent.robot.set_qvel(torch.zeros_like(qpos))

    # ----------------------------------------------------------------------------------- stepping
    def _step_action(self, action):
        # (NaN / inf actions: the agent's set_action raises, naming the dimensions)
        action = super()._step_action(action)
        if isinstance(action, torch.Tensor) and self.agent.control_mode == "dexsingrasp":
            a = action.reshape(self.num_envs, -1).to(self.device, torch.float32)
            self._prev_action = ob.pad_to(a.clamp(-1, 1), 22)
        return action

    def _object_poses(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Target pose (B, 7) and every piece's pose (B, 8, T, 7) in one read."""
        if self._pose_reader is None:
            self._pose_reader = PoseReader(self.scene, [self.target] + [a for row in self.pieces for a in row])
        raw = self._pose_reader()
        t = len(self.piece_types)
        return raw[:, 0], raw[:, 1:].reshape(self.num_envs, len(self.pieces), t, 7)

    def neighbour_positions(self, piece_poses: torch.Tensor | None = None) -> torch.Tensor:
        """(B, 8, 3) centre of the active piece of each neighbour slot (parked pieces for unused slots)."""
        if not self.pieces:
            return torch.zeros(self.num_envs, 0, 3, device=self.device)
        if piece_poses is None:
            piece_poses = self._object_poses()[1]
        # (each slot's active piece: the gather index of _layout_changed)
        return torch.gather(piece_poses[..., :3], 2, self._neigh_kind).squeeze(2)

    def layout_arrays(self) -> torch.Tensor:
        """(B, 9, 4) current clutter as [x, y, yaw, type] rows (target first; type -1 for unused slots),
        read from the simulator: the format of the shipped random arrangements."""
        out = torch.zeros(self.num_envs, MAX_NEIGHBOURS + 1, 4, device=self.device)
        tp = self.target.pose
        out[:, 0, :2] = tp.p[:, :2]
        out[:, 0, 2] = quat_to_euler_xyz(tp.q)[:, 2]
        if self.pieces:
            kind = torch.as_tensor(self.piece_types, device=self.device)
            sel = (self._slot_type[..., None] == kind).float()  # (B, 8, T)
            p = torch.stack([torch.stack([a.pose.p for a in row], 1) for row in self.pieces], 1)
            q = torch.stack([torch.stack([a.pose.q for a in row], 1) for row in self.pieces], 1)
            out[:, 1:, :2] = (p[..., :2] * sel[..., None]).sum(2)
            out[:, 1:, 2] = (quat_to_euler_xyz(q)[..., 2] * sel).sum(2)
        out[:, 1:, 3] = self._slot_type.float()
        return out

    def _target_points(self, traw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, P, 3) world positions of the target's surface points at pose ``traw`` (B, 7), and
        their squared norms (B, P) for :func:`~dexsingrasp_ms.geometry.min_distances`.

        On the CPU the last result is kept and reused while the target's pose is bitwise the same
        (a resting target, most steps before contact): rotating the 1024 points is otherwise one
        of the largest pieces of a step. Same inputs, same arithmetic, so the same numbers.
        """
        surface = self._target_surface  # a new tensor whenever a task rebuilds it (new shapes)
        cached = getattr(self, "_target_points_cache", None)
        if cached is not None and cached[0] is surface and torch.equal(cached[1], traw):
            return cached[2]
        points = traw[:, None, :3] + _rotate(traw[:, 3:], surface)
        out = points, (points * points).sum(-1)
        if not self.gpu_sim_enabled:  # (on the GPU the comparison would cost a sync every step)
            self._target_points_cache = (surface, traw.clone(), out)
        return out

    def _neighbour_mask(self) -> torch.Tensor:
        return self._neigh_mask

    def read_bodies(self) -> dict[str, torch.Tensor]:
        """One read of the simulator's body poses, the only place a step reads them: the target's
        pose ``target_raw`` (B, 7), every piece's pose ``piece_poses``, the palm point ``palm_point``
        (B, 3), the palm link's orientation ``palm_quat`` (B, 4, wxyz) and the 21 hand points
        ``hand_points`` (B, 21, 3); and what the success check and the observation both derive from
        them, the target's position ``target_pos`` (B, 3) and ``goal_rel`` (B, 3, goal - target).
        :meth:`evaluate` calls it and hands the observation's part on in ``info["_reads"]``; the
        observation reads it from there (ManiSkill builds observations from ``get_info()``'s
        result), or reads afresh when given an info without it."""
        traw, piece_poses = self._object_poses()
        links = self.agent.hand_link_poses()
        palm, hand_points = self.agent.hand_keypoints(links)
        target_pos = traw[:, :3]
        return dict(
            target_raw=traw, piece_poses=piece_poses, link_poses=links, palm_point=palm, palm_quat=links[:, 0, 3:],
            hand_points=hand_points, target_pos=target_pos, goal_rel=self._goal_b - target_pos,
        )  # fmt: skip

    def _obs_reads(self, info: dict | None) -> dict[str, torch.Tensor]:
        reads = (info or {}).get("_reads")
        return reads if reads is not None else self.read_bodies()

    def evaluate(self) -> dict[str, Any]:
        reads = self.read_bodies()  # (handed on to the observation)
        piece_poses = reads["piece_poses"]
        traw, target_pos = reads["target_raw"], reads["target_pos"]
        palm, hand_points = reads["palm_point"], reads["hand_points"]
        target_points, target_sq = self._target_points(traw)
        d = hand_target_distances(palm, None, hand_points, target_points, target_sq)  # tips: the last 4 points
        mask = self._neighbour_mask()
        if self.pieces:
            neigh = self.neighbour_positions(piece_poses)
        else:
            neigh = torch.zeros(self.num_envs, MAX_NEIGHBOURS, 3, device=self.device)
        min_s = min_neighbour_displacement(neigh, self._neigh_init, mask)
        extra = {}
        if self._reward_mode in ("dense", "normalized_dense"):
            r_sing = singulation_term(self.reward_cfg, target_pos, neigh, self._neigh_init, mask, min_s)
            action_up = self._prev_action[:, 2]
            terms = unified_reward(
                self.reward_cfg, d["palm"], d["tips"], d["hand"], target_pos, self._target_init, self._goal_b,
                action_up, r_sing,
            )  # fmt: skip
            if self.reward_cfg.objective == "unified":
                reward = terms["reward"]
            else:
                reward = singulation_stage_reward(self.reward_cfg, d["palm"], d["hand"], min_s)[0]
            d_goal = terms["d_goal"]
            extra = dict(reward_terms={k: v for k, v in terms.items() if k != "reward"}, _dense_reward=reward)
        else:  # sparse / none: no reward terms are read, so none are computed
            d_goal = torch.linalg.vector_norm(reads["goal_rel"], dim=-1)
        sing_success = singulation_stage_success(self.reward_cfg, d["palm"], min_s)
        at_goal = d_goal <= scalar(sc.SUCCESS_RADIUS, self.device)
        newly = at_goal & ~self._success
        self._first_success = torch.where(newly, self._elapsed_steps.to(torch.long), self._first_success)
        self._success = self._success | at_goal
        sing = torch.linalg.vector_norm(neigh - target_pos[:, None], dim=-1)
        sing = torch.where(mask, sing, scalar(0.0, self.device))
        return dict(
            success=self._success.clone(),
            fail=torch.zeros_like(self._success),
            first_success_step=self._first_success.clone(),
            at_goal=at_goal,
            hand_object_dist=d["hand"],
            singulation_dist=sing,
            singulation_success=sing_success,
            min_neighbour_displacement=min_s,
            **extra,
            **({"physics_draws": dict(self.physics_draws)} if self.physics_draws else {}),
            _reads=reads,
        )

    def compute_dense_reward(self, obs: Any, action: torch.Tensor, info: dict):
        return info["_dense_reward"]

    def compute_normalized_dense_reward(self, obs: Any, action: torch.Tensor, info: dict):
        return info["_dense_reward"] / self.reward_cfg.max_reward

    # -------------------------------------------------------------------------------- observations
    def _get_obs_state_dict(self, info: dict):
        return dict(agent=self._robot_pieces(self._obs_reads(info)), extra=self._get_obs_extra(info))

    def _get_obs_with_sensor_data(self, info: dict, apply_texture_transforms: bool = True) -> dict:
        return dict(
            agent=self._robot_pieces(self._obs_reads(info)),
            extra=self._get_obs_extra(info),
            sensor_param=self.get_sensor_params(),
            sensor_data=self._get_obs_sensor_data(apply_texture_transforms),
        )

    def _get_obs_agent(self):
        """The robot pieces of the observation from a fresh :meth:`read_bodies`."""
        return self._robot_pieces(self.read_bodies())

    def _robot_pieces(self, reads: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """The observation's robot pieces (:data:`~dexsingrasp_ms.envs.observation.ROBOT_PIECES`);
        joint states are read here, body poses come from ``reads`` (:meth:`read_bodies`)."""
        robot, idx = self.agent.robot, self.agent.obs_joint_indices
        qpos, qvel = robot.get_qpos()[:, idx], robot.get_qvel()[:, idx]  # read once, shared with the forces
        pieces = dict(
            joint_pos=ob.scale_joint_pos(qpos, self.agent.obs_qlo, self.agent.obs_qhalf_span),
            joint_vel=qvel * scalar(ctl.VELOCITY_OBS_SCALE, self.device),
            joint_force=self.joint_drive_forces(qpos, qvel) * scalar(10.0, self.device),
            palm_pos=reads["palm_point"] - self._table_offset,
            palm_euler=quat_to_euler_xyz(reads["palm_quat"]),
            prev_action=self._prev_action,
        )
        return pieces if self._clip_at_flatten() else ob.clip_pieces(pieces)

    def joint_drive_forces(self, qpos: torch.Tensor | None = None, qvel: torch.Tensor | None = None) -> torch.Tensor:
        """(B, 22) PD drive force of each joint in observation order, clamped to its force limit.

        ``qpos``, ``qvel``: the (B, 22) joint state in observation order if already read this step.
        """
        robot = self.agent.robot
        idx = self.agent.obs_joint_indices
        if getattr(self, "_drive_gains", None) is None:  # (B, 22) each: per sub-scene (domain randomisation)
            joints = [robot.active_joints[i] for i in idx.tolist()]
            k = torch.stack([j.stiffness.float() for j in joints], dim=-1).to(self.device)
            dmp = torch.stack([j.damping.float() for j in joints], dim=-1).to(self.device)
            lim = torch.stack([j.force_limit.float() for j in joints], dim=-1).to(self.device)
            self._drive_gains = (k, dmp, lim, -lim)
        k, dmp, lim, neg_lim = self._drive_gains
        qpos = robot.get_qpos()[:, idx] if qpos is None else qpos
        qvel = robot.get_qvel()[:, idx] if qvel is None else qvel
        f = k * (self.agent.drive_targets() - qpos) - dmp * qvel
        return torch.clamp(f, neg_lim, lim)

    def _time_encoding(self) -> torch.Tensor:
        """``ob.time_encoding(self._elapsed_steps)``: on the CPU the rows of the step counts in
        :func:`~dexsingrasp_ms.envs.observation.time_encoding_table` (one gather for every env, the
        same numbers), computed for a count past the table's end; on the GPU computed (a lookup's
        range check would cost a sync every step)."""
        steps = self._elapsed_steps
        if self.gpu_sim_enabled:
            return ob.time_encoding(steps)
        try:
            return ob.time_encoding_table(4 * MAX_EPISODE_STEPS + 1, self.device)[steps]
        except IndexError:  # steps run past the time limit (no TimeLimit, or a larger one)
            return ob.time_encoding(steps)

    def _clip_at_flatten(self) -> bool:
        """State mode clips the flat vector once (one ``clamp``, the same numbers) instead of each piece."""
        return self._obs_mode == "state"

    def _flatten_raw_obs(self, obs: Any):
        """State mode: the flat vector as ManiSkill's ``flatten_state_dict`` builds it (every piece is
        a (B, n) float tensor, agent pieces then extra pieces), in one ``cat`` instead of its recursion,
        clipped to +-``OBS_CLIP`` (the pieces were left unclipped, :meth:`_clip_at_flatten`)."""
        if self._obs_mode == "state" and isinstance(obs, dict) and obs.keys() == {"agent", "extra"}:
            flat = torch.cat([*obs["agent"].values(), *obs["extra"].values()], dim=-1)
            return flat.clamp(-ob.OBS_CLIP, ob.OBS_CLIP)
        return super()._flatten_raw_obs(obs)

    def _get_obs_extra(self, info: dict):
        extra = dict(time=self._time_encoding())
        if self.obs_mode_struct.use_state:
            extra = self._privileged_pieces(info, extra["time"])
        return extra if self._clip_at_flatten() else ob.clip_pieces(extra)

    def _privileged_pieces(self, info: dict, time: torch.Tensor) -> dict[str, torch.Tensor]:
        """The teacher's object, hand-object, time and singulation pieces (simulator state)."""
        reads = self._obs_reads(info)
        traw = reads["target_raw"]
        linvel, angvel = self._target_velocities()
        return dict(
            object_pos=reads["target_pos"] - self._table_offset,
            object_quat=traw[:, 3:],
            object_linvel=linvel,
            object_angvel=angvel * scalar(ctl.VELOCITY_OBS_SCALE, self.device),
            goal_rel=reads["goal_rel"],
            hand_object_dist=info["hand_object_dist"],
            time=time,
            singulation_dist=info["singulation_dist"],
        )

    def _target_velocities(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The target's linear and angular velocity (B, 3) each. A one-body CPU target is read
        straight from its PhysX body (the same float32s as ManiSkill's properties, which build each
        through a NumPy array of per-body arrays: 3x the time)."""
        bodies = self.target._bodies
        if self.gpu_sim_enabled or len(bodies) != 1 or self.device.type != "cpu":
            return self.target.linear_velocity, self.target.angular_velocity
        body = bodies[0]
        return torch.from_numpy(body.linear_velocity[None]), torch.from_numpy(body.angular_velocity[None])

    def _cloud_exclude_ids(self) -> torch.Tensor:
        """Segmentation ids dropped from the cloud: table and shelf, and the robot for the student."""
        if not self.student_obs:
            return self._exclude_seg_ids
        cached = getattr(self, "_student_exclude", None)
        if cached is None or cached[0] is not self._exclude_seg_ids:  # rebuilt at every reconfiguration
            robot = torch.cat([link.per_scene_id.reshape(-1) for link in self.agent.robot.links]).to(self.device)
            ids = torch.unique(torch.cat([self._exclude_seg_ids, robot.to(self._exclude_seg_ids.dtype)]))
            self._student_exclude = cached = (self._exclude_seg_ids, ids)
        return cached[1]

    def get_obs(self, info: dict | None = None, unflattened: bool = False):
        """ManiSkill's observation, with the point cloud processed (crop, table off, ``num_points``).

        With ``student_obs`` the cloud also leaves out the robot and ``obs["student_state"]`` (B, 147)
        holds the student's non-visual pieces (:data:`~dexsingrasp_ms.envs.observation.STUDENT_STATE_PIECES`);
        with ``student_encoder`` ``obs["student"]`` (B, 275) appends the frozen encoder's 128-D
        feature of the cloud. ``privileged_state`` adds the teacher's 168-D vector as ``obs["state"]``
        (for collecting teacher data).
        """
        if info is None:
            info = self.get_info()
        if self._obs_mode == "pointcloud" and self.pointcloud_source == "mesh":
            reads = self._obs_reads(info)
            cloud = self.mesh_pointcloud(reads)
            agent = self._robot_pieces(reads)
            obs = dict(agent=agent, extra=self._get_obs_extra(info), pointcloud=cloud)
        else:
            obs = super().get_obs(info, unflattened=unflattened)
        if self._obs_mode == "pointcloud" and isinstance(obs, dict) and "pointcloud" in obs:
            obs["pointcloud"] = process_pointcloud(
                obs["pointcloud"],
                self.num_points,
                CropBox(),
                sc.TABLE_HEIGHT,
                self._cloud_exclude_ids(),
                sampler=self.pointcloud_sampler,
            )
            if self.student_obs or self.privileged_state:
                agent = obs["agent"]
                robot = {name: agent[name] for name, _ in ob.ROBOT_PIECES}
                time = obs["extra"]["time"]
            if self.privileged_state:
                teacher = dict(robot)
                teacher.update(ob.clip_pieces(self._privileged_pieces(info, time)))
                obs["state"] = ob.flatten_pieces(teacher)
            if self.student_obs:
                xyzw = obs["pointcloud"]["xyzw"]
                xyz, valid = xyzw[..., :3], xyzw[..., 3] > 0.5
                hand = self._obs_reads(info)["hand_points"]
                obs["student_state"] = ob.student_state(robot, time, hand, xyz, valid, sc.TABLE_HEIGHT)
                if self._student_encoder is not None:
                    obs["student"] = torch.cat([obs["student_state"], self.student_feature(xyz)], dim=-1)
        return obs

    def cloud_bodies(self) -> list:
        """The bodies the mesh point-cloud source draws: the target, every piece and the robot's links with
        collision shapes (the table and the shelf under it are never in the cloud)."""
        pieces = [a for row in self.pieces for a in (row if isinstance(row, (list, tuple)) else [row])]
        links = [link for link in self.agent.robot.links if link._bodies[0].get_collision_shapes()]
        return [self.target, *pieces, *links]

    def _cloud_colors(self, bodies: list) -> torch.Tensor:
        """(K, 3) uint8 colour of each cloud body: its render colour where this env made it, grey for the robot."""
        colours = getattr(self, "_body_colours", {})
        rgb = [colours.get(b.name, (0.35, 0.35, 0.35))[:3] for b in bodies]
        return (torch.tensor(rgb, dtype=torch.float32) * 255).round().to(torch.uint8)

    def mesh_pointcloud(self, reads: dict[str, torch.Tensor] | None = None) -> dict[str, torch.Tensor]:
        """The cameras' fused cloud from the bodies' collision shapes (:mod:`~dexsingrasp_ms.envs.mesh_cloud`):
        the surface samples the cameras see, with the rendered cloud's keys. ``reads``: this step's
        :meth:`read_bodies`, whose poses the cloud takes instead of reading them again (the same floats)."""
        from dexsingrasp_ms.envs import mesh_cloud as mc

        cached = self._mesh_cloud
        if cached is None or cached[0] is not self.target:  # rebuilt with the scene
            bodies = self.cloud_bodies()
            links = {id(link) for link in self.agent.robot.links}
            spacing = [mc.LINK_SPACING if id(b) in links else mc.SAMPLE_SPACING for b in bodies]
            samples = [[mc.shape_samples(b._bodies[e], sp) for b, sp in zip(bodies, spacing, strict=True)]
                       for e in range(self.num_envs)]  # fmt: skip
            seg = torch.stack([b.per_scene_id.reshape(-1).expand(self.num_envs) for b in bodies], 1)
            cams = []
            for cfg in self.camera_configs():
                raw = cfg.pose.raw_pose.reshape(-1, 7)[0].tolist()
                cams.append(mc.PinholeCamera(tuple(raw[:3]), tuple(raw[3:]), cfg.width, cfg.height, cfg.fov,
                                             cfg.near, cfg.far))  # fmt: skip
            cloud = mc.MeshCloud(samples, seg, self._cloud_colors(bodies)[None], cams, self.device)
            cached = self._mesh_cloud = (self.target, cloud, PoseReader(self.scene, bodies), self._read_order(bodies))
        _, cloud, reader, order = cached
        if reads is not None and order is not None:
            b = self.num_envs
            pieces = reads["piece_poses"].reshape(b, -1, 7)
            read = torch.cat([reads["target_raw"][:, None], pieces, reads["link_poses"]], 1)
            poses = read[:, order]
        else:
            poses = reader()
        out = cloud.render(poses, active=poses[..., 2] > sc.TABLE_HEIGHT + PARK_SHELF_TOP / 2)
        short = 2 * self.num_points - out["xyzw"].shape[1]
        if short > 0:  # a sparse view (one env: only the seen samples): pad with empty points, as a render has
            out = {k: torch.cat([v, v.new_zeros(v.shape[0], short, v.shape[2])], 1) for k, v in out.items()}
        return out

    def _read_order(self, bodies: list) -> torch.Tensor | None:
        """Where each of ``bodies`` sits among the bodies :meth:`read_bodies` reads (the target, the pieces, the
        hand links, in that order), or None where one of them is not read there (e.g. the xArm's links)."""
        if self._pose_reader is None or self.agent._pose_reader is None:
            self.read_bodies()
        read = [*self._pose_reader.objects, *self.agent._pose_reader.objects]
        where = {id(b): i for i, b in enumerate(read)}
        if any(id(b) not in where for b in bodies):
            return None
        return torch.tensor([where[id(b)] for b in bodies], device=self.device)

    def student_feature(self, xyz: torch.Tensor) -> torch.Tensor:
        """(B, 128) feature of clouds (B, N, 3) from the frozen ``student_encoder``."""
        from dexsingrasp_ms.cloud_encoder import encode_clouds

        enc = self._student_encoder
        if next(enc.parameters()).device != xyz.device:
            enc.to(xyz.device)
        return encode_clouds(enc, xyz)

    # ---------------------------------------------------------------------------------- state
    def get_state_dict(self):
        state = super().get_state_dict()
        # Task state that is not in the simulator, as float32 so that it flattens with the rest.
        state["task"] = dict(
            prev_action=self._prev_action.clone(),
            slot_type=self._slot_type.float(),
            neighbour_init=self._neigh_init.reshape(self.num_envs, -1).clone(),
            target_init=self._target_init.clone(),
            success=self._success.float(),
            first_success_step=self._first_success.float(),
            elapsed_steps=self._elapsed_steps.float()[:, None],
        )
        return state

    def set_state_dict(self, state: dict, env_idx: torch.Tensor = None):
        task = state.get("task")
        if task is not None:
            sel = slice(None) if env_idx is None else env_idx
            self._prev_action[sel] = _to(task["prev_action"], self.device, torch.float32)
            self._slot_type[sel] = _to(task["slot_type"], self.device, torch.long)
            self._layout_changed()
            self._neigh_init[sel] = _to(task["neighbour_init"], self.device, torch.float32).reshape(
                -1, MAX_NEIGHBOURS, 3
            )
            self._target_init[sel] = _to(task["target_init"], self.device, torch.float32)
            self._success[sel] = _to(task["success"], self.device, torch.bool)
            self._first_success[sel] = _to(task["first_success_step"], self.device, torch.long)
            if "elapsed_steps" in task:
                self._elapsed_steps[sel] = _to(task["elapsed_steps"], self.device, torch.long).reshape(-1)
        super().set_state_dict({k: v for k, v in state.items() if k != "task"}, env_idx)
        if "controller" in state:
            # ManiSkill's BaseEnv does not restore controller targets; do it (for env_idx rows only)
            self._set_controller_state(state["controller"], env_idx)

    def set_state(self, state, env_idx: torch.Tensor = None):
        """Set the state from a flat vector of ``get_state()``, task and controller state included.

        (ManiSkill's own ``set_state`` parses only actors and articulations.)
        """
        state = torch.as_tensor(state, device=self.device)
        if state.ndim == 1:
            state = state[None]
        template = self.get_state_dict()
        start = 0

        def unflatten(node):
            nonlocal start
            if isinstance(node, dict):
                return {k: unflatten(v) for k, v in node.items()}
            width = node.shape[-1] if node.ndim > 1 else 1
            out = state[:, start : start + width]
            start += width
            return out

        rebuilt = unflatten(template)
        if start != state.shape[-1]:
            raise ValueError(f"state vector has {state.shape[-1]} entries, this env's state has {start}")
        self.set_state_dict(rebuilt, env_idx)

    def _set_controller_state(self, state: dict, env_idx: torch.Tensor | None):
        ctrl = self.agent.controller
        subs = ctrl.controllers if hasattr(ctrl, "controllers") else {"": ctrl}
        for uid, sub in subs.items():
            given = state.get(uid) if uid else state
            if not given:
                continue
            current = sub.get_state()
            merged = {}
            for k, v in current.items():
                v = v.clone()
                new = _to(given[k], self.device, v.dtype)
                if env_idx is None:
                    v[:] = new.reshape(v.shape)
                else:
                    v[env_idx] = new.reshape(-1, *v.shape[1:])
                merged[k] = v
            sub.set_state(merged)


def _to(x, device, dtype):
    x = torch.as_tensor(x, device=device)
    return x.round().to(dtype) if dtype in (torch.long, torch.bool) else x.to(dtype)


def _rotate(q: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Rotate model points, shared (P, 3) or per env (B, P, 3), by per-env quaternions (B, 4) -> (B, P, 3)."""
    if points.ndim == 2:
        points = points[None].expand(q.shape[0], -1, -1)
    return quat_apply(q[:, None], points)


def _register_all():
    for suffix, (kind, n) in TASKS.items():
        register_env(TASK_SPECS[suffix].env_id, max_episode_steps=MAX_EPISODE_STEPS, layout=kind, num_neighbours=n)(
            type(
                f"DexSinGrasp{suffix}Env",
                (DexSinGraspEnv,),
                {"__doc__": f"DexSinGrasp-{suffix}. " + (DexSinGraspEnv.__doc__ or "")},
            )
        )


_register_all()
