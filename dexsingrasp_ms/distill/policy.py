"""A trained student as a policy: ``student:PATH`` in the evaluator.

The student acts on the 275-D vector the env builds itself (``obs["student"]``, from
``obs_mode="pointcloud"`` with ``student_encoder=PATH``: the checkpoint embeds its frozen encoder),
so evaluation, data collection and deployment share one observation code path. ``env_kwargs``
tells the evaluator which env options the policy needs: the point clouds, and the hand options
(``hand_env_kwargs``) that a student distilled from teachers on another control (the R-n teachers'
rotation action) records.
"""

from __future__ import annotations

import torch

from dexsingrasp_ms.distill.bc import load_student_checkpoint, model_from_checkpoint


class StudentPolicy:
    """``reset(env_idx=None)`` / ``__call__(obs) -> action (B, 22)`` in [-1, 1], deterministic.

    ``obs`` is the env's observation dict (its ``"student"`` entry is used) or a (B, 275) tensor."""

    def __init__(self, path: str, device="cpu"):
        ckpt = load_student_checkpoint(path)
        self.path = str(path)
        self.device = torch.device(device)
        self.model = model_from_checkpoint(ckpt, path).to(self.device).eval()
        self.network = ckpt["network"]
        # the hand and control its teachers ran on (e.g. the R-n teachers' rotation action); none: the default
        self.env_kwargs = dict(obs_mode="pointcloud", student_encoder=self.path, **ckpt.get("hand_env_kwargs", {}))

    def reset(self, env_idx=None) -> None:
        pass

    @torch.no_grad()
    def __call__(self, obs) -> torch.Tensor:
        if isinstance(obs, dict):
            if "student" not in obs:
                raise KeyError(
                    "the student needs obs['student'] (275-D): make the env with obs_mode='pointcloud' and "
                    f"student_encoder={self.path!r}"
                )
            obs = obs["student"]
        x = torch.as_tensor(obs)
        out_device = x.device
        x = x.to(self.device, torch.float32)
        squeeze = x.ndim == 1
        if squeeze:
            x = x[None]
        a = self.model(x).clamp(-1.0, 1.0).to(out_device)
        return a[0] if squeeze else a
