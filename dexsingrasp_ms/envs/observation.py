"""The 168-D DexSinGrasp teacher observation, built from named pieces by batched torch code.

Order (``OBS_SLICES`` gives each piece's slice of the flat ``obs_mode="state"`` vector):

======================  ====  ========================================================================
piece                   dims  content
======================  ====  ========================================================================
``joint_pos``           22    palm (6) then finger (16, motor ids 0..15) positions scaled to [-1, 1]
``joint_vel``           22    0.2 * joint velocities
``joint_force``         22    10 * joint drive forces (PD force at the current targets, clamped)
``palm_pos``            3     palm reference point, z minus the table height
``palm_euler``          3     roll, pitch, yaw of the palm link
``prev_action``         22    previous action (zero-padded to 22 for lower-dexterity hands)
``object_pos``          3     target position, z minus the table height
``object_quat``         4     target orientation (wxyz)
``object_linvel``       3     target linear velocity
``object_angvel``       3     0.2 * target angular velocity
``goal_rel``            3     goal minus target position
``hand_object_dist``    21    min distance of each of the 21 hand points to the target surface points
``time``                29    step count, then 28 sinusoids (sin on even, cos on odd indices)
``singulation_dist``    8     target-neighbour centre distances, zero-padded to 8
======================  ====  ========================================================================

The robot part is the first 72 dims, the object part 16. Every piece is clipped to +-5.
"""

from __future__ import annotations

import math

import torch

OBS_CLIP = 5.0

OBS_PIECES: list[tuple[str, int]] = [
    ("joint_pos", 22),
    ("joint_vel", 22),
    ("joint_force", 22),
    ("palm_pos", 3),
    ("palm_euler", 3),
    ("prev_action", 22),
    ("object_pos", 3),
    ("object_quat", 4),
    ("object_linvel", 3),
    ("object_angvel", 3),
    ("goal_rel", 3),
    ("hand_object_dist", 21),
    ("time", 29),
    ("singulation_dist", 8),
]


def _slices(pieces):
    out, start = {}, 0
    for name, n in pieces:
        out[name] = slice(start, start + n)
        start += n
    return out, start


#: name -> slice of the flat 168-D state vector.
OBS_SLICES, OBS_DIM = _slices(OBS_PIECES)
assert OBS_DIM == 168
#: Coarser groups of the paper: robot 72, action 22, object 16, hand-object 21, time 29, singulation 8.
OBS_GROUPS = {
    "robot": slice(0, 72),
    "prev_action": OBS_SLICES["prev_action"],
    "object": slice(94, 110),
    "hand_object_dist": OBS_SLICES["hand_object_dist"],
    "time": OBS_SLICES["time"],
    "singulation_dist": OBS_SLICES["singulation_dist"],
}

TIME_FREQS = torch.exp(-math.log(10000.0) * 2.0 * torch.arange(14, dtype=torch.float32) / 28.0)


def time_encoding(step: torch.Tensor) -> torch.Tensor:
    """(B, 29): the step count, then sin/cos of step * freq_k interleaved (sin at even indices)."""
    t = step.to(torch.float32)[:, None]
    angles = t * TIME_FREQS.to(step.device)[None]
    sincos = torch.stack([torch.sin(angles), torch.cos(angles)], dim=-1).reshape(step.shape[0], 28)
    return torch.cat([t, sincos], dim=1)


def normalize_joint_pos(qpos: torch.Tensor, limits: torch.Tensor) -> torch.Tensor:
    """Scale qpos (B, J) into [-1, 1] by limits (J, 2)."""
    lo, hi = limits[:, 0], limits[:, 1]
    return 2.0 * (qpos - lo) / (hi - lo) - 1.0


def pad_to(x: torch.Tensor, n: int) -> torch.Tensor:
    """Zero-pad the last dim of x to n."""
    if x.shape[-1] == n:
        return x
    return torch.nn.functional.pad(x, (0, n - x.shape[-1]))


def clip_pieces(pieces: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {k: v.clamp(-OBS_CLIP, OBS_CLIP) for k, v in pieces.items()}


def flatten_pieces(pieces: dict[str, torch.Tensor]) -> torch.Tensor:
    """Concatenate named pieces in the documented order into (B, 168)."""
    return torch.cat([pieces[name] for name, _ in OBS_PIECES], dim=-1)
