"""A trained state network (a teacher: behaviour-cloned or trained by PPO) behind the project's policy
interface: ``reset(env_idx=None)`` and ``__call__(obs (B, obs_dim)) -> action (B, act_dim)`` (batched torch).

A policy file (:mod:`dexsingrasp_ms.policies.checkpoint`) holds one :class:`ActorCritic` (``model``) and the
hand it was made on (``hand_env_kwargs``)."""

from __future__ import annotations

import os

import torch

from dexsingrasp_ms.hand_options import check_env, hand_kwargs, parse_env_kwargs
from dexsingrasp_ms.policies.checkpoint import load_checkpoint
from dexsingrasp_ms.policies.networks import ActorCritic, ResidualActorCritic


def model_from_checkpoint(ckpt: dict, path: str | os.PathLike = "<checkpoint>") -> ActorCritic | ResidualActorCritic:
    """Build the network a checkpoint describes and load its weights (and normaliser): an
    :class:`ActorCritic` from the trainer's ``config``, or, where the file's ``network`` says
    ``kind="residual"``, a :class:`ResidualActorCritic` (a frozen base network plus a learned correction)."""
    net = ckpt.get("network") or {}
    if net.get("kind") == "residual":
        base = _actor_critic(ckpt["obs_dim"], ckpt["act_dim"], net["base"])
        model = ResidualActorCritic(
            base, residual_hidden=tuple(net["residual_hidden"]), critic_hidden=tuple(net["critic_hidden"]),
            scale=net["scale"], init_std=net["init_std"],
        )  # fmt: skip
    else:
        model = _actor_critic(ckpt["obs_dim"], ckpt["act_dim"], ckpt["config"])
    try:
        model.load_state_dict(ckpt["model"])
    except RuntimeError as e:
        raise ValueError(f"checkpoint file {path} does not match the network it describes: {e}") from e
    return model


def _actor_critic(obs_dim: int, act_dim: int, cfg: dict) -> ActorCritic:
    return ActorCritic(
        obs_dim,
        act_dim,
        actor_hidden=tuple(cfg["actor_hidden"]),
        critic_hidden=tuple(cfg["critic_hidden"]),
        init_std=cfg.get("init_std", 0.8),
        normalize_obs=cfg.get("normalize_obs", True),
        obs_norm_clip=cfg.get("obs_norm_clip", 5.0),
        obs_norm_min_var=cfg.get("obs_norm_min_var", 1e-6),
    )


def network_config(cfg: dict) -> dict:
    """What :func:`_actor_critic` needs from a trainer's ``cfg`` to rebuild its network."""
    keys = ("actor_hidden", "critic_hidden", "init_std", "normalize_obs", "obs_norm_clip", "obs_norm_min_var")
    return {k: cfg[k] for k in keys if k in cfg}


class StatePolicy:
    """The actor of an :class:`ActorCritic`: its mean action
    (``deterministic=True``) or a sample, clipped to [-1, 1]. Stateless (``reset`` does nothing).
    Actions come back on the device of the observations."""

    def __init__(self, model: ActorCritic, device="cpu", deterministic: bool = True):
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


def load_policy(path: str | os.PathLike, device="cpu", deterministic: bool = True, env=None) -> StatePolicy:
    """The policy stored in a checkpoint written by the trainer (``latest.pt``, ``best.pt``, a
    teacher); ``policy.env_kwargs`` is the hand it was made on. With
    ``env``: ValueError naming both hands where the env's hand is another (:func:`check_env`).
    Missing file: FileNotFoundError; corrupted file: ValueError (both name it)."""
    ckpt = load_checkpoint(path, map_location="cpu")
    policy = StatePolicy(model_from_checkpoint(ckpt, path), device=device, deterministic=deterministic)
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
