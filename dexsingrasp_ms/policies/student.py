"""A trained student as a policy: ``student:PATH`` in the evaluator.

The student acts on the 275-D vector the env builds itself (``obs["student"]``, from
``obs_mode="pointcloud"`` with ``student_encoder=PATH``: the checkpoint embeds its frozen encoder),
so evaluation, data collection and deployment share one observation code path. ``env_kwargs``
tells the evaluator which env options the policy needs: the point clouds, and the hand options
(``hand_env_kwargs``) that a student distilled from teachers on another control (the R-n teachers'
rotation action) records.

A routed student (a checkpoint with a ``turn_router`` entry, :mod:`dexsingrasp_ms.distill.turn_router`)
decides each env's route on the cloud of its first call after :meth:`StudentPolicy.reset`, and counts
the env's steps from there: it must see every step of an episode, as the evaluator calls it.
"""

from __future__ import annotations

import torch

from dexsingrasp_ms import scene_config as sc
from dexsingrasp_ms.hand_options import check_env
from dexsingrasp_ms.io_utils import load_torch_file
from dexsingrasp_ms.policies.student_networks import build_student
from dexsingrasp_ms.policies.turn_routing import routed_model

CHECKPOINT_KIND = "dexsingrasp_student"
FORMAT_VERSION = 1


def load_student_checkpoint(path: str, device="cpu") -> dict:
    """A student checkpoint, checked. Missing: FileNotFoundError; unreadable / not a student:
    ValueError (both name the file)."""
    ckpt = load_torch_file(path, map_location=device, weights_only=True)
    if not isinstance(ckpt, dict) or ckpt.get("kind") != CHECKPOINT_KIND:
        raise ValueError(f"{path} is not a dexsingrasp_ms student checkpoint (kind {CHECKPOINT_KIND!r})")
    if ckpt.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{path}: student checkpoint format {ckpt.get('format_version')!r}, expected {FORMAT_VERSION}")
    return ckpt


def model_from_checkpoint(ckpt: dict, path: str = "<checkpoint>"):
    model = build_student(ckpt["network"], **ckpt["network_config"])
    try:
        model.load_state_dict(ckpt["model"])
    except RuntimeError as e:
        raise ValueError(f"student checkpoint {path} does not match the network it describes: {e}") from e
    return model


def _build(network: str, network_config: dict, state: dict, path: str):
    return model_from_checkpoint(dict(network=network, network_config=network_config, model=state), path)


class StudentPolicy:
    """``reset(env_idx=None)`` / ``__call__(obs) -> action (B, 22)`` in [-1, 1], deterministic.

    ``obs`` is the env's observation dict (its ``"student"`` entry is used; a routed student also reads
    ``"pointcloud"`` on each episode's first step) or, for a plain student, a (B, 275) tensor."""

    def __init__(self, path: str, device="cpu", env=None):
        ckpt = load_student_checkpoint(path)
        self.path = str(path)
        self.device = torch.device(device)
        model = model_from_checkpoint(ckpt, path)
        self.routed = ckpt.get("turn_router") is not None
        if self.routed:
            model = routed_model(model, ckpt["turn_router"], lambda *a: _build(*a, path), path)
        self.model = model.to(self.device).eval()
        self.network = ckpt["network"]
        # the hand and control its teachers ran on (e.g. the R-n teachers' rotation action; {}: the env defaults)
        hand = dict(ckpt.get("hand_env_kwargs", {}))
        self.env_kwargs = dict(obs_mode="pointcloud", student_encoder=self.path, **hand)
        if ckpt.get("pointcloud_source"):  # trained on another cloud source than the rendered one
            self.env_kwargs["pointcloud_source"] = ckpt["pointcloud_source"]
        if env is not None:  # a user's own env: refused, naming both hands, where it is not the student's
            check_env(self, env)
        # routed: per-env route, step, whether decided, and the straight student's last rotation action
        self.turned = self._step = self._decided = self._prev_rotation = None

    def reset(self, env_idx=None) -> None:
        if self._step is None:
            return
        idx = slice(None) if env_idx is None else torch.as_tensor(env_idx, device=self.device)
        self._step[idx] = 0
        self._decided[idx] = False
        self.turned[idx] = False
        self._prev_rotation[idx] = 0.0

    def _route(self, obs: dict, n: int) -> None:
        if self._step is None or len(self._step) != n:
            self._step = torch.zeros(n, dtype=torch.long, device=self.device)
            self._decided = torch.zeros(n, dtype=torch.bool, device=self.device)
            self.turned = torch.zeros(n, dtype=torch.bool, device=self.device)
            self._prev_rotation = torch.zeros(n, 3, device=self.device)
        pending = ~self._decided
        if bool(pending.any()):
            if "pointcloud" not in obs:
                raise KeyError(f"the routed student {self.path} needs obs['pointcloud'] on an episode's first step")
            xyzw = torch.as_tensor(obs["pointcloud"]["xyzw"]).to(self.device, torch.float32)
            xyz = xyzw[..., :3] - xyzw.new_tensor([0.0, 0.0, sc.TABLE_HEIGHT])
            self.turned = torch.where(pending, self.model.route(xyz, xyzw[..., 3] > 0.5), self.turned)
            self._decided |= pending

    @torch.no_grad()
    def __call__(self, obs) -> torch.Tensor:
        raw = obs
        if isinstance(obs, dict):
            if "student" not in obs:
                raise KeyError(
                    "the student needs obs['student'] (275-D): make the env with obs_mode='pointcloud' and "
                    f"student_encoder={self.path!r}"
                )
            obs = obs["student"]
        elif self.routed:
            raise TypeError(f"the routed student {self.path} needs the env's observation dict, not a tensor")
        x = torch.as_tensor(obs)
        out_device = x.device
        x = x.to(self.device, torch.float32)
        squeeze = x.ndim == 1
        if squeeze:
            x = x[None]
        if self.routed:
            self._route(raw, len(x))
            a, self._prev_rotation = self.model(x, self.turned, self._step, self._prev_rotation)
            self._step += 1
        else:
            a = self.model(x)
        a = a.clamp(-1.0, 1.0).to(out_device)
        return a[0] if squeeze else a
