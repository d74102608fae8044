"""Scripted singulate-and-grasp controller for the floating LEAP hand: batched torch over envs,
driven only by the 168-D state observation (``OBS_SLICES``); no training.

**Why tipping.** No part of the hand fits a 1 cm gap (every link is at least 2 cm thick), and with
friction 1.0 between hand, blocks and table a block cannot be dragged by pressing on its top: the
table's friction grows with the press force exactly as fast as the hand's. What works is tipping
a neighbour over its *outer* bottom edge: press its top near the outer edge and drag outward. The
drag acts 9 cm above the table, the weight only 4.5 cm from the pivot, so a drag of half the
block's weight rolls it over long before it would slide, and it falls flat outside the clutter.
The top-down grasp puts the index and middle fingertips on the target's +x face and the thumb on
its -x face, so only the +x and -x side neighbours have to go.

**Stages** (a table of phases; each env runs its own step counter, no Python loop over envs):

1. ``xp_*``: index, middle and ring fingers bent at the knuckle (MCP 0.9 rad) press their tips on
   the +x neighbour's top just inside its outer edge, with ~10 N (palm PD target 8 cm below the
   contact height); the palm target then jumps to its +x limit (~9 N of drag) and the tips roll
   the block outward.
2. ``xm_*``: the thumb, swung under the palm (joint 12 at 2.0 rad, so that the press load holds
   it against its swing instead of buckling it sideways) and stretched backwards (joints 13-15
   0.13, -1.2, -0.34), presses the -x neighbour's top near its outer edge; the palm target jumps
   to its -x limit.
3. ``grasp_*`` / ``lift``: the top-down close of :class:`~dexsingrasp_ms.policies.TopDownGraspPolicy`
   with index, middle and thumb (the ring finger stays open: it would land on the +x/-y corner
   block), aimed at the target where it is then; the lift servoes the palm with ``goal_rel`` so
   that the held (off-centre) target ends at the goal.

**Events** (read from the observation only): a scene whose ``singulation_dist`` has no neighbour
centre within ``side_radius`` (0.12 m; D-n side cells are at 0.10, corners at 0.14) skips the
tipping stages. A press whose tips sink more than ``probe_margin`` below a block's top found an
empty cell: its drag is skipped. A drag ends once the tips dropped (the block fell) after at least
``fallen_travel`` of travel, or at once if the target itself moved more than ``target_moved``
(the hand is dragging the target, e.g. into an empty cell). Approach and press phases end once the
palm arrived / stopped sinking.

**Control.** The policy tracks the controllers' targets itself (the palm target moves by ``a / 3``
m a step; finger targets are smoothed with 0.1), so it commands absolute targets: ``MOVE`` phases
lead the palm PD target ahead of the goal (fast position control), ``PRESS`` phases walk the raw
PD target, whose offset from the palm sets the force. Palm position comes from the root joints
(``joint_pos[:3]``, exact under palm tilt), the target from ``object_pos``.

Made for the full floating hand (``floating_leap_hand``, the tasks' default agent) and the D-n
layouts, whose side blocks sit where its fixed presses land. The R-n pieces (1x2 and 1x3 pieces are
2-3 times heavier, at arbitrary offsets and yaw) need the presses of
:meth:`SingulateGraspParams.for_random`. The presets, and the measurements behind them:
docs/notes/scripted_presets.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from dexsingrasp_ms import control as ctl
from dexsingrasp_ms.envs.observation import OBS_SLICES, unscale_joint_pos
from dexsingrasp_ms.policies.scripted import PALM_POINT_OFFSET, finger_action
from dexsingrasp_ms.robot_description import HAND_JOINT_LIMITS, ROOT_JOINT_NAMES, ROOT_JOINT_TABLE

_FINGER_LIMITS = torch.tensor(HAND_JOINT_LIMITS, dtype=torch.float32)
_ROOT_LIMITS = torch.tensor([ROOT_JOINT_TABLE[n][2:4] for n in ROOT_JOINT_NAMES[:3]], dtype=torch.float32)

_YAW_LIMITS = torch.tensor([ROOT_JOINT_TABLE["root_yaw_joint"][2:4]], dtype=torch.float32)

#: palm modes
MOVE, PRESS = 0, 1


def _q(**joints: float) -> list[float]:
    """16 finger joint goals from keyword motor ids, e.g. ``_q(j1=0.9, j12=1.6)``."""
    q = [0.0] * 16
    for k, v in joints.items():
        q[int(k[1:])] = float(v)
    return q


@dataclass
class SingulateGraspParams:
    palm_y: float = 0.015
    """palm_lower origin minus target centre, y, in every phase (index and middle over the target)."""
    singulation_only: bool = False
    """stop after the tipping stages: hold in ``grasp_raise`` (palm raised, fingers open) instead of
    grasping (the Multi-Stage baseline's singulation expert, policy spec ``scripted-singulation``)."""
    side_radius: float = 0.12
    """a neighbour centre closer than this to the target centre is a side neighbour (D-n: 0.10)."""
    block_top: float = 0.09
    """height of a neighbour's top."""
    probe_margin: float = 0.03
    """a pressing tip that sinks more than this below ``block_top`` found no block: skip the drag."""
    target_moved: float = 0.01
    """a drag stops at once when the target itself moved this far (m) since the drag began: the thumb
    or fingers are dragging the target (e.g. into an empty cell) instead of a neighbour."""
    fallen_margin: float = 0.035
    fallen_travel: float = 0.06
    """a drag is over (its block fell) once the tips are more than ``fallen_margin`` below ``block_top``
    and the palm has dragged more than ``fallen_travel`` (a block falls after 4.5 cm)."""
    press_shift_max: float = 0.0
    """R-n layouts (``side_slots``): the +x press moves out, the -x press in, by the side piece's
    centre distance beyond ``side_ref`` (0.10 m, a D-n side cell), clamped to [0, press_shift_max] m, so
    that the tips land as far inside the piece's outer edge as on a D-n block (0: fixed presses)."""
    side_slots: tuple = (0, 2)
    """``singulation_dist`` slots of the +x and -x side pieces (R-n: the sides are slots 0..3, +x first)."""
    side_ref: float = 0.10
    turn_to_y: bool = False
    """R-n: where a ±x side piece's centre lies farther than ``turn_radius`` from the target's (a piece
    lying radially, too heavy to tip) and both ±y side pieces' nearer, turn the palm a quarter turn
    first (yaw +pi/2, in a ``turn`` phase) and tip the ±y pieces instead: the fingers take +y, the thumb
    -y, and every x offset of the phases runs along +y. Needs the palm's rotation action
    (``action_config={"enable_rotation": True}``); off: the phases, and every action, as without it."""
    turn_radius: float = 0.12
    side_slots_y: tuple = (1, 3)
    """``singulation_dist`` slots of the +y and -y side pieces (R-n: slots 0..3 are +x, +y, -x, -y)."""
    turn_steps: int = 45
    turn_tol: float = 0.05
    """the ``turn`` phase ends once the palm's yaw is within this many radians of the goal and the palm
    has arrived above the +x press (or after ``turn_steps``)."""
    retry_press_dz: tuple | None = None
    """if set, (+x, -x): a drag after which no neighbour's centre distance grew by ``tipped_rise`` (nothing
    tipped: the tips stuck or slid over the top) is tried once more from its approach, that side's press
    target this many metres higher (None: no retry)."""
    tipped_rise: float = 0.04
    """a tipped piece's centre moves ~9 cm outwards; one pushed aside without tipping, a few mm."""
    drag_travel_max: float | None = None
    """if set, a drag also ends once the palm has dragged this far (m): a tipped cube lands on its side,
    still ``block_top`` tall, so the tips ride over it and drop only once they are past it (None: no cap)."""
    # -- tip the +x neighbour (fingers)
    xp_fingers: list = field(default_factory=lambda: _q(j1=0.9, j5=0.9, j9=0.9))
    xp_tip_below_palm: float = 0.133
    """lowest point of the bent fingers below the palm_lower origin."""
    xp_x: float = 0.068
    """palm x (relative to the target) while pressing: the fingertips' lowest corner ~0.5 cm inside the
    outer edge of a D-n side block (x 0.145)."""
    xp_hover_z: float = 0.235
    xp_press_z: float = 0.14
    xp_drag_x: float = 0.25
    # -- tip the -x neighbour (thumb swung under the palm and stretched backwards)
    xm_fingers: list = field(default_factory=lambda: _q(j12=2.0, j13=0.13, j14=-1.2, j15=-0.34))
    xm_tip_below_palm: float = 0.083
    xm_x: float = 0.045
    """palm x while pressing: the thumb's far end ~0.6 cm inside the -x block's outer edge."""
    xm_hover_z: float = 0.21
    xm_press_z: float = 0.12
    xm_drag_x: float = -0.25
    rest_fingers: list = field(default_factory=_q)
    """finger goals between the presses (all joints 0 rad)."""
    # -- grasp (the top-down grasp of TopDownGraspPolicy, index + middle + thumb; ring open)
    grasp_open: list = field(default_factory=lambda: _q(j12=1.6))
    grasp_close: list = field(
        default_factory=lambda: _q(j1=0.7, j2=1.2, j3=1.0, j5=0.7, j6=1.2, j7=1.0, j12=1.6, j14=1.0, j15=1.0)
    )
    grasp_x: float = 0.0
    raise_z: float = 0.26
    """palm height while the thumb, pointing down, passes over the fallen -x block."""
    grasp_z: float = 0.135
    # -- durations (control steps); a drag ends early once its block fell
    xp_approach: int = 14
    xp_press: int = 14
    xp_drag: int = 55
    xm_raise: int = 8
    xm_approach: int = 22
    xm_press: int = 14
    xm_drag: int = 55
    grasp_raise: int = 8
    grasp_approach: int = 24
    grasp_descend: int = 10
    grasp_close_steps: int = 12
    lift_steps: int = 120
    # -- palm control
    lead: float = 3.0
    lead_cap: float = 0.25
    """MOVE phases: PD target = goal + clamp(lead * (goal - palm), +-lead_cap)."""
    arrive_tol: float = 0.01
    arrive_speed: float = 0.1
    """approach phases end early once the palm is within ``arrive_tol`` m of the goal and slower than
    ``arrive_speed`` m/s."""
    press_settle_speed: float = 0.02
    """a press ends once its PD target is at the goal and the palm sinks slower than this (m/s)."""
    finger_settle_tol: float | None = None
    """if set, an approach or press also waits (within its duration) until every finger target is
    within this many radians of the phase's finger goal (None: the palm alone decides)."""
    press_rate: float = 0.03
    drag_rate: float = 0.1
    lift_rate: float = 0.03
    """PRESS phases walk the raw PD target towards the goal by this many metres a step."""
    # -- the hand's mount
    palm_from_joints: bool = True
    """floating hand: the palm position from the root joints (exact under palm tilt); False (a hand on
    an arm, whose first joints are the arm's): from the palm point of the observation"""
    palm_limits: tuple | None = None
    """((x, y, z) low, (x, y, z) high) clamp of the palm target in the table frame (None: the floating
    root's joint limits)"""

    @classmethod
    def for_arm(cls, **overrides) -> SingulateGraspParams:
        """Parameters for the hand on the xArm6 (``robot_uids="xarm6_leap_hand"``, policy spec
        ``scripted-xarm``): palm position from the palm point, targets clamped to the arm controller's
        palm workspace, and a press model for a stiff, slower palm.

        * **Presses are positions.** The floating palm is a 50 / 150 N/m spring, so its presses set a
          force by putting the PD target far below the contact. The arm is IK-driven and stiff, and its
          palm target runs at most ``max_lead`` (5 cm) ahead of the palm, so a press depth is how far the
          palm goes: the +x press goes 4.8 cm below the tips' contact height (``xp_press_z`` 0.175), the
          thumb 3.3 cm below its contact (``xm_press_z`` 0.14) and 1 cm further out than the floating
          hand's (``xm_x`` 0.055), so that the thumb's far end sits near the -x block's outer edge.
        * **Longer moves.** The arm's palm moves more slowly than the floating one (the IK lead cap and
          the arm's joint speed), so the thumb's approach may take 40 steps (default 22) and the grasp's
          45 (24); both still end as soon as the palm has arrived. The descent before the close takes
          20 steps (10), so that the grasp closes centred and low enough.
        * **Fingers settle** before an approach or press counts as arrived (``finger_settle_tol``
          0.1 rad): the thumb has swung under the palm before it presses, also where the palm reaches
          the thumb's press point quickly (an empty +x cell).

        How these values were chosen: docs/notes/scripted_presets.md."""
        from dexsingrasp_ms.agents.controllers import PalmEEControllerConfig as arm

        base = dict(
            palm_from_joints=False, palm_limits=(tuple(arm.workspace_lower), tuple(arm.workspace_upper)),
            xp_press_z=0.175, xm_x=0.055, xm_press_z=0.14, xm_approach=40, grasp_approach=45, grasp_descend=20,
            finger_settle_tol=0.1,
        )  # fmt: skip
        return cls(**dict(base, **overrides))

    @classmethod
    def for_low(cls, **overrides) -> SingulateGraspParams:
        """Parameters for the low-dexterity hand (``floating_leap_hand_low``, policy spec ``scripted-low``),
        whose index, middle and ring fingers bend their three flexion joints together and whose thumb
        bends its two flexion joints together (one normalised target per group,
        :func:`~dexsingrasp_ms.agents.leap_hand.coupling_matrix`).

        * **Every posture is one the hand can hold**: each finger goal is projected onto the coupling
          (the least-squares group target, in normalised units). A goal off the coupling is never
          reached, so the controller's catch-up command (``(goal - 0.9 target) / 0.1``) saturates at
          the joint limits, and the hand follows the least-squares action of the *saturated* command,
          not of the goal: the default thumb press (DIP -1.2, tip -0.34 rad) then ends with both
          joints near 0 instead of near -0.8, and the -x press misses.
        * **The +x press**: the default bends one knuckle (MCP 0.9 rad) with the other joints straight,
          so the tips lean outwards and the press itself pushes the block's top outwards; its projection
          curls every joint ~0.3 rad instead. Here the fingers curl evenly at normalised target -0.45
          (MCP 0.39, PIP 0.15, DIP 0.30 rad, 0.84 rad in all, close to the default's 0.9). Their lowest
          point lies 9.8 cm in x and 10.2 cm below the palm_lower origin (forward kinematics), and the
          palm presses so that it lands 0.7 cm inside the block's outer edge, as the default's does. The
          curled tips slip off the block's top under the default's load, so the palm's PD target goes
          9.8 cm below the contact height (default 8.3: ~2 N more), and since the fingers give more under
          it, a press counts as "found no block" only 4.5 cm below the block's top (default 3 cm).
        * **The grasp** closes harder than the projection of the default close: index and middle at
          normalised target 0.3 (MCP 1.34, PIP 1.05, DIP 1.20 rad) and the thumb's flexion at 0.6
          (1.28, 1.24 rad), so that it holds the target under the demonstrations' action noise (0.1).

        How these values were chosen: docs/notes/scripted_presets.md."""
        from dexsingrasp_ms.agents.leap_hand import coupling_matrix

        c = torch.as_tensor(coupling_matrix("low"))
        proj = c @ torch.linalg.pinv(c)  # (16, 16), on the normalised targets of the actuated joints
        actuated = c.sum(1) > 0
        qpos = SingulateGraspPolicy._denorm  # normalised finger targets -> joint angles (finger_action's inverse)

        def on_coupling(q: list) -> list:
            qp = qpos((proj @ finger_action(torch.tensor(q))).clamp(-1.0, 1.0), _FINGER_LIMITS)
            return torch.where(actuated, qp, torch.zeros(16)).tolist()  # the low hand holds the rest at 0

        def with_joints(q: list, joints: tuple, u: float) -> list:
            """``q`` with ``joints`` at normalised target u."""
            at_u = qpos(torch.full((16,), u), _FINGER_LIMITS)
            return [at_u[j].item() if j in joints else x for j, x in enumerate(q)]

        d = cls()
        flexion = (1, 2, 3, 5, 6, 7, 9, 10, 11)
        curl = with_joints([0.0] * 16, flexion, -0.45)
        close = with_joints(with_joints(on_coupling(d.grasp_close), flexion[:6], 0.3), (14, 15), 0.6)
        tip_below, tip_x, block_top = 0.102, 0.098, 0.09
        base = dict(
            xp_fingers=on_coupling(curl), xp_tip_below_palm=tip_below, xp_x=0.138 - tip_x,
            xp_hover_z=block_top + tip_below + 0.012, xp_press_z=block_top + tip_below - 0.098, probe_margin=0.045,
            xm_fingers=on_coupling(d.xm_fingers), grasp_open=on_coupling(d.grasp_open),
            grasp_close=close, rest_fingers=on_coupling(d.rest_fingers),
        )  # fmt: skip
        return cls(**dict(base, **overrides))

    @classmethod
    def fast(cls, **overrides) -> SingulateGraspParams:
        """The default controller with shorter phases (policy spec ``scripted-fast``): the same presses
        and drags, with the -x drag, the grasp and the lift done sooner.

        * **The -x drag ends after 16 cm** (``drag_travel_max``). A tipped cube lands on its side, still
          9 cm tall, so the thumb rides over it and its drop (the default end signal) comes only once it
          is past the fallen block, ~20 cm out; by 16 cm the block is well past its balance point
          (~6 cm), and the cap is long enough that the thumb does not drag the block back.
        * **Lift at 5 cm a step** (``lift_rate``, default 3), **close in 8 steps** (12) **after a 7-step
          descent** (10): the grasp still holds the cube through the faster lift.
        * The fallen-tips margin stays at the default 3.5 cm: a smaller one can end the +x drag before
          the block has fallen.

        How these values were chosen, and what they gain: docs/notes/scripted_presets.md."""
        base = dict(drag_travel_max=0.16, lift_rate=0.05, grasp_close_steps=8, grasp_descend=7)
        return cls(**dict(base, **overrides))

    @classmethod
    def for_random(cls, **overrides) -> SingulateGraspParams:
        """:meth:`fast` made for the random arrangements R-n (policy spec ``scripted-random``): the same
        strategy (tip the ±x side pieces over, grasp top-down), with presses that find the R-n pieces.

        * **The ±x presses follow the pieces** (``press_shift_max`` 1.5 cm): an R-n side piece sits
          1.0-1.8 cm from the target (a D-n block 1 cm), shifted and turned, so fixed presses can land
          up to 2 cm inside its outer edge. The press moves out by the piece's centre distance (the
          observation's ``singulation_dist`` slots 0 and 2, the +x and -x sides) beyond a D-n cell's 0.10 m.
        * **The +x press is harder** (``xp_press_z`` 0.11, default 0.14: ~4.5 N more). A 1x2 lying along
          the side (1.46 kg) needs ~7.8 N of drag to tip, and under the default press the tips slide over
          its top (the palm's x spring gives at most ~9 N, so a 1x3 along a side, ~11 N, stays out of
          reach). The harder press sinks the tips deeper, so "found no block" needs 4.5 cm of sinking
          (``probe_margin``, default 3), and a drag counts as done only after 9 cm (``fallen_travel``,
          default 6): the heavier piece rolls more slowly.
        * **Fingers settle before an approach counts as arrived** (``finger_settle_tol`` 0.1 rad): where
          the +x drag held the palm in place (a piece too heavy to tip), the thumb's approach would
          otherwise arrive before the thumb had swung under the palm, and press with the side of it.
        * **A drag that tipped nothing is tried once more** (``retry_press_dz``): no neighbour's centre
          distance grew by ``tipped_rise`` (4 cm), so the tips stuck or slid over the top; the +x retry
          presses at the default height (3 cm higher), the -x retry as before.

        The thumb cannot tip a 1x2 or 1x3 at -x (its press buckles at ~7 N), nor can any press tip a
        radial 1x2 (~14 N). So this controller is for the layouts whose -x piece is a 1x1 and whose +x
        piece a 1x1 or a 1x2 along the side (``turn_to_y=True`` adds a quarter turn of the palm to tip the
        ±y pieces instead where a ±x piece lies radially). How these values were chosen:
        docs/notes/scripted_presets.md."""
        base = dict(
            xp_press_z=0.11, probe_margin=0.045, fallen_travel=0.09, finger_settle_tol=0.1, press_shift_max=0.015,
            retry_press_dz=(0.03, 0.0),
        )  # fmt: skip
        return cls.fast(**dict(base, **overrides))

    @classmethod
    def for_locked_palm(cls, **overrides) -> SingulateGraspParams:
        """Parameters for the floating hand with its palm rotation locked (the env's default,
        ``action_config={"lock_rotation": True}``; policy spec ``scripted-locked``, which runs on such
        an env by itself). The other parameter sets are for the compliant palm (``lock_rotation=False``),
        which their specs run.

        The compliant palm tilts in pitch and roll under the thumb's -x press and sits lower; the
        locked palm holds the thumb higher and further out, so that with the default thumb press
        (joint 14 at -1.2 rad) the -x block tilts, the thumb slides off its outer corner and the block
        falls back. This set straightens the thumb (joint 14 at -0.95 rad) and raises its press target
        1 cm (``xm_press_z`` 0.13), which keeps the tip on the block's top until it rolls over. How
        these values were chosen: docs/notes/scripted_presets.md."""
        d = cls()
        thumb = list(d.xm_fingers)
        thumb[14] = -0.95
        return cls(**dict(dict(xm_fingers=thumb, xm_press_z=0.13), **overrides))


#: the phases that also end once the palm has arrived (MOVE: at the goal and slow; PRESS: stopped sinking)
_ARRIVE_PHASES = ("xp_approach", "xm_raise", "xm_approach", "grasp_raise", "grasp_approach", "xp_press", "xm_press",
                  "turn")  # fmt: skip


def _phase_table(p: SingulateGraspParams) -> list[tuple]:
    """The controller's phases in order, one row each: name, duration (steps), palm goal x relative to
    the target (None: hold the palm x the phase began at) and palm goal z, palm mode (``MOVE`` /
    ``PRESS``), the 16 finger goals, the PRESS rate (m a step), and the palm z below which the phase
    ends (NaN: none; the drags end there). ``turn_to_y`` puts a ``turn`` phase first."""
    nan = float("nan")
    top = p.block_top
    rest = p.rest_fingers
    turn = [("turn", p.turn_steps, p.xp_x, p.xp_hover_z, MOVE, p.xp_fingers, 0.0, nan)] if p.turn_to_y else []
    return turn + [
        ("xp_approach", p.xp_approach, p.xp_x, p.xp_hover_z, MOVE, p.xp_fingers, 0.0, nan),
        ("xp_press", p.xp_press, p.xp_x, p.xp_press_z, PRESS, p.xp_fingers, p.press_rate, nan),
        ("xp_drag", p.xp_drag, p.xp_drag_x, p.xp_press_z, PRESS, p.xp_fingers, p.drag_rate,
         top + p.xp_tip_below_palm - p.fallen_margin),
        ("xm_raise", p.xm_raise, None, p.xm_hover_z, MOVE, rest, 0.0, nan),
        ("xm_approach", p.xm_approach, p.xm_x, p.xm_hover_z, MOVE, p.xm_fingers, 0.0, nan),
        ("xm_press", p.xm_press, p.xm_x, p.xm_press_z, PRESS, p.xm_fingers, p.press_rate, nan),
        ("xm_drag", p.xm_drag, p.xm_drag_x, p.xm_press_z, PRESS, p.xm_fingers, p.drag_rate,
         top + p.xm_tip_below_palm - p.fallen_margin),
        ("grasp_raise", p.grasp_raise, None, p.raise_z, MOVE, p.grasp_open, 0.0, nan),
        ("grasp_approach", p.grasp_approach, p.grasp_x, p.raise_z, MOVE, p.grasp_open, 0.0, nan),
        ("grasp_descend", p.grasp_descend, p.grasp_x, p.grasp_z, MOVE, p.grasp_open, 0.0, nan),
        ("grasp_close", p.grasp_close_steps, p.grasp_x, p.grasp_z, MOVE, p.grasp_close, 0.0, nan),
        ("lift", p.lift_steps, p.grasp_x, nan, PRESS, p.grasp_close, p.lift_rate, nan),  # servoed
    ]  # fmt: skip


class SingulateGraspPolicy:
    """Tip the +x and -x neighbours over, then grasp top-down and lift; call ``reset`` at episode start.

    ``__call__(obs (B, 168)) -> action (B, 22)``; ``reset(env_idx=None)`` restarts all or some envs.
    """

    def __init__(self, num_envs: int, params: SingulateGraspParams | None = None, device="cpu"):
        self.p = p = params or SingulateGraspParams()
        self.num_envs = num_envs
        self.device = dev = torch.device(device)
        nan = float("nan")
        phases = _phase_table(p)
        self.phase_names = [ph[0] for ph in phases]
        self._idx = {name: i for i, name in enumerate(self.phase_names)}
        dur = torch.tensor([ph[1] for ph in phases], dtype=torch.long, device=dev)
        self.start = torch.cat([torch.zeros(1, dtype=torch.long, device=dev), dur.cumsum(0)[:-1]])
        self.end = dur.cumsum(0)
        self.goal_x = torch.tensor([nan if ph[2] is None else ph[2] for ph in phases], device=dev)
        self.goal_z = torch.tensor([ph[3] for ph in phases], device=dev)
        self.mode = torch.tensor([ph[4] for ph in phases], dtype=torch.long, device=dev)
        self.fingers = torch.tensor([ph[5] for ph in phases], dtype=torch.float32, device=dev)
        self.rate = torch.tensor([ph[6] for ph in phases], device=dev)
        self.exit_z = torch.tensor([ph[7] for ph in phases], device=dev)
        self.arrive = torch.tensor([ph[0] in _ARRIVE_PHASES for ph in phases], device=dev)
        self.palm_y = p.palm_y
        self.flim = _FINGER_LIMITS.to(dev)
        self.ylim = _YAW_LIMITS.to(dev)  # (1, 2): the yaw joint's (lower, upper)
        self.rlim = _ROOT_LIMITS.to(dev) if p.palm_limits is None else torch.tensor(p.palm_limits, device=dev).T
        b = num_envs
        self.t = torch.zeros(b, dtype=torch.long, device=dev)
        self.target_xy = torch.zeros(b, 2, device=dev)
        self.phase_target = torch.zeros(b, 3, device=dev)  # target position when the phase began
        self.root = torch.zeros(b, 3, device=dev)
        self.palm_target = torch.zeros(b, 3, device=dev)  # joint space (root x, y, z)
        self.finger_target = torch.zeros(b, 16, device=dev)
        self.hold_xy = torch.zeros(b, 2, device=dev)  # palm x, y when the phase began
        self.turned = torch.zeros(b, dtype=torch.bool, device=dev)  # this episode tips the ±y pieces
        self.yaw_target = torch.zeros(b, device=dev)  # the palm's yaw joint target
        self.press_shift = torch.zeros(b, len(phases), device=dev)  # per-env x shift of each phase's goal
        self._xp_phases = torch.tensor([ph[0] in ("xp_approach", "xp_press") for ph in phases], device=dev)
        self._xm_phases = torch.tensor([ph[0] in ("xm_approach", "xm_press") for ph in phases], device=dev)
        self.press_dz = torch.zeros(b, len(phases), device=dev)  # per-env z shift of each phase's goal (retries)
        self.retried = torch.zeros(b, 2, dtype=torch.bool, device=dev)  # +x / -x drag retried
        self.press_sing = torch.zeros(b, OBS_SLICES["singulation_dist"].stop - OBS_SLICES["singulation_dist"].start,
                                      device=dev)  # singulation_dist when the press began
        self._last_phase = torch.zeros(b, dtype=torch.long, device=dev)  # phase of the last returned action

    # ------------------------------------------------------------------------------------------
    def reset(self, env_idx: torch.Tensor | None = None):
        idx = slice(None) if env_idx is None else torch.as_tensor(env_idx, device=self.device)
        self.t[idx] = 0
        self.retried[idx] = False
        self.press_dz[idx] = 0.0

    @torch.no_grad()
    def executed(self, action: torch.Tensor) -> None:
        """Tell the policy the action the env actually executed (e.g. its output plus noise).

        The controller integrates its own commands (palm target += ``PALM_STEP`` a; finger target
        smoothed with ``FINGER_SMOOTHING``, both from :mod:`dexsingrasp_ms.control`), so it
        re-integrates them from the executed action to keep tracking the controllers' real targets."""
        palm_before, finger_before = self._targets_before
        a = torch.as_tensor(action).to(self.device, torch.float32).reshape(palm_before.shape[0], -1)
        self.palm_target = ctl.step_palm_target(palm_before, a[:, :3], self.rlim[:, 0], self.rlim[:, 1])
        if self.p.turn_to_y:
            yaw = self._yaw_before + a[:, 5].clamp(-1.0, 1.0) * ctl.ROT_STEP
            self.yaw_target = torch.maximum(torch.minimum(yaw, self.ylim[0, 1]), self.ylim[0, 0])
        lam = ctl.FINGER_SMOOTHING
        self.finger_target = lam * self._denorm(a[:, 6:22].clamp(-1.0, 1.0), self.flim) + (1.0 - lam) * finger_before

    def _phase_index(self) -> torch.Tensor:
        return torch.bucketize(self.t, self.end, right=True).clamp(max=len(self.phase_names) - 1)

    def state_determined(self) -> torch.Tensor:
        """(B,) bool: whether the action this policy just returned is a function of the observation and
        of the controllers' targets (which :meth:`executed` keeps in step with what ran), i.e. holds on
        any state, including states another policy drove the env to. True in the ``lift`` phase (a servo
        on ``goal_rel``); False elsewhere, where phase timers and event latches that the observation
        does not show decide the action. DAgger keeps labels of learner-driven states only where this
        is True (:func:`dexsingrasp_ms.rl.demos.labelled_rollouts`)."""
        return self._last_phase == self._idx["lift"]

    def phase(self) -> list[str]:
        """Current phase name of every env (for logging)."""
        return [self.phase_names[k] for k in self._phase_index().tolist()]

    @staticmethod
    def _denorm(x: torch.Tensor, lim: torch.Tensor) -> torch.Tensor:
        return unscale_joint_pos(x, lim[:, 0], 0.5 * (lim[:, 1] - lim[:, 0]))

    # ------------------------------------------------------------------------------------------
    # One step: read the palm, start new episodes, latch the phase's start, aim the palm, command
    # palm, fingers and yaw, then move each env's step counter on (events may skip or end phases).
    @torch.no_grad()
    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        obs = torch.as_tensor(obs).to(self.device, torch.float32)
        jp = obs[:, OBS_SLICES["joint_pos"]]
        yaw = self._observed_yaw(jp)
        q_palm = self._observed_palm(obs, jp)
        first = self.t == 0
        if bool(first.any()):
            self._start_episodes(obs, jp, q_palm, yaw, first)
        pos = q_palm + self.root  # palm_lower origin, table frame
        yaw_goal = self._yaw_goal()
        k, entering = self._latch_phase_start(obs, pos, first)
        goal = self._palm_goal(obs, pos, k)
        self._targets_before = (self.palm_target.clone(), self.finger_target.clone())  # for executed()
        a_palm, cur = self._palm_action(goal, pos, k)
        a_fingers, want = self._finger_action(k)
        a_rot = self._rotation_action(obs.shape[0], yaw_goal)
        self.t = self._next_step(obs, k, entering, pos, goal, cur, want, yaw, yaw_goal)
        return torch.cat([a_palm, a_rot, a_fingers], dim=1)

    # -- the palm as observed
    def _observed_palm(self, obs: torch.Tensor, jp: torch.Tensor) -> torch.Tensor:
        """(B, 3) the palm's controlled coordinates: the root joints (floating hand), or the palm point
        less its offset (a hand on an arm, whose controlled coordinate is the palm's own position)."""
        if self.p.palm_from_joints:
            return self._denorm(jp[:, :3], self.rlim)
        return obs[:, OBS_SLICES["palm_pos"]] - PALM_POINT_OFFSET.to(self.device)

    def _observed_yaw(self, jp: torch.Tensor) -> torch.Tensor | None:
        """(B,) the palm's yaw joint (``turn_to_y`` only; else None)."""
        return self._denorm(jp[:, 5:6], self.ylim)[:, 0] if self.p.turn_to_y else None

    # -- episode start
    def _start_episodes(self, obs: torch.Tensor, jp: torch.Tensor, q_palm: torch.Tensor, yaw, first: torch.Tensor):
        """Envs at step 0: restart the tracked controller targets at the current joint positions (as the
        controllers do), pick the first phase from the neighbours, and set the presses' shifts."""
        p = self.p
        palm_origin = obs[:, OBS_SLICES["palm_pos"]] - PALM_POINT_OFFSET.to(self.device)
        f = first[:, None]
        self.root = torch.where(f, palm_origin - q_palm, self.root)
        self.palm_target = torch.where(f, q_palm, self.palm_target)
        self.finger_target = torch.where(f, self._denorm(jp[:, 6:], self.flim), self.finger_target)
        d = obs[:, OBS_SLICES["singulation_dist"]]
        # no side neighbour: nothing to tip, go straight to the grasp
        no_side = ~((d > 0) & (d < p.side_radius)).any(-1)
        skip_to = "grasp_raise" if p.singulation_only else "grasp_approach"
        self.t = torch.where(first & no_side, self.start[self._idx[skip_to]], self.t)
        if p.turn_to_y:
            turned = self._turn_wanted(d)
            self.turned = torch.where(first, turned, self.turned)
            self.yaw_target = torch.where(first, yaw, self.yaw_target)
            straight = first & ~no_side & ~turned  # skip the turn phase
            self.t = torch.where(straight, self.start[self._idx["xp_approach"]], self.t)
        if p.press_shift_max > 0:  # the side pieces' centre distances beyond a D-n cell's
            sp, sm = ((self._side_dists(d) - p.side_ref).clamp(0.0, p.press_shift_max)).unbind(-1)
            shift = sp[:, None] * self._xp_phases - sm[:, None] * self._xm_phases
            self.press_shift = torch.where(f, shift, self.press_shift)

    # -- turn_to_y: the quantities that depend on whether an env tips its ±x or its ±y pieces
    def _turn_wanted(self, d: torch.Tensor) -> torch.Tensor:
        """(B,) bool: a radial ±x piece and two ±y pieces along the target's sides: tip the ±y pieces."""
        p = self.p
        dy = d[:, list(p.side_slots_y)]
        turned = (d[:, list(p.side_slots)].amax(-1) > p.turn_radius) & (dy > 0).all(-1)
        return turned & (dy.amax(-1) < p.turn_radius)

    def _side_dists(self, d: torch.Tensor) -> torch.Tensor:
        """(B, 2) centre distances of the side pieces the hand tips: the +x and -x ones, or for turned
        envs the +y and -y ones."""
        side = d[:, list(self.p.side_slots)]
        if self.p.turn_to_y:
            side = torch.where(self.turned[:, None], d[:, list(self.p.side_slots_y)], side)
        return side

    def _yaw_goal(self) -> torch.Tensor | None:
        """(B,) the palm's yaw goal: +pi/2 turned, else 0 (``turn_to_y`` only; else None)."""
        return self.turned.float() * (torch.pi / 2) if self.p.turn_to_y else None

    def _turned_goal(self, goal: torch.Tensor, hold: torch.Tensor, gx: torch.Tensor, shift_x: torch.Tensor):
        """``goal`` (B, 3) with the phase's x offsets run along +y for turned envs: (hx, hy) -> (-hy, hx)."""
        if not self.p.turn_to_y:
            return goal
        hx = torch.where(hold, self.hold_xy[:, 1] - self.target_xy[:, 1], gx + shift_x)
        turned_goal = torch.stack([self.target_xy[:, 0] - self.palm_y, self.target_xy[:, 1] + hx, goal[:, 2]], 1)
        return torch.where(self.turned[:, None], turned_goal, goal)

    def _dragged(self, pos: torch.Tensor) -> torch.Tensor:
        """(B,) how far the palm has moved along the hand's x (+y turned) since the phase began."""
        dragged = (pos[:, 0] - self.hold_xy[:, 0]).abs()
        if self.p.turn_to_y:
            dragged = torch.where(self.turned, (pos[:, 1] - self.hold_xy[:, 1]).abs(), dragged)
        return dragged

    # -- phase and palm goal
    def _latch_phase_start(self, obs: torch.Tensor, pos: torch.Tensor, first: torch.Tensor):
        """The phase ``k`` (B,) of every env and whether it starts now (``entering``); records what a phase
        measures from: the palm x, y and the target where it began, the neighbours' distances where a press
        began, and the grasp's aim (the target where it is until the descent: tipping may have nudged it)."""
        target = obs[:, OBS_SLICES["object_pos"]]
        k = self._phase_index()
        self._last_phase = k
        entering = self.t == self.start[k]
        aim = first | (k == self._idx["grasp_raise"]) | (k == self._idx["grasp_approach"])
        self.target_xy = torch.where(aim[:, None], target[:, :2], self.target_xy)
        self.hold_xy = torch.where(entering[:, None], pos[:, :2], self.hold_xy)
        self.phase_target = torch.where(entering[:, None], target, self.phase_target)
        pressing = entering & ((k == self._idx["xp_press"]) | (k == self._idx["xm_press"]))
        self.press_sing = torch.where(pressing[:, None], obs[:, OBS_SLICES["singulation_dist"]], self.press_sing)
        return k, entering

    def _palm_goal(self, obs: torch.Tensor, pos: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        """(B, 3) the palm's goal in the table frame: the phase's offsets from the target (shifted per env
        for the presses), or its held x; in ``lift`` a servo that takes the held target to the goal."""
        gx = self.goal_x[k]
        shift_x, shift_z = self.press_shift.gather(1, k[:, None])[:, 0], self.press_dz.gather(1, k[:, None])[:, 0]
        hold = torch.isnan(gx)
        goal = torch.stack([torch.where(hold, self.hold_xy[:, 0], gx + self.target_xy[:, 0] + shift_x),
                            self.target_xy[:, 1] + self.palm_y, self.goal_z[k] + shift_z], dim=1)  # fmt: skip
        goal = self._turned_goal(goal, hold, gx, shift_x)
        # lift: servo the palm so that the held target goes to the goal (the grasp holds it off-centre)
        lifting = (k == self._idx["lift"])[:, None]
        return torch.where(lifting, pos + obs[:, OBS_SLICES["goal_rel"]], goal)

    # -- actions (each also steps its tracked controller target)
    def _palm_action(self, goal: torch.Tensor, pos: torch.Tensor, k: torch.Tensor):
        """(B, 3) palm action and the PD target before it (table frame). MOVE: the PD target leads the goal;
        PRESS: the raw PD target walks to the goal at the phase's rate."""
        p = self.p
        move_target = goal + (p.lead * (goal - pos)).clamp(-p.lead_cap, p.lead_cap)
        cur = self.palm_target + self.root
        rate = self.rate[k][:, None]
        press_target = cur + torch.maximum(torch.minimum(goal - cur, rate), -rate)
        new = torch.where((self.mode[k] == MOVE)[:, None], move_target, press_target) - self.root
        new = torch.maximum(torch.minimum(new, self.rlim[:, 1]), self.rlim[:, 0])
        step = ctl.PALM_STEP
        a_palm = ((new - self.palm_target) / step).clamp(-1.0, 1.0)
        self.palm_target = self.palm_target + a_palm * step
        return a_palm, cur

    def _finger_action(self, k: torch.Tensor):
        """(B, 16) finger action that reaches the phase's finger goals as fast as the smoothing allows,
        and those goals."""
        want = self.fingers[k]
        lam = ctl.FINGER_SMOOTHING
        mapped = ((want - (1.0 - lam) * self.finger_target) / lam).clamp(self.flim[:, 0], self.flim[:, 1])
        self.finger_target = lam * mapped + (1.0 - lam) * self.finger_target
        return finger_action(mapped), want

    def _rotation_action(self, b: int, yaw_goal) -> torch.Tensor:
        """(B, 3) rotation action: zero, but for ``turn_to_y`` the yaw target walking to its goal at the
        action's full rate."""
        a_rot = torch.zeros(b, 3, device=self.device)
        if self.p.turn_to_y:
            a_rot[:, 2] = ((yaw_goal - self.yaw_target) / ctl.ROT_STEP).clamp(-1.0, 1.0)
            self._yaw_before = self.yaw_target.clone()
            self.yaw_target = self.yaw_target + a_rot[:, 2] * ctl.ROT_STEP
        return a_rot

    # -- events: each env's next step
    def _next_step(self, obs, k, entering, pos, goal, cur, want, yaw, yaw_goal) -> torch.Tensor:
        """(B,) every env's step counter after this step: one on, or a jump where an event skips or ends
        its phase (an empty cell, an arrival, a fallen block, a retry; singulation-only holds before the grasp)."""
        p = self.p
        t_next = self._skip_empty_presses(k, pos, self.t + 1)
        arrived = self._arrived(obs, k, pos, goal, cur, want, yaw, yaw_goal)
        t_next = torch.where(self.arrive[k] & arrived & ~entering, self.end[k], t_next)
        t_next = torch.where(self._drag_over(obs, k, pos), self.end[k], t_next)
        if p.retry_press_dz is not None:
            t_next = self._retry_drags(obs, k, t_next)
        if p.singulation_only:  # hover in grasp_raise: never start the grasp
            t_next = torch.minimum(t_next, self.end[self._idx["grasp_raise"]] - 1)
        return t_next

    def _skip_empty_presses(self, k: torch.Tensor, pos: torch.Tensor, t_next: torch.Tensor) -> torch.Tensor:
        """A press whose tips sink too deep found an empty cell: skip its drag."""
        p = self.p
        for press, tip_below, skip_to in (
            ("xp_press", p.xp_tip_below_palm, "xm_raise"),
            ("xm_press", p.xm_tip_below_palm, "grasp_raise"),
        ):
            empty = (k == self._idx[press]) & (pos[:, 2] - tip_below < p.block_top - p.probe_margin)
            t_next = torch.where(empty, self.start[self._idx[skip_to]], t_next)
        return t_next

    def _arrived(self, obs, k, pos, goal, cur, want, yaw, yaw_goal) -> torch.Tensor:
        """(B,) bool: MOVE phases: the palm is at the goal and slow; PRESS phases: the PD target is at the
        goal and the palm stopped sinking; and (if set) the fingers at their goals, the turn's yaw at its goal."""
        p = self.p
        v = obs[:, OBS_SLICES["joint_vel"]][:, :3] / ctl.VELOCITY_OBS_SCALE
        arrived = ((goal - pos).abs().amax(-1) < p.arrive_tol) & (v.abs().amax(-1) < p.arrive_speed)
        pressed = ((goal - cur).abs().amax(-1) < 1e-4) & (v[:, 2].abs() < p.press_settle_speed)
        arrived = torch.where(self.mode[k] == PRESS, pressed, arrived)
        if p.finger_settle_tol is not None:
            arrived = arrived & ((self.finger_target - want).abs().amax(-1) < p.finger_settle_tol)
        if p.turn_to_y:
            yaw_err = (yaw - yaw_goal).abs()
            arrived = arrived & ((k != self._idx["turn"]) | (yaw_err < p.turn_tol))
        return arrived

    def _drag_over(self, obs: torch.Tensor, k: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        """(B,) bool: a drag is over once its block fell (the tips dropped after ``fallen_travel``), the
        target itself moved, or (if set) the palm dragged ``drag_travel_max``."""
        p = self.p
        exit_z = self.exit_z[k]
        dragged = self._dragged(pos)
        travelled = dragged > p.fallen_travel
        target = obs[:, OBS_SLICES["object_pos"]]
        dragging_target = (target - self.phase_target).norm(dim=-1) > p.target_moved
        ended = ((pos[:, 2] < exit_z) & travelled) | dragging_target
        if p.drag_travel_max is not None:
            ended = ended | (dragged > p.drag_travel_max)
        return ~torch.isnan(exit_z) & ended

    def _retry_drags(self, obs: torch.Tensor, k: torch.Tensor, t_next: torch.Tensor) -> torch.Tensor:
        """A drag that tipped nothing (ended or timed out) is tried once more from its approach, its press
        ``retry_press_dz`` higher."""
        p = self.p
        over = t_next >= self.end[k]
        tipped = (obs[:, OBS_SLICES["singulation_dist"]] - self.press_sing).amax(-1) > p.tipped_rise
        for side, (drag, approach, press) in enumerate((("xp_drag", "xp_approach", "xp_press"),
                                                         ("xm_drag", "xm_approach", "xm_press"))):
            retry = over & (k == self._idx[drag]) & ~tipped & ~self.retried[:, side]
            # one step into the approach: t = 0 means a new episode
            t_next = torch.where(retry, self.start[self._idx[approach]] + 1, t_next)
            self.retried[:, side] |= retry
            col = self.press_dz[:, self._idx[press]]
            self.press_dz[:, self._idx[press]] = torch.where(retry, col + p.retry_press_dz[side], col)
        return t_next
