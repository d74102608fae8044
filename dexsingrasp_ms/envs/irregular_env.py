"""``DexSinGrasp-Irregular``: singulate and grasp the central piece of a block cut into seven.

The clutter is a 24 x 24 x 8 cm block cut by three random curves into seven tightly packed pieces
(:mod:`dexsingrasp_ms.clutter.irregular`): the central piece is the target (purple), the six
others enclose it. The block is centred at the table centre, every piece lies flat on the table
at its place in the block, ``kerf`` (3 mm by default) from its neighbours. Each piece is a
dynamic body with the CoACD hulls of its mesh as collision shapes (target density
and the others ``IRREGULAR_DENSITY``, friction ``FRICTION``); its visual mesh is the
piece itself.

Everything else is :class:`~dexsingrasp_ms.envs.dexsingrasp_env.DexSinGraspEnv`'s: robot,
cameras, the 168-D state observation (``singulation_dist`` holds the 6 neighbours' centre
distances, zero-padded to 8), the point cloud, the unified reward (hand-target distances to 1024
surface points of the target piece, the singulation term over the 6 neighbours), success and the
300-step limit.

**Instances.** ``split`` ("train": 200 instances, "test": 50 held-out ones; ``num_instances``
changes the count) and ``instance`` (an index into the split, or None to draw one). An instance's
shapes are built into the scene, so drawing one means reconfiguring: with one env and
``instance=None`` the env reconfigures on every reset (``reconfiguration_freq=1``, ManiSkill's
convention for single envs); with several envs each sub-scene draws its own instance at every
reconfiguration (``reset(options=dict(reconfigure=True))`` or ``reconfiguration_freq``), from the
episode RNG, so seeded resets are deterministic. Missing instances are generated on first use
and cached (``cache_dir``, else ``$DEXSINGRASP_CACHE/irregular``, else
``~/.cache/dexsingrasp_ms/irregular``); ``scripts/generate_irregular.py`` pre-generates a split.
``generator_params`` (a dict of :class:`~dexsingrasp_ms.clutter.irregular.IrregularParams` fields)
selects other generator settings (a different cache entry).

**Neighbour bookkeeping.** ``self.neighbours``: the 6 neighbour actors (each merged across
sub-scenes); ``self.pieces`` is ``[[a] for a in self.neighbours]`` (slots x one "type") for code
written against the other tasks; ``_slot_type`` is 0 for the 6 slots and -1 for the 2 padding
slots. ``domain_randomization``: ``object_pos_noise`` shifts and ``object_yaw_noise`` turns the
whole block rigidly about the table centre (pieces never overlap); ``hand_pos_noise`` as in the
other tasks.
"""

from __future__ import annotations

import numpy as np
import sapien
import torch
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs import Actor
from mani_skill.utils.structs.pose import Pose

from dexsingrasp_ms import scene_config as sc
from dexsingrasp_ms.clutter import irregular as irr
from dexsingrasp_ms.clutter.specs import MAX_NEIGHBOURS
from dexsingrasp_ms.envs.dexsingrasp_env import DexSinGraspEnv
from dexsingrasp_ms.geometry import farthest_point_sample, quat_to_euler_xyz, yaw_to_quat
from dexsingrasp_ms.pose_reader import PoseReader
from dexsingrasp_ms.tasks import MAX_EPISODE_STEPS, TASK_SPECS

ENV_ID = TASK_SPECS["Irregular"].env_id
NUM_NEIGHBOURS = irr.NUM_NEIGHBOURS
TARGET_COLOUR = [0.55, 0.2, 0.75, 1]
NEIGHBOUR_COLOURS = (
    [0.2, 0.55, 0.85, 1],
    [0.25, 0.7, 0.45, 1],
    [0.9, 0.6, 0.2, 1],
    [0.85, 0.35, 0.3, 1],
    [0.35, 0.75, 0.75, 1],
    [0.8, 0.75, 0.25, 1],
)
SURFACE_POINTS = 1024

_SURFACE_CACHE: dict[str, np.ndarray] = {}


def target_surface_points(inst: irr.IrregularClutter, n: int = SURFACE_POINTS, seed: int = 0) -> np.ndarray:
    """``n`` points (n, 3) on the target piece's surface in its local frame: an area-weighted
    sample of 8n points (fixed seed), reduced by farthest-point sampling. Deterministic."""
    key = f"{inst.key}:{n}:{seed}"
    if key not in _SURFACE_CACHE:
        import trimesh

        pts, _ = trimesh.sample.sample_surface(inst.target.mesh, 8 * n, seed=seed)
        idx = farthest_point_sample(torch.as_tensor(pts, dtype=torch.float64)[None], n)[0].numpy()
        _SURFACE_CACHE[key] = np.asarray(pts[idx], dtype=np.float32)
    return _SURFACE_CACHE[key]


