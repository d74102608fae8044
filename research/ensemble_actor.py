"""An ensemble of cloned state networks acting as one policy (the mean of their mean actions): the
R-4 probe of research/clone_probes.py (docs/notes/teacher_training.md, "More R-4 probes"). Not part of
the package."""

from __future__ import annotations

import os
from collections.abc import Sequence

import torch
from torch import nn
from torch.distributions import Normal

from dexsingrasp_ms.policies.checkpoint import POLICY_KEYS
from dexsingrasp_ms.policies.networks import ActorCritic
from dexsingrasp_ms.policies.state_policy import model_from_checkpoint


class EnsembleActor(nn.Module):
    """Actor-critics of one observation and action size acting as one policy: ``mean_action`` is the
    mean of the members' mean actions (each member normalises the observation with its own
    statistics); ``distribution`` is a Gaussian around it with member 0's std. Where independently
    cloned members err differently, the mean cancels part of it (on the R-4 clones it did not:
    docs/notes/teacher_training.md, "More R-4 probes")."""

    def __init__(self, members: Sequence[ActorCritic]):
        super().__init__()
        if len(members) < 2:
            raise ValueError(f"an ensemble needs at least 2 members, got {len(members)}")
        dims = sorted({(m.obs_dim, m.act_dim) for m in members})
        if len(dims) != 1:
            raise ValueError(f"ensemble members differ in (obs_dim, act_dim): {dims}")
        self.members = nn.ModuleList(members)
        self.obs_dim, self.act_dim = dims[0]

    def mean_action(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.stack([m.mean_action(obs) for m in self.members]).mean(0)

    def distribution(self, obs: torch.Tensor) -> Normal:
        mean = self.mean_action(obs)
        return Normal(mean, self.members[0].log_std.exp().expand_as(mean))


#: an ensemble member's stored weights: its actor, log-std and normaliser (no critic: the policy never
#: reads it, and it would double the file)
_MEMBER_PREFIXES = ("actor.", "log_std", "obs_rms.")


def ensemble_checkpoint(ckpts: Sequence[dict], paths: Sequence[str | os.PathLike] | None = None) -> dict:
    """One policy checkpoint from the checkpoints ``ckpts`` (read from ``paths``, named in errors):
    the first one's policy keys (``model`` stays its network, so a warm start from the file starts from
    member 0), plus ``members``, each network's actor, log-std and normaliser. ValueError when the
    networks' sizes or configurations differ."""
    paths = [str(p) for p in (paths or [f"<checkpoint {i}>" for i in range(len(ckpts))])]
    if len(ckpts) < 2:
        raise ValueError(f"an ensemble needs at least 2 checkpoints, got {len(ckpts)}: {paths}")
    keys = ("obs_dim", "act_dim")
    arch = ("actor_hidden", "critic_hidden", "normalize_obs", "obs_norm_clip", "obs_norm_min_var")
    first = ckpts[0]
    for ck, path in zip(ckpts[1:], paths[1:], strict=True):
        bad = [k for k in keys if ck[k] != first[k]]
        bad += [k for k in arch if ck["config"].get(k) != first["config"].get(k)]
        if bad:
            raise ValueError(f"{path} does not match {paths[0]} in {bad}: its network cannot join the ensemble")
    out = {k: first[k] for k in POLICY_KEYS if k in first and k != "members"}
    out["members"] = [{k: v for k, v in ck["model"].items() if k.startswith(_MEMBER_PREFIXES)} for ck in ckpts]
    return out


def policy_model_from_checkpoint(ckpt: dict, path: str | os.PathLike = "<checkpoint>") -> ActorCritic | EnsembleActor:
    """The acting network of a checkpoint: its :class:`ActorCritic`, or the :class:`EnsembleActor` of its
    ``members`` (each built as ``model`` is, its critic taken from ``model``)."""
    if "members" not in ckpt:
        return model_from_checkpoint(ckpt, path)
    members = []
    for i, weights in enumerate(ckpt["members"]):
        missing = [p for p in _MEMBER_PREFIXES if not any(k.startswith(p) for k in weights)]
        if missing:
            raise ValueError(f"checkpoint file {path}: ensemble member {i} lacks {missing}")
        members.append(model_from_checkpoint(dict(ckpt, model={**ckpt["model"], **weights}), f"{path} (member {i})"))
    return EnsembleActor(members)
