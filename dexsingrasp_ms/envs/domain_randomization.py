"""Physics domain randomisation: hand and table friction, hand joint stiffness and damping.

The paper's sim-to-real teacher randomises the hand friction (0.7-1.8), the table friction
(0.4-1.3) and the hand joints' damping and stiffness (ranges not published; ours: x0.75-1.25 of
the nominal gains of the 16 finger joints; the palm's root / arm joints keep theirs). Friction
applies to every collision shape of the hand (and, on the xArm, of the arm) and of the table.

:data:`PAPER_PHYSICS_DR` holds those ranges; pass it (or any subset, or your own ``(low, high)``
pairs) as the env's ``domain_randomization``, beside the pose noises::

    gym.make("DexSinGrasp-D8", domain_randomization=dict(PAPER_PHYSICS_DR, object_pos_noise=0.005))

**When values are drawn.** Friction lives on the collision shapes and gains on the joints of each
sub-scene, so they are drawn per sub-scene when the scene is built (ManiSkill's reconfiguration),
from the episode RNG (``_batched_episode_rng``): on ``physx_cpu`` every seeded reset rebuilds the
scene (the env's *Reproducibility* note), so each seeded episode gets its own draw and the same seed
the same draw; on the GPU the values change at each reconfiguration (``reconfiguration_freq``).
Unseeded CPU resets keep the previous draw. Switching the agent's control mode afterwards restores
the nominal gains (ManiSkill's controllers set their drives when created).

Everything here runs once per build and loops over sub-scenes (as ManiSkill's own per-joint drive
setters do); nothing runs per step.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

#: The paper's ranges (friction) and ours (gain scales, which the paper does not publish).
PAPER_PHYSICS_DR: dict[str, tuple[float, float]] = {
    "hand_friction": (0.7, 1.8),
    "table_friction": (0.4, 1.3),
    "joint_stiffness_scale": (0.75, 1.25),
    "joint_damping_scale": (0.75, 1.25),
}
PHYSICS_KEYS = tuple(PAPER_PHYSICS_DR)
#: the pose noises (uniform half-widths, m / rad; 0: off)
NOISE_KEYS = ("object_pos_noise", "object_yaw_noise", "hand_pos_noise")


def check_noises(dr: Mapping) -> dict[str, float]:
    """The pose-noise entries of ``dr`` as floats; a value that is not a finite number >= 0 raises ValueError
    naming the key."""
    out = {}
    for key in NOISE_KEYS:
        value = dr.get(key, 0.0)
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"domain_randomization[{key!r}] must be a number >= 0, got {value!r}") from None
        if not (np.isfinite(v) and v >= 0):
            raise ValueError(f"domain_randomization[{key!r}] must be a number >= 0, got {value!r}")
        out[key] = v
    return out


def check_ranges(dr: Mapping) -> dict[str, tuple[float, float] | None]:
    """The physics entries of ``dr`` as ``(low, high)`` floats (None: off); bad values raise
    ValueError naming the key."""
    out: dict[str, tuple[float, float] | None] = {}
    for key in PHYSICS_KEYS:
        value = dr.get(key)
        if value is None:
            out[key] = None
            continue
        try:
            lo, hi = (float(v) for v in value)
        except (TypeError, ValueError):
            raise ValueError(f"domain_randomization[{key!r}] must be a (low, high) pair, got {value!r}") from None
        if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo <= hi):
            raise ValueError(f"domain_randomization[{key!r}] must satisfy 0 < low <= high, got {value!r}")
        out[key] = (lo, hi)
    return out


def sample_physics(rng, ranges: Mapping[str, tuple[float, float] | None], num_envs: int) -> dict[str, np.ndarray]:
    """(num_envs,) float64 draws, uniform in each enabled range, from a ManiSkill ``BatchedRNG``
    (one value per sub-scene, from that sub-scene's generator), in :data:`PHYSICS_KEYS` order;
    disabled keys are left out (and draw nothing)."""
    out = {}
    for key in PHYSICS_KEYS:
        r = ranges.get(key)
        if r is None:
            continue
        values = np.asarray(rng.uniform(r[0], r[1]), dtype=np.float64).reshape(-1)
        if values.shape != (num_envs,):
            raise ValueError(f"the episode RNG gave {values.shape[0]} draws for {num_envs} sub-scenes")
        out[key] = values
    return out


def _material(friction: float):
    import sapien

    return sapien.pysapien.physx.PhysxMaterial(
        static_friction=float(friction), dynamic_friction=float(friction), restitution=0.0
    )


def set_friction(entities_per_scene, friction: np.ndarray) -> None:
    """Give every collision shape of sub-scene ``i``'s entities friction ``friction[i]``.

    ``entities_per_scene``: a ManiSkill Actor / Link (its ``_objs``: one entity or link component
    per sub-scene), or a list of them."""
    objs_list = entities_per_scene if isinstance(entities_per_scene, (list, tuple)) else [entities_per_scene]
    mats = [_material(f) for f in friction]
    for wrapped in objs_list:
        for i, obj in enumerate(wrapped._objs):
            comp = obj if hasattr(obj, "collision_shapes") else obj.find_component_by_type(_rigid_component_type())
            for shape in comp.collision_shapes:
                shape.set_physical_material(mats[i])


def _rigid_component_type():
    import sapien

    return sapien.physx.PhysxRigidBaseComponent


def scale_drives(joints, stiffness_scale: np.ndarray | None, damping_scale: np.ndarray | None) -> None:
    """Multiply the drive stiffness / damping of each joint of sub-scene ``i`` by ``scale[i]``
    (None: unchanged), keeping each drive's force limit and mode."""
    for joint in joints:
        for i, obj in enumerate(joint._objs):
            k, d = float(obj.stiffness), float(obj.damping)
            if stiffness_scale is not None:
                k *= float(stiffness_scale[i])
            if damping_scale is not None:
                d *= float(damping_scale[i])
            obj.set_drive_properties(k, d, float(obj.force_limit), obj.drive_mode)
