"""Point clouds without rendering: the cameras' view computed in batched torch from the bodies' collision shapes.

The rendered cloud (ManiSkill's ``obs_mode="pointcloud"``) rasterises the scene in each camera and back-projects
every pixel. This source gives the same kind of cloud without a renderer, the way the original method makes its
clouds from the known meshes at the simulated poses:

1. once per scene build, every body's collision shapes (boxes, convex meshes) are covered with surface samples in
   the body's frame, each with its outward normal, at a spacing finer than a camera pixel's footprint
   (:func:`shape_samples`);
2. at each observation the samples are moved to the bodies' current poses (one batched gather and rotation);
3. per camera, samples that face the camera are projected with its pinhole model (ManiSkill's: square pixels,
   vertical ``fov``, pixel centres at ``+0.5``) and a depth test keeps, per pixel, the nearest one
   (:meth:`MeshCloud.render`): one point per covered pixel, in the cameras' pixel order, as the renderer gives.

The result has the rendered cloud's layout (``xyzw`` (B, C * H * W, 4), ``rgb``, ``segmentation``), so the same
crop, table removal and sampling (:func:`~dexsingrasp_ms.envs.pointcloud.process_pointcloud`) follow. What differs:
points lie on the collision shapes (the hand's boxes, not its visual meshes) at the samples' positions (within
about half a sample spacing of the pixel's ray), and the table and the shelf under it are not drawn (the cloud
drops them anyway). Pure torch, no loop over envs; the same poses give the same cloud.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

#: spacing of the surface samples of the clutter (m): finer than the cloud's 1 cm voxels and than a depth-buffer
#: cell (3 x 3 pixels of 160 x 120: 10 mm at 0.3 m), so that each covered cell holds a sample of its nearest face
SAMPLE_SPACING = 0.007
#: the robot links' spacing: their points mostly occlude (a student's cloud leaves them out)
LINK_SPACING = 0.01


@dataclass(frozen=True)
class PinholeCamera:
    """A camera as ManiSkill models it: pose (world, SAPIEN's frame: x forward, y left, z up), image size and
    vertical field of view (rad), clipping planes."""

    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]
    """wxyz"""
    width: int
    height: int
    fov: float
    near: float
    far: float

    def rotation(self) -> np.ndarray:
        """(3, 3) camera-to-world rotation."""
        return _quat_to_matrix(torch.tensor(self.quaternion, dtype=torch.float64)).numpy()

    @property
    def focal(self) -> float:
        return (self.height / 2) / math.tan(self.fov / 2)


def box_samples(half_size, spacing: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Samples on each face of a box of half sizes ``half_size``, one in each cell of a grid at most ``spacing``
    wide, placed at random within its cell (stratified: even cover without a regular grid's aliasing against the
    cloud's voxels; deterministic for a ``seed``): points (P, 3), outward normals (P, 3) in the box's frame and
    each one's face (P,) (0..5), face by face."""
    half = np.asarray(half_size, dtype=np.float64)
    rng = np.random.default_rng(seed)
    pts, nrm, face = [], [], []
    for axis in range(3):
        a, b = [i for i in range(3) if i != axis]
        na, nb = (max(1, math.ceil(2 * half[i] / spacing)) for i in (a, b))
        ga, gb = np.meshgrid(np.arange(na), np.arange(nb), indexing="ij")
        for sign in (-1.0, 1.0):
            p = np.zeros((na * nb, 3))
            p[:, a] = (ga.ravel() + rng.random(na * nb)) / na * 2 * half[a] - half[a]
            p[:, b] = (gb.ravel() + rng.random(na * nb)) / nb * 2 * half[b] - half[b]
            p[:, axis] = sign * half[axis]
            n = np.zeros_like(p)
            n[:, axis] = sign
            face.append(np.full(len(p), len(pts)))
            pts.append(p)
            nrm.append(n)
    return np.concatenate(pts), np.concatenate(nrm), np.concatenate(face)


def mesh_samples(vertices, triangles, spacing: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Samples on a closed triangle mesh, about one per ``spacing ** 2`` of area (stratified: each triangle gets
    its share, at least one), with the triangles' normals oriented away from the mesh's centroid (convex
    pieces), and each sample's triangle (P,), triangle by triangle. Deterministic for a ``seed``."""
    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.int64)
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    cross = np.cross(b - a, c - a)
    area = 0.5 * np.linalg.norm(cross, axis=1)
    keep = area > 1e-12
    a, b, c, cross, area = a[keep], b[keep], c[keep], cross[keep], area[keep]
    normal = cross / (2 * area[:, None])
    outward = np.sign(((a + b + c) / 3 - v.mean(0)) * normal).sum(1)
    normal = normal * np.where(outward < 0, -1.0, 1.0)[:, None]
    counts = np.maximum(1, np.ceil(area / spacing**2)).astype(np.int64)
    rng = np.random.default_rng(seed)
    tri = np.repeat(np.arange(len(area)), counts)
    r1, r2 = rng.random(len(tri)), rng.random(len(tri))
    flip = r1 + r2 > 1
    r1, r2 = np.where(flip, 1 - r1, r1), np.where(flip, 1 - r2, r2)
    p = a[tri] + r1[:, None] * (b[tri] - a[tri]) + r2[:, None] * (c[tri] - a[tri])
    return p, normal[tri], tri


def shape_samples(body, spacing: float = SAMPLE_SPACING) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Surface samples (P, 3), normals (P, 3) and face numbers (P,) (0.., face by face) of every collision shape
    of one PhysX body (a rigid body or an articulation link component), in the body's frame. Boxes and convex
    meshes; other shapes raise."""
    pts, nrm, faces = [], [], []
    for i, shape in enumerate(body.get_collision_shapes()):
        kind = type(shape).__name__
        if kind == "PhysxCollisionShapeBox":
            p, n, f = box_samples(shape.half_size, spacing, i)
        elif kind == "PhysxCollisionShapeConvexMesh":
            p, n, f = mesh_samples(np.asarray(shape.vertices) * np.asarray(shape.scale), shape.triangles, spacing, i)
        else:
            raise ValueError(f"the mesh point-cloud source handles box and convex-mesh shapes, not {kind}")
        m = shape.local_pose.to_transformation_matrix()
        pts.append(p @ m[:3, :3].T + m[:3, 3])
        nrm.append(n @ m[:3, :3].T)
        faces.append(f + (faces[-1].max() + 1 if faces else 0))
    if not pts:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
    return np.concatenate(pts), np.concatenate(nrm), np.concatenate(faces)


def _quat_matrix_table() -> tuple[torch.Tensor, torch.Tensor]:
    """(16, 9) and (9,): a rotation matrix's entries as linear combinations of a unit quaternion's products."""
    a, c = torch.zeros(16, 9), torch.zeros(9)
    w, x, y, z = range(4)
    terms = {  # entry -> [(sign, i, j)] of 2 q_i q_j, plus 1 on the diagonal
        0: [(-1, y, y), (-1, z, z)], 1: [(1, x, y), (-1, w, z)], 2: [(1, x, z), (1, w, y)],
        3: [(1, x, y), (1, w, z)], 4: [(-1, x, x), (-1, z, z)], 5: [(1, y, z), (-1, w, x)],
        6: [(1, x, z), (-1, w, y)], 7: [(1, y, z), (1, w, x)], 8: [(-1, x, x), (-1, y, y)],
    }  # fmt: skip
    for entry, parts in terms.items():
        for sign, i, j in parts:
            a[4 * i + j, entry] += 2 * sign
    c[[0, 4, 8]] = 1.0
    return a, c


_QUAT_TABLE = _quat_matrix_table()


def _quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """(..., 4) unit quaternions wxyz -> (..., 3, 3) rotation matrices (three tensor operations)."""
    a, c = (t.to(q.device, q.dtype) for t in _QUAT_TABLE)
    products = (q[..., :, None] * q[..., None, :]).reshape(*q.shape[:-1], 16)
    return (products @ a + c).reshape(*q.shape[:-1], 3, 3)


class MeshCloud:
    """The cameras' view of a fixed set of bodies, from their surface samples.

    ``samples[e][k]`` are body ``k``'s (points, normals, faces) in sub-scene ``e`` (bodies may differ between
    sub-scenes, as the irregular pieces do); ``seg_ids`` (B, K) their segmentation ids, ``colors`` (B or 1, K, 3)
    uint8 their colours. :meth:`render` takes the bodies' poses (B, K, 7).

    A sample is seen by a camera when its face (a box side, a hull triangle: planar) faces the camera and it lies
    near the nearest sample in its cell of the camera's depth buffer (cells of ``cell`` x ``cell`` pixels;
    :meth:`_seen`). One env (the CPU simulator's) projects only the samples of faces some camera faces;
    several envs test every sample and mask it; the clouds are the same."""

    def __init__(self, samples, seg_ids: torch.Tensor, colors: torch.Tensor, cameras: list[PinholeCamera], device,
                 cell: int = 3, tolerance: float = 0.005):  # fmt: skip
        self.device = torch.device(device)
        self.cameras = list(cameras)
        self.cell, self.tolerance = int(cell), float(tolerance)
        shared = all(_same(samples[0], s) for s in samples[1:])
        per_env = samples[:1] if shared else samples
        tables = [_flatten(env) for env in per_env]
        n = max(len(t["local"]) for t in tables)
        nf = max(len(t["face_count"]) for t in tables)
        f32 = dict(dtype=torch.float32, device=self.device)

        def stack(key, size, fill=0, **kw):
            out = []
            for t in tables:
                x = t[key]
                pad = np.full((size - len(x), *x.shape[1:]), fill, dtype=x.dtype)
                out.append(np.concatenate([x, pad]))
            return torch.as_tensor(np.stack(out), **kw)

        # (E, 3, P), E = 1 when every sub-scene is the same: one row per coordinate, so that the per-sample
        # arithmetic runs on contiguous rows
        self.local = stack("local", n, **f32).transpose(1, 2).contiguous()
        self.body = stack("body", n, device=self.device)
        self.valid = stack("valid", n, False, device=self.device)
        self.face = stack("face", n, device=self.device)  # each sample's face (E, P)
        self.face_body = stack("face_body", nf, device=self.device)  # (E, F)
        self.face_point = stack("face_point", nf, **f32)  # a point of each face (E, F, 3), body frame
        self.face_normal = stack("face_normal", nf, **f32)
        self.face_count = stack("face_count", nf, device=self.device)  # 0 for padding
        self.seg_ids = seg_ids.to(self.device)
        self.colors = colors.to(self.device)
        if len({(c.width, c.height, c.fov, c.near, c.far) for c in cameras}) != 1:
            raise ValueError("the mesh point-cloud source needs cameras of one image size, field of view and range")
        self._cam_p = torch.stack([torch.as_tensor(c.position, **f32) for c in cameras])  # (C, 3)
        cam_r = torch.stack([torch.as_tensor(c.rotation(), **f32) for c in cameras])  # (C, 3, 3) camera-to-world
        # world -> every camera's frame as one (C * 3, 3) matrix and offset: loc = R^T world - R^T p
        self._cam_rt = cam_r.transpose(1, 2).reshape(-1, 3).contiguous()
        self._cam_off = -(cam_r.transpose(1, 2) @ self._cam_p[..., None]).reshape(-1, 1)
        # each camera's depth buffer: cells of cell x cell pixels, the cameras' buffers one after another
        cam = self.cameras[0]
        self._cols, self._rows = -(-cam.width // self.cell), -(-cam.height // self.cell)
        self._cell_offsets = torch.arange(len(cameras), device=self.device)[:, None] * (self._rows * self._cols)

    @torch.no_grad()
    def render(self, poses: torch.Tensor, active: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """The samples some camera sees, world frame: ``xyzw`` (B, N, 4) (w = 1 for a seen sample), ``rgb``
        (B, N, 3) uint8, ``segmentation`` (B, N, 1) int16, in sample order. One env: N is the number of seen
        samples; several: N is every sample, the unseen ones zero with w = 0. ``active`` (B, K) bool leaves bodies
        out (e.g. pieces parked out of view)."""
        b = poses.shape[0]
        poses = poses.to(self.device, torch.float32)
        live = torch.ones(b, poses.shape[1], dtype=torch.bool, device=self.device) if active is None else active
        rot, pos = _quat_to_matrix(poses[..., 3:]), poses[..., :3]
        facing, face_tan = self._facing(rot, pos, live)  # (B, C, F): facing the camera, tan of the view's incidence
        single = b == 1 and self.local.shape[0] == 1
        if single:  # only the samples of faces some camera faces (in sample order)
            sel = facing[0].any(0)[self.face[0]].nonzero()[:, 0][None]
        else:
            sel = torch.arange(self.local.shape[2], device=self.device).expand(b, -1)
        face = torch.gather(self.face.expand(b, -1), 1, sel)
        body = torch.gather(self.body.expand(b, -1), 1, sel)
        local = torch.gather(self.local.expand(b, -1, -1), 2, sel[:, None].expand(-1, 3, -1))
        world = _to_world(rot, pos, body, local)  # (B, 3, n)
        per_cam = face[:, None].expand(-1, len(self.cameras), -1)
        candidate = torch.gather(facing, 2, per_cam)  # (B, C, n)
        if not single:
            candidate &= self.valid[:, None]
        seen = self._seen(world, torch.gather(face_tan, 2, per_cam), candidate)
        if single:  # the seen samples only (so every kept sample is seen: nothing to zero)
            keep = seen[0].nonzero()[:, 0]
            world, body = world[..., keep], body[:, keep]
        colour = torch.gather(self.colors.expand(b, -1, -1), 1, body[..., None].expand(-1, -1, 3))
        seg = torch.gather(self.seg_ids.expand(b, -1), 1, body)
        if single:
            xyz = world.transpose(1, 2)
            return dict(
                xyzw=torch.cat([xyz, xyz.new_ones(*xyz.shape[:2], 1)], -1),
                rgb=colour.to(torch.uint8),
                segmentation=seg[..., None].to(torch.int16),
            )
        return dict(
            xyzw=torch.cat([world.transpose(1, 2) * seen[..., None], seen[..., None].float()], -1),
            rgb=(colour * seen[..., None]).to(torch.uint8),
            segmentation=(seg * seen)[..., None].to(torch.int16),
        )

    def _facing(self, rot: torch.Tensor, pos: torch.Tensor, live: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, C, F) the faces of live bodies that face each camera, and the tangent of the angle between each
        face's normal and the camera's ray to it (clamped at 10: a grazing face). Computed in the bodies' own
        frames (each camera's position moved into every body's frame), so the faces never move."""
        b = pos.shape[0]
        rel = self._cam_p[None, :, None] - pos[:, None]  # (B, C, K, 3): camera minus body origin, world axes
        eye = (rel[..., :, None] * rot[:, None]).sum(-2)  # R^T rel: the cameras in the bodies' frames
        fb = self.face_body.expand(b, -1)
        eye = torch.gather(eye, 2, fb[:, None, :, None].expand(-1, len(self.cameras), -1, 3))  # (B, C, F, 3)
        ray = eye - self.face_point[:, None]
        cos = (self.face_normal[:, None] * ray).sum(-1) / torch.linalg.vector_norm(ray, dim=-1).clamp(min=1e-6)
        on = (self.face_count > 0) & torch.gather(live, 1, fb)
        c = cos.abs().clamp(min=0.1)
        return on[:, None] & (cos > 0), (1 - c * c).sqrt() / c

    def _seen(self, world: torch.Tensor, tan: torch.Tensor, candidate: torch.Tensor) -> torch.Tensor:
        """(B, n) samples of ``world`` (B, 3, n) (on faces at incidence tangents ``tan`` (B, C, n)) that some
        camera sees:
        among its ``candidate`` (B, C, n), in its image and within the depth the nearest surface of their cell of
        its depth buffer spans there: ``tolerance`` plus the depth its face's slope spans across a cell (a face seen
        at a grazing angle spans centimetres of depth in one cell). The cameras share one image size and field of
        view (checked at construction), so all of them run as one batch."""
        cam = self.cameras[0]
        b, _, n = world.shape
        c = len(self.cameras)
        loc = (torch.matmul(self._cam_rt, world) + self._cam_off).reshape(b, c, 3, n)  # x fwd, y left, z up
        depth, left, up = loc.unbind(2)  # (B, C, n)
        scale = cam.focal / depth.clamp(min=1e-6)
        slope = (self.cell / cam.focal) * depth * tan  # the depth one cell spans on the face
        u = cam.width / 2 - left * scale
        v = cam.height / 2 - up * scale
        ok = candidate & (depth > cam.near)
        for bound in (depth < cam.far, u >= 0, u < cam.width, v >= 0, v < cam.height):
            ok &= bound
        cols, rows = self._cols, self._rows
        cells = (v.clamp(0, cam.height - 1) / self.cell).long() * cols + (u.clamp(0, cam.width - 1) / self.cell).long()
        cells = (cells + self._cell_offsets).reshape(b, c * n)  # one depth buffer per camera
        depth_ok = torch.where(ok, depth, math.inf).reshape(b, c * n)
        reach = depth_ok + (slope + self.tolerance).reshape(b, c * n)
        # a cell shows what lies within the depth its nearest surface spans there
        limit = torch.full((b, c * rows * cols), math.inf, device=self.device)
        limit = limit.scatter_reduce(1, cells, reach, "amin", include_self=True)
        near = ok.reshape(b, c * n) & (depth_ok <= torch.gather(limit, 1, cells))
        return near.reshape(b, c, n).any(1)


def _to_world(rot: torch.Tensor, pos: torch.Tensor, body: torch.Tensor, local: torch.Tensor) -> torch.Tensor:
    """(B, 3, n) world positions of body-frame points ``local`` (B, 3, n) of bodies ``body`` (B, n), for body
    rotations ``rot`` (B, K, 3, 3) and positions ``pos`` (B, K, 3). One row per coordinate, one gather each for
    the rotations and the positions."""
    b, k = pos.shape[:2]
    idx = body[:, None]
    r = torch.gather(rot.reshape(b, k, 9).transpose(1, 2).contiguous(), 2, idx.expand(-1, 9, -1)).unbind(1)
    p = torch.gather(pos.transpose(1, 2), 2, idx.expand(-1, 3, -1))  # (B, 3, n)
    x, y, z = local.unbind(1)
    return p + torch.stack(
        [r[0] * x + r[1] * y + r[2] * z, r[3] * x + r[4] * y + r[5] * z, r[6] * x + r[7] * y + r[8] * z], 1
    )


def _flatten(env) -> dict[str, np.ndarray]:
    """One sub-scene's bodies' samples as flat tables: samples ordered body by body, face by face."""
    local, body, face, fb, fp, fn, fc = [], [], [], [], [], [], []
    start, nfaces = 0, 0
    for k, (p, n, f) in enumerate(env):
        if not len(p):
            continue
        change = np.flatnonzero(np.diff(f, prepend=f[0] - 1))  # where each face's run starts
        counts = np.diff(np.append(change, len(f)))
        local.append(p)
        body.append(np.full(len(p), k))
        face.append(np.repeat(np.arange(nfaces, nfaces + len(change)), counts))
        fb.append(np.full(len(change), k))
        fp.append(p[change])
        fn.append(n[change])
        fc.append(counts)
        start += len(p)
        nfaces += len(change)
    cat = np.concatenate
    return dict(local=cat(local), body=cat(body), valid=np.ones(start, dtype=bool), face=cat(face),
                face_body=cat(fb), face_point=cat(fp), face_normal=cat(fn), face_count=cat(fc))  # fmt: skip


def _same(a, b) -> bool:
    return len(a) == len(b) and all(
        all(x.shape == y.shape and np.array_equal(x, y) for x, y in zip(sa, sb, strict=True))
        for sa, sb in zip(a, b, strict=True)
    )
