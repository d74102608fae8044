"""Trained PPO policies behind the project's policy interface: ``reset(env_idx=None)`` and
``__call__(obs (B, obs_dim)) -> action (B, act_dim)`` (batched torch)."""

from __future__ import annotations

import os

import torch

from dexsingrasp_ms.rl.checkpoint import load_checkpoint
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


class PPOPolicy:
    """The actor of an :class:`ActorCritic`: its mean action (``deterministic=True``) or a sample,
    clipped to [-1, 1]. Stateless (``reset`` does nothing). Actions come back on the device of
    the observations."""

    def __init__(self, model: ActorCritic, device="cpu", deterministic: bool = True):
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.deterministic = deterministic
        self.obs_dim = model.obs_dim
        self.act_dim = model.act_dim
        #: env options the evaluator applies (:func:`load_policy`: the checkpoint's hand, if not the default)
        self.env_kwargs: dict = {}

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


def load_policy(path: str | os.PathLike, device="cpu", deterministic: bool = True) -> PPOPolicy:
    """The policy stored in a checkpoint written by the trainer (``latest.pt``, ``best.pt``, a
    teacher). Missing file: FileNotFoundError; corrupted file: ValueError (both name it)."""
    ckpt = load_checkpoint(path, map_location="cpu")
    policy = PPOPolicy(model_from_checkpoint(ckpt, path), device=device, deterministic=deterministic)
    policy.env_kwargs = hand_env_kwargs(ckpt)
    return policy


#: the env options that choose the hand (and with it the action size) and its control (``action_config``:
#: e.g. a locked palm rotation)
HAND_KWARGS = ("robot_uids", "dexterity", "action_config")


def hand_env_kwargs(ckpt: dict) -> dict:
    """The env options a checkpoint's network needs: its hand (``robot_uids`` / ``dexterity``) when it was trained on
    another than the tasks' default one (the dexterity table's mid / low hands), and the hand's ``action_config``
    when it was trained with one (a locked palm), else none."""
    raw = ckpt.get("config", {}).get("env_kwargs") or {}
    kwargs = parse_env_kwargs(raw) if isinstance(raw, str) else dict(raw)
    return {k: kwargs[k] for k in HAND_KWARGS if k in kwargs}
