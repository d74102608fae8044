"""Read the poses of many bodies (links or actors) at once, as one (B, N, 7) tensor.

ManiSkill's ``link.pose`` / ``actor.pose`` build one ``Pose`` per call; with 17 hand links and up
to 24 pieces read every step that is most of our per-step cost on the CPU. On the GPU this is a
single gather from PhysX's rigid-body buffer; on the CPU one pass over the SAPIEN entities.
"""

from __future__ import annotations

import numpy as np
import torch


class PoseReader:
    def __init__(self, scene, objects: list):
        self.scene = scene
        self.objects = objects
        self.gpu = scene.gpu_sim_enabled and not scene.parallel_in_single_scene
        if scene.gpu_sim_enabled and not self.gpu:
            self._fallback = True
        else:
            self._fallback = False
        self._index = None

    def __call__(self) -> torch.Tensor:
        """(B, N) poses as [x, y, z, qw, qx, qy, qz]."""
        if self._fallback:
            return torch.stack([o.pose.raw_pose for o in self.objects], dim=1)
        if self.gpu:
            if self._index is None:
                self._index = torch.stack([o._body_data_index for o in self.objects], dim=1)  # (B, N)
            data = self.scene.px.cuda_rigid_body_data.torch()
            return data[self._index, :7]
        if self._index is None:
            # links hold PhysX link components (entity_pose), actors hold entities (pose)
            self._index = [
                (lambda c=o._objs[0]: c.entity_pose)
                if hasattr(o._objs[0], "entity_pose")
                else (lambda e=o._objs[0]: e.pose)
                for o in self.objects
            ]
        # filling rows of one float32 array is twice as fast as unpacking each pose into a tuple
        out = np.empty((len(self._index), 7), dtype=np.float32)
        for row, get in zip(out, self._index, strict=True):
            pose = get()
            row[:3] = pose.p
            row[3:] = pose.q
        return torch.from_numpy(out)[None].to(self.scene.device)