@register_env(ENV_ID, max_episode_steps=MAX_EPISODE_STEPS)
class DexSinGraspIrregularEnv(DexSinGraspEnv):
    """DexSinGrasp-Irregular (see the module doc)."""

    LAYOUTS = ("irregular",)

    def __init__(
        self,
        *args,
        split: str = "train",
        instance: int | None = None,
        num_instances: int | None = None,
        generator_params: dict | irr.IrregularParams | None = None,
        cache_dir: str | None = None,
        reconfiguration_freq: int | None = None,
        **kwargs,
    ):
        for bad in ("layout", "num_neighbours"):
            if bad in kwargs:
                raise ValueError(f"{ENV_ID} has a fixed clutter; it takes no {bad!r} argument")
        if split not in ("train", "test"):
            raise ValueError(f"split must be 'train' or 'test', got {split!r}")
        default_n = irr.DEFAULT_NUM_TRAIN if split == "train" else irr.DEFAULT_NUM_TEST
        self.num_instances = int(num_instances) if num_instances is not None else default_n
        if self.num_instances < 1:
            raise ValueError(f"num_instances must be positive, got {num_instances}")
        if instance is not None and not 0 <= int(instance) < self.num_instances:
            raise ValueError(f"instance must be in [0, {self.num_instances}) for split {split!r}, got {instance}")
        self.instance = None if instance is None else int(instance)
        if isinstance(generator_params, irr.IrregularParams):
            self.generator_params = generator_params
        else:
            self.generator_params = irr.IrregularParams.from_dict(generator_params)
        self.cache_dir = cache_dir
        self.instance_seeds = irr.split_seeds(split, self.num_instances, self.num_instances)
        num_envs = kwargs.get("num_envs", 1)
        if reconfiguration_freq is None:
            reconfiguration_freq = 1 if (num_envs == 1 and self.instance is None) else 0
        self.instances: list[irr.IrregularClutter] = []
        self.instance_index = np.zeros(num_envs, dtype=np.int64)
        super().__init__(
            *args,
            layout="irregular",
            num_neighbours=NUM_NEIGHBOURS,
            split=split,
            reconfiguration_freq=reconfiguration_freq,
            **kwargs,
        )

    # ----------------------------------------------------------------------------------- loading
    def _piece_builder(self, inst: irr.IrregularClutter, k: int, scene_idx: int, colour):
        pc = inst.pieces[k]
        p = inst.params
        density = sc.IRREGULAR_DENSITY
        mat = sapien.pysapien.physx.PhysxMaterial(
            static_friction=sc.FRICTION, dynamic_friction=sc.FRICTION, restitution=0.0
        )
        builder = self.scene.create_actor_builder()
        builder.add_multiple_convex_collisions_from_file(pc.hulls_path, material=mat, density=density)
        builder.add_visual_from_file(pc.visual_path, material=self.render_material(colour))
        builder.initial_pose = sapien.Pose(
            p=[float(pc.centroid[0]), float(pc.centroid[1]), sc.TABLE_HEIGHT + p.height / 2]
        )
        builder.set_scene_idxs([scene_idx])
        return builder

    def _load_clutter(self) -> list:
        """The 7 pieces of each sub-scene's instance (drawn from the split, or ``instance``), merged
        across sub-scenes per piece index; no static actors besides the table."""
        h = sc.TABLE_HEIGHT
        b = self.num_envs
        if self.instance is not None:
            self.instance_index = np.full(b, self.instance, dtype=np.int64)
        else:
            self.instance_index = np.asarray(self._batched_episode_rng.randint(0, self.num_instances), dtype=np.int64)
        self.instances = [
            irr.load_instance(self.instance_seeds[int(i)], self.generator_params, self.cache_dir)
            for i in self.instance_index
        ]
        per_piece: list[list[Actor]] = [[] for _ in range(irr.NUM_PIECES)]
        for i, inst in enumerate(self.instances):
            for k in range(irr.NUM_PIECES):
                colour = TARGET_COLOUR if k == 0 else NEIGHBOUR_COLOURS[(k - 1) % len(NEIGHBOUR_COLOURS)]
                name = "target" if k == 0 else f"neighbour_{k - 1}"
                actor = self._piece_builder(inst, k, i, colour).build(name=f"{name}-env{i}")
                self.remove_from_state_dict_registry(actor)
                per_piece[k].append(actor)
        merged = [
            Actor.merge(actors, name="target" if k == 0 else f"neighbour_{k - 1}") for k, actors in enumerate(per_piece)
        ]
        for actor in merged:
            self.add_to_state_dict_registry(actor)
        self.target = merged[0]
        self.neighbours = merged[1:]
        self.pieces = [[a] for a in self.neighbours]
        self.piece_types = [0]

        dev = self.device
        # per-env initial piece centres (B, 7, 3) in the block's frame at the table centre
        centres = np.stack([[pc.centroid for pc in inst.pieces] for inst in self.instances])  # (B, 7, 2)
        z = np.full(centres.shape[:2] + (1,), h + self.generator_params.height / 2)
        self._piece_home = torch.as_tensor(np.concatenate([centres, z], -1), dtype=torch.float32, device=dev)
        surf = np.stack([target_surface_points(inst) for inst in self.instances])
        self._target_surface = torch.as_tensor(surf, dtype=torch.float32, device=dev)  # (B, 1024, 3)
        return []

    # ------------------------------------------------------------------------------ episodes
    def _place_clutter(self, env_idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The instance at its home pose (optionally yawed / shifted as a whole by the pose noise);
        the 6 neighbours fill slots 0..5 (type 0), slots 6 and 7 are unused."""
        with torch.device(self.device):
            n = len(env_idx)
            home = self._piece_home[env_idx]  # (n, 7, 3)
            yaw = torch.zeros(n)
            shift = torch.zeros(n, 2)
            if self.dr["object_yaw_noise"] > 0:
                yaw = (torch.rand(n) * 2 - 1) * self.dr["object_yaw_noise"]
            if self.dr["object_pos_noise"] > 0:
                shift = (torch.rand(n, 2) * 2 - 1) * self.dr["object_pos_noise"]
            c, s = torch.cos(yaw)[:, None], torch.sin(yaw)[:, None]
            x, y = home[..., 0], home[..., 1]
            pos = torch.stack([c * x - s * y + shift[:, :1], s * x + c * y + shift[:, 1:], home[..., 2]], -1)
            q = yaw_to_quat(yaw)
            for k, actor in enumerate([self.target] + self.neighbours):
                actor.set_pose(Pose.create_from_pq(pos[:, k], q))
                actor.set_linear_velocity(torch.zeros(n, 3))
                actor.set_angular_velocity(torch.zeros(n, 3))
            neigh_init = torch.zeros(n, MAX_NEIGHBOURS, 3)
            neigh_init[:, :NUM_NEIGHBOURS] = pos[:, 1:]
            slot_type = torch.full((n, MAX_NEIGHBOURS), -1, dtype=torch.long)
            slot_type[:, :NUM_NEIGHBOURS] = 0
            return pos[:, 0], neigh_init, slot_type

    # ----------------------------------------------------------------------------------- state
    def _object_poses(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Target pose (B, 7) and the 6 neighbours' poses (B, 6, 7) in one read."""
        if self._pose_reader is None:
            self._pose_reader = PoseReader(self.scene, [self.target] + self.neighbours)
        raw = self._pose_reader()
        return raw[:, 0], raw[:, 1:]

    def neighbour_positions(self, piece_poses: torch.Tensor | None = None) -> torch.Tensor:
        """(B, 8, 3) centres of the 6 neighbours, zeros in the 2 padding slots."""
        if piece_poses is None:
            piece_poses = self._object_poses()[1]
        out = torch.zeros(self.num_envs, MAX_NEIGHBOURS, 3, device=self.device)
        out[:, :NUM_NEIGHBOURS] = piece_poses[..., :3]
        return out

    def layout_arrays(self) -> torch.Tensor:
        """(B, 9, 4) current clutter as [x, y, yaw, type] rows, target first; type 0 for the
        irregular pieces (their shapes are ``self.instances[i].pieces``), -1 for the padding slots."""
        traw, nraw = self._object_poses()
        out = torch.zeros(self.num_envs, MAX_NEIGHBOURS + 1, 4, device=self.device)
        poses = torch.cat([traw[:, None], nraw], 1)  # (B, 7, 7)
        out[:, : irr.NUM_PIECES, :2] = poses[..., :2]
        out[:, : irr.NUM_PIECES, 2] = quat_to_euler_xyz(poses[..., 3:])[..., 2]
        out[:, 1:, 3] = self._slot_type.float()
        return out

    def footprints(self, env: int = 0) -> list[np.ndarray]:
        """World-frame footprints (V, 2) of the 7 pieces of sub-scene ``env`` at their current
        poses (target first), from the generator's polygons."""
        traw, nraw = self._object_poses()
        poses = torch.cat([traw[:, None], nraw], 1)[env].cpu().numpy()
        out = []
        for pc, pose in zip(self.instances[env].pieces, poses, strict=True):
            yaw = float(quat_to_euler_xyz(torch.as_tensor(pose[3:])[None])[0, 2])
            c, s = np.cos(yaw), np.sin(yaw)
            local = pc.polygon - pc.centroid
            out.append(local @ np.array([[c, s], [-s, c]]) + pose[:2])
        return out
