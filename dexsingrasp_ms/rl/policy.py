"""Trained PPO policies behind the project's policy interface: ``reset(env_idx=None)`` and
``__call__(obs (B, obs_dim)) -> action (B, act_dim)`` (batched torch).

A checkpoint holds one :class:`ActorCritic` (``model``), or an ensemble of several networks of one
architecture (``members``, written by :func:`ensemble_checkpoint`): :class:`EnsembleActor` acts with
the mean of its members' mean actions."""

from __future__ import annotations

import os
from collections.abc import Sequence

import torch
from torch import nn
from torch.distributions import Normal

from dexsingrasp_ms.hand_options import check_env, hand_kwargs
from dexsingrasp_ms.rl.checkpoint import POLICY_KEYS, load_checkpoint
from dexsingrasp_ms.rl.config import parse_env_kwargs
from dexsingrasp_ms.rl.networks import ActorCritic


def model_from_checkpoint(ckpt: dict, path: str | os.PathLike = "<checkpoint>") -> ActorCritic:
    """Build the ActorCritic a checkpoint describes and load its weights (and normaliser)."""
    cfg = ckpt["config"]
    model = ActorCritic(
        ckpt["obs_dim"],
        ckpt["act_dim"],
        actor_hidden=tuple(cfg["actor_hidden"]),
        critic_hidden=tuple(cfg["critic_hidden"]),
        init_std=cfg.get("init_std", 0.8),
        normalize_obs=cfg.get("normalize_obs", True),
        obs_norm_clip=cfg.get("obs_norm_clip", 5.0),
        obs_norm_min_var=cfg.get("obs_norm_min_var", 1e-6),
    )
    try:
        model.load_state_dict(ckpt["model"])
    except RuntimeError as e:
        raise ValueError(f"checkpoint file {path} does not match the network it describes: {e}") from e
    return model


class EnsembleActor(nn.Module):
    """Actor-critics of one observation and action size acting as one policy: ``mean_action`` is the
    mean of the members' mean actions (each member normalises the observation with its own
    statistics); ``distribution`` is a Gaussian around it with member 0's std. Where independently
    cloned members err differently, the mean cancels part of it (on the R-4 clones it did not:
    docs/teacher_training.md, "More R-4 probes")."""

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


class PPOPolicy:
    """The actor of an :class:`ActorCritic` (or an :class:`EnsembleActor`): its mean action
    (``deterministic=True``) or a sample, clipped to [-1, 1]. Stateless (``reset`` does nothing).
    Actions come back on the device of the observations."""

    def __init__(self, model: ActorCritic | EnsembleActor, device="cpu", deterministic: bool = True):
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.deterministic = deterministic
        self.obs_dim = model.obs_dim
        self.act_dim = model.act_dim
        #: the hand it was made on (:func:`load_policy`: the checkpoint's); None: a bare network, hand unknown
        self.env_kwargs: dict | None = None

    def reset(self, env_idx=None) -> None:
        pass

    @torch.no_grad()
    def __call__(self, obs) -> torch.Tensor:
        obs = torch.as_tensor(obs)
        out_device = obs.device
        x = obs.to(self.device, torch.float32)
        if x.ndim == 1:
            x = x[None]
        if self.deterministic:
            action = self.model.mean_action(x)
        else:
            action = self.model.distribution(x).sample()
        action = action.clamp(-1.0, 1.0).to(out_device)
        return action[0] if obs.ndim == 1 else action


def load_policy(path: str | os.PathLike, device="cpu", deterministic: bool = True, env=None) -> PPOPolicy:
    """The policy stored in a checkpoint written by the trainer (``latest.pt``, ``best.pt``, a
    teacher) or by :func:`ensemble_checkpoint`; ``policy.env_kwargs`` is the hand it was made on. With
    ``env``: ValueError naming both hands where the env's hand is another (:func:`check_env`).
    Missing file: FileNotFoundError; corrupted file: ValueError (both name it)."""
    ckpt = load_checkpoint(path, map_location="cpu")
    policy = PPOPolicy(policy_model_from_checkpoint(ckpt, path), device=device, deterministic=deterministic)
    policy.env_kwargs = hand_env_kwargs(ckpt)
    policy.path = str(path)
    if env is not None:
        check_env(policy, env)
    return policy


def hand_env_kwargs(ckpt: dict) -> dict:
    """The hand a checkpoint's network was made on (:mod:`dexsingrasp_ms.hand_options`): its ``hand_env_kwargs``,
    or, in a file that does not state them, the hand options of its trainer's ``env_kwargs`` (``{}``: the env
    defaults)."""
    if "hand_env_kwargs" in ckpt:
        return dict(ckpt["hand_env_kwargs"])
    raw = ckpt.get("config", {}).get("env_kwargs") or {}
    return hand_kwargs(parse_env_kwargs(raw) if isinstance(raw, str) else dict(raw))
