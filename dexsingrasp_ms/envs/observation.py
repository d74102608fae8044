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

import functools
import math

import torch

from dexsingrasp_ms.scalars import scalar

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


@functools.lru_cache(maxsize=4)
def time_encoding_table(steps: int, device: torch.device) -> torch.Tensor:
    """(steps, 29) :func:`time_encoding` of the step counts 0 .. steps - 1, made once per device:
    row ``s`` is bit for bit ``time_encoding(torch.tensor([s]))`` (elementwise arithmetic), so a
    lookup replaces the step's 14 sines and cosines. Read-only: index it (a copy), never write it."""
    return time_encoding(torch.arange(steps, device=device))


def normalize_joint_pos(qpos: torch.Tensor, limits: torch.Tensor) -> torch.Tensor:
    """Scale qpos (B, J) into [-1, 1] by limits (J, 2): ``2 (qpos - lo) / (hi - lo) - 1``."""
    lo, hi = limits[:, 0], limits[:, 1]
    return scale_joint_pos(qpos, lo, 0.5 * (hi - lo))


def scale_joint_pos(qpos: torch.Tensor, lo: torch.Tensor, half_span: torch.Tensor) -> torch.Tensor:
    """:func:`normalize_joint_pos` with the limits' lower ends ``lo`` and ``half_span = (hi - lo) / 2``
    (J,) given, for a caller that keeps them. ``(qpos - lo) / half_span`` is bit for bit
    ``2 (qpos - lo) / (hi - lo)``: halving and doubling are exact."""
    return (qpos - lo) / half_span - scalar(1.0, qpos.device)


def unscale_joint_pos(x: torch.Tensor, lo: torch.Tensor, half_span: torch.Tensor) -> torch.Tensor:
    """The inverse of :func:`scale_joint_pos`: joint positions from their [-1, 1] values,
    ``lo + (x + 1) * half_span``."""
    return lo + (x + 1.0) * half_span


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


# ------------------------------------------------------------------------------------ student
#: The student's non-visual pieces (147-D): the teacher's robot and action pieces, the cloud
#: centroid instead of the 16-D object state, hand-cloud instead of hand-target distances, time.
#: No singulation distances. The 128-D point-cloud feature follows them in the 275-D vector.
#: The pieces the teacher and student share: robot 72 and previous action 22.
ROBOT_PIECES: list[tuple[str, int]] = OBS_PIECES[:6]
assert [n for n, _ in ROBOT_PIECES][-1] == "prev_action"
STUDENT_STATE_PIECES: list[tuple[str, int]] = ROBOT_PIECES + [
    ("cloud_centroid", 3),
    ("hand_cloud_dist", 21),
    ("time", 29),
]
STUDENT_STATE_SLICES, STUDENT_STATE_DIM = _slices(STUDENT_STATE_PIECES)
assert STUDENT_STATE_DIM == 147
STUDENT_FEATURE_DIM = 128
STUDENT_DIM = STUDENT_STATE_DIM + STUDENT_FEATURE_DIM
assert STUDENT_DIM == 275


def cloud_centroid(xyz: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """(B, 3) mean of the valid points of ``xyz`` (B, N, 3); zero for an env without valid points."""
    w = valid.to(xyz.dtype)[..., None]
    return (xyz * w).sum(1) / w.sum(1).clamp(min=1.0)


def hand_cloud_distances(hand_points: torch.Tensor, xyz: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """(B, 21) distance of each hand point (B, 21, 3) to its nearest valid cloud point (B, N, 3).

    Invalid points are moved far away; an env without valid points gets the clip value."""
    from dexsingrasp_ms.geometry import min_distances

    far = torch.where(valid[..., None], xyz, torch.full_like(xyz, 1e3))
    d = min_distances(hand_points, far)
    return torch.where(valid.any(1, keepdim=True), d, torch.full_like(d, OBS_CLIP))


def student_state(
    robot_pieces: dict[str, torch.Tensor],
    time: torch.Tensor,
    hand_points: torch.Tensor,
    xyz: torch.Tensor,
    valid: torch.Tensor,
    table_height: float = 0.0,
) -> torch.Tensor:
    """The student's 147-D non-visual vector (B, 147), each piece clipped to +-5.

    ``robot_pieces``: the teacher's ``joint_pos`` ... ``prev_action`` pieces; ``time`` (B, 29);
    ``hand_points`` (B, 21, 3) world; ``xyz`` (B, N, 3) world cloud with ``valid`` (B, N).
    The centroid's z is measured from the table top like the teacher's object position.
    """
    c = cloud_centroid(xyz, valid)
    c = c - c.new_tensor([0.0, 0.0, table_height]) * valid.any(1, keepdim=True).to(c.dtype)
    pieces = dict(robot_pieces)
    pieces.update(cloud_centroid=c, hand_cloud_dist=hand_cloud_distances(hand_points, xyz, valid), time=time)
    pieces = clip_pieces({name: pieces[name] for name, _ in STUDENT_STATE_PIECES})
    return torch.cat([pieces[name] for name, _ in STUDENT_STATE_PIECES], dim=-1)
