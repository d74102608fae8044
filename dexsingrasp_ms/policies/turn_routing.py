"""The routed student's inference: a learned router between two students (pure ``torch``).

The router (:class:`TurnClassifier` on :func:`bev_image` of an episode's first cloud) decides whether the
``turn`` student acts (with the yaw held for ``turn_steps`` steps) or the ``straight`` student (its rotation
actions at 0); :class:`RoutedStudent` runs both. How the router is trained, and why:
:mod:`dexsingrasp_ms.distill.turn_router`.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from dexsingrasp_ms.policies.student_networks import STUDENT_GROUPS

#: the palm's rotation actions (roll, pitch, yaw) and the yaw's index in the 22-D action
ROTATION_ACTIONS = slice(3, 6)
YAW_ACTION = 5
#: where the previous action's rotation lies in the 275-D student observation
_PREV = STUDENT_GROUPS["prev_action"].start
PREV_ROTATION = slice(_PREV + ROTATION_ACTIONS.start, _PREV + ROTATION_ACTIONS.stop)


def bev_image(xyz: Tensor, valid: Tensor | None = None, cells: int = 40, half: float = 0.25,
              height_scale: float = 0.05) -> Tensor:  # fmt: skip
    """(B, 2, cells, cells) bird's-eye image of clouds ``xyz`` (B, N, 3; z above the table): channel 0 is 1
    where a cell holds a point, channel 1 the highest point's z / ``height_scale``; cells tile
    [-half, half]^2 in x (rows) and y (columns). Points outside, or not ``valid`` (B, N), are left out."""
    b, n, _ = xyz.shape
    valid = torch.ones(b, n, dtype=torch.bool, device=xyz.device) if valid is None else valid.to(torch.bool)
    ij = torch.floor((xyz[..., :2] + half) / (2 * half) * cells).long()
    inside = valid & (ij >= 0).all(-1) & (ij < cells).all(-1)
    idx = torch.where(inside, ij[..., 0] * cells + ij[..., 1], torch.full_like(ij[..., 0], cells * cells))
    occ = torch.zeros(b, cells * cells + 1, device=xyz.device).scatter_(1, idx, 1.0)
    top = torch.zeros(b, cells * cells + 1, device=xyz.device)
    top = top.scatter_reduce(1, idx, xyz[..., 2].float().clamp(min=0.0) / height_scale, "amax", include_self=True)
    return torch.stack([occ[:, :-1], top[:, :-1]], dim=1).reshape(b, 2, cells, cells)


class TurnClassifier(nn.Module):
    """``(xyz (B, N, 3), valid (B, N) or None) -> logit (B,)`` that the teachers turn on this first cloud:
    a linear layer on the flattened :func:`bev_image` (``hidden`` adds ELU layers before it)."""

    def __init__(self, cells: int = 40, half: float = 0.25, hidden: Sequence[int] = ()):
        super().__init__()
        self.config = dict(cells=int(cells), half=float(half), hidden=tuple(int(h) for h in hidden))
        dims = [2 * cells * cells, *self.config["hidden"]]
        layers: list[nn.Module] = [nn.Flatten()]
        for i in range(len(dims) - 1):
            layers += [nn.Linear(dims[i], dims[i + 1]), nn.ELU()]
        layers.append(nn.Linear(dims[-1], 1))
        self.net = nn.Sequential(*layers)

    def image(self, xyz: Tensor, valid: Tensor | None = None) -> Tensor:
        return bev_image(xyz, valid, self.config["cells"], self.config["half"])

    def forward(self, xyz: Tensor, valid: Tensor | None = None) -> Tensor:
        return self.net(self.image(xyz, valid))[:, 0]


class RoutedStudent(nn.Module):
    """Two students and a router. :meth:`route` decides each env's route on its first cloud; :meth:`forward` then
    acts: turned envs get the ``turn`` student's action with the yaw at ``value`` for steps < ``turn_steps``,
    the others the ``straight`` student's with its rotation actions at 0."""

    def __init__(self, turn: nn.Module, straight: nn.Module, classifier: TurnClassifier, threshold: float,
                 value: float, turn_steps: int):  # fmt: skip
        super().__init__()
        if not 0.0 < threshold < 1.0 or value not in (-1.0, 1.0) or turn_steps < 1:
            raise ValueError(f"router threshold must be in (0, 1), value +-1, turn_steps >= 1; got "
                             f"{threshold}, {value}, {turn_steps}")  # fmt: skip
        self.turn, self.straight, self.classifier = turn, straight, classifier
        self.threshold, self.value, self.turn_steps = float(threshold), float(value), int(turn_steps)

    @torch.no_grad()
    def route(self, xyz: Tensor, valid: Tensor | None = None) -> Tensor:
        """(B,) bool: the envs whose first cloud ``xyz`` (B, N, 3; z above the table) the router turns on."""
        return torch.sigmoid(self.classifier(xyz, valid)) > self.threshold

    def forward(self, obs: Tensor, turned: Tensor, step: Tensor, prev_rotation: Tensor | None = None):
        """Actions (B, 22) for student observations (B, 275), routes (B,) and episode steps (B,), and the straight
        student's own rotation actions (B, 3; clamped to [-1, 1]).

        The straight student sees ``prev_rotation`` (B, 3) as its previous rotation action: what it commanded
        one step before (0 at an episode's first step). On its own palm the env ignores those actions and records
        them as given, so with them the straight student reads exactly what it read there."""
        a_turn = self.turn(obs)
        turning = (step < self.turn_steps) & turned
        yaw = torch.where(turning, torch.full_like(a_turn[:, YAW_ACTION], self.value), a_turn[:, YAW_ACTION])
        a_turn = torch.cat([a_turn[:, :YAW_ACTION], yaw[:, None], a_turn[:, YAW_ACTION + 1 :]], 1)
        x = obs
        if prev_rotation is not None:
            x = obs.clone()
            x[:, PREV_ROTATION] = prev_rotation
        a_straight = self.straight(x).clone()
        own_rotation = a_straight[:, ROTATION_ACTIONS].clamp(-1.0, 1.0)
        a_straight[:, ROTATION_ACTIONS] = 0.0
        return torch.where(turned[:, None], a_turn, a_straight), own_rotation


def routed_model(turn: nn.Module, entry: dict, build, path: str = "<checkpoint>") -> RoutedStudent:
    """The :class:`RoutedStudent` of a ``turn_router`` entry; ``build(network, network_config, state)`` makes the
    straight student. ValueError naming ``path`` if the entry is bad."""
    try:
        clf = TurnClassifier(**entry["classifier_config"])
        clf.load_state_dict(entry["classifier"])
        s = entry["straight"]
        straight = build(s["network"], s["network_config"], s["model"])
        return RoutedStudent(turn, straight.eval(), clf.eval(), entry["threshold"], entry["value"], entry["turn_steps"])
    except (KeyError, TypeError, RuntimeError, ValueError) as e:
        raise ValueError(f"student checkpoint {path}: bad turn_router entry: {e}") from e
