"""Read the poses of many bodies (links or actors) at once, as one (B, N, 7) tensor.

ManiSkill's ``link.pose`` / ``actor.pose`` build one ``Pose`` per call; with 17 hand links and up
to 24 pieces read every step that is most of our per-step cost on the CPU. On the GPU this is a
single gather from PhysX's rigid-body buffer; on the CPU one ``pack_poses`` of the SAPIEN scene
(every entity's pose in one buffer, a single call) and one gather of the rows asked for.
"""

from __future__ import annotations

import numpy as np
import torch

#: ``sapien.Scene.pack_poses`` rows are [qw, qx, qy, qz, x, y, z]; ours are [x, y, z, qw, qx, qy, qz]
_PACKED_TO_OURS = np.array([4, 5, 6, 0, 1, 2, 3])


def _unpack(buf: bytes, count: int, rows) -> np.ndarray:
    """Our objects' rows, as [x, y, z, qw, qx, qy, qz], of a ``pack_poses`` buffer of ``count`` entities."""
    return np.frombuffer(buf, dtype=np.float32).reshape(count, 7)[rows]


def _entity(obj):
    """The SAPIEN entity of a one-scene ManiSkill link (a PhysX link component) or actor (an entity)."""
    handle = obj._objs[0]
    return handle.entity if hasattr(handle, "entity_pose") else handle


class PoseReader:
    def __init__(self, scene, objects: list):
        self.scene = scene
        self.objects = objects
        self.gpu = scene.gpu_sim_enabled and not scene.parallel_in_single_scene
        self._fallback = scene.gpu_sim_enabled and not self.gpu
        self._index = None
        self._packed = None  # CPU: (sub-scene, its entity count, the rows of our objects); False: not packable

    def __call__(self) -> torch.Tensor:
        """(B, N) poses as [x, y, z, qw, qx, qy, qz]."""
        if self._fallback:
            return torch.stack([o.pose.raw_pose for o in self.objects], dim=1)
        if self.gpu:
            if self._index is None:
                self._index = torch.stack([o._body_data_index for o in self.objects], dim=1)  # (B, N)
            data = self.scene.px.cuda_rigid_body_data.torch()
            return data[self._index, :7]
        return torch.from_numpy(self._read_cpu())[None].to(self.scene.device)

    def _read_cpu(self) -> np.ndarray:
        if self._packed is None:
            self._packed = self._locate() or False
        if self._packed is False:  # (not all in one sub-scene, or a layout not the expected one)
            return self._read_each()
        sub_scene, count, rows = self._packed
        buf = sub_scene.pack_poses()
        if len(buf) != 28 * count:  # an entity added or removed since: find the rows again
            self._packed = None
            return self._read_cpu()
        return _unpack(buf, count, rows)

    def _locate(self):
        """The packed rows of our objects, or None where they are not all in one sub-scene or the
        packed layout is not the one expected (checked against the objects' own poses once)."""
        entities = [_entity(o) for o in self.objects]
        sub_scene = entities[0].scene if entities else None
        if sub_scene is None or any(e.scene is not sub_scene for e in entities):
            return None
        order = {id(e): i for i, e in enumerate(sub_scene.entities)}
        if any(id(e) not in order for e in entities):
            return None
        count = len(order)
        rows = np.array([order[id(e)] for e in entities])[:, None]
        rows = (rows, _PACKED_TO_OURS[None])  # (N, 1), (1, 7): each object's row, reordered to ours
        buf = sub_scene.pack_poses()
        if len(buf) != 28 * count or not np.array_equal(_unpack(buf, count, rows), self._read_each()):
            return None
        return sub_scene, count, rows

    def _read_each(self) -> np.ndarray:
        """Every object's pose read from its own SAPIEN handle (links: the PhysX link's pose)."""
        if self._index is None:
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
        return out
