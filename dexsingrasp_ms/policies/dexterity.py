"""Run a full-hand (22-D action) policy on a lower-dexterity LEAP hand (``floating_leap_hand_mid``:
19-D, ``floating_leap_hand_low``: 12-D; :func:`dexsingrasp_ms.agents.leap_hand.coupling_matrix`).

The finger part of a full-hand action is a normalised joint target u (16,) per motor; a reduced hand
maps its k finger actions a to u = clamp(C a) through its coupling C (16, k) and holds the joints no
action drives at a fixed target. :class:`ReducedHandPolicy` sends the least-squares
a = pinv(C) u (for the mid hand: u without the abduction joints, exact) and tells a policy that
follows executed actions (the scripted expert's ``executed``) the full-hand action that the reduced
one amounts to: u = clamp(C a), with the fixed joints at their fixed targets. So the scripted
controller can demonstrate for the dexterity table's hands; where it commands a joint the reduced
hand cannot follow (e.g. one knuckle alone on the low hand), the hand does the nearest it can.
"""

from __future__ import annotations

import torch

FULL_ACTION_DIM = 22
PALM_DIMS = 6


class ReducedHandPolicy:
    """``policy`` (22-D actions) driving a hand whose finger controller has coupling ``coupling``
    (16, k), actuated-joint mask ``actuated`` (16,) and fixed normalised targets ``fixed_u`` (16,)."""

    def __init__(self, policy, coupling: torch.Tensor, actuated: torch.Tensor, fixed_u: torch.Tensor):
        self.policy = policy
        self.coupling = coupling.float()
        self.pinv = torch.linalg.pinv(self.coupling)  # (k, 16)
        self.actuated, self.fixed_u = actuated.bool(), fixed_u.float()
        self.act_dim = PALM_DIMS + self.coupling.shape[1]

    def reduce(self, action: torch.Tensor) -> torch.Tensor:
        """(B, 22) full-hand action -> (B, 6 + k) action of the reduced hand."""
        u = action[:, PALM_DIMS:FULL_ACTION_DIM]
        return torch.cat([action[:, :PALM_DIMS], (u @ self.pinv.T.to(u.device)).clamp(-1.0, 1.0)], dim=-1)

    def expand(self, action: torch.Tensor) -> torch.Tensor:
        """(B, 6 + k) reduced-hand action -> the (B, 22) full-hand action it amounts to."""
        u = (action[:, PALM_DIMS:] @ self.coupling.T.to(action.device)).clamp(-1.0, 1.0)
        u = torch.where(self.actuated.to(u.device), u, self.fixed_u.to(u.device))
        return torch.cat([action[:, :PALM_DIMS], u], dim=-1)

    def reset(self, env_idx=None):
        self.policy.reset(env_idx)

    def __call__(self, obs):
        return self.reduce(torch.as_tensor(self.policy(obs)).reshape(-1, FULL_ACTION_DIM))

    def __getattr__(self, name):
        # ``executed`` takes the reduced hand's action; every other attribute is the policy's own
        # (``hasattr(wrapper, "executed")`` holds exactly when the wrapped policy has it)
        inner = self.__dict__.get("policy")
        if inner is None:
            raise AttributeError(name)
        if name == "executed":
            executed = inner.executed

            def executed_reduced(action):
                a = torch.as_tensor(action, dtype=torch.float32)
                executed(self.expand(a.reshape(-1, a.shape[-1])))

            return executed_reduced
        return getattr(inner, name)


def adapt_to_env(policy, env):
    """``policy`` as is when the env's hand takes its actions; wrapped in :class:`ReducedHandPolicy`
    when the policy emits full-hand actions (no ``act_dim``, or 22) and the env's hand takes fewer."""
    base = env.unwrapped
    env_dim = int(base.single_action_space.shape[0])
    if env_dim == FULL_ACTION_DIM or isinstance(policy, ReducedHandPolicy):
        return policy
    if getattr(policy, "act_dim", FULL_ACTION_DIM) != FULL_ACTION_DIM:
        return policy  # e.g. a network trained on this hand
    fingers = getattr(getattr(base.agent, "controller", None), "controllers", {}).get("fingers")
    if fingers is None or not hasattr(fingers, "_coupling"):
        raise ValueError(
            f"a 22-D policy cannot drive this env's {env_dim}-D action: its agent "
            f"{type(base.agent).__name__} has no coupled finger controller"
        )
    fixed_u = 2.0 * (fingers._fixed - fingers._lower) / (fingers._upper - fingers._lower) - 1.0
    return ReducedHandPolicy(policy, fingers._coupling, fingers._actuated, fixed_u)  # (moved to each action's device)
