"""The point cloud without rendering (``pointcloud_source="mesh"``, :mod:`dexsingrasp_ms.envs.mesh_cloud`).

Its agreement with the rendered cloud, measured by ``python research/mesh_cloud_agreement.py --tasks D8 R8 Irregular
--scenes 20 --student`` (20 train-split scenes per task, each after 40 seeded random actions; the raw clouds inside
the crop without table and robot; the processed 1024-point clouds of the student):

============  ==================  ==================  =========  ==========================
task          render -> mesh p90  mesh -> render p90  Chamfer    target share render / mesh
============  ==================  ==================  =========  ==========================
D-8           4.9 mm              6.2 mm              6.3 mm     7.2 / 6.8 %
R-8           4.9 mm              6.2 mm              6.7 mm     6.3 / 5.8 %
Irregular     5.9 mm              6.2 mm              5.5 mm     6.5 / 7.9 %
============  ==================  ==================  =========  ==========================

("render -> mesh": how far a rendered point lies from the nearest mesh-source point, what the mesh source misses;
"mesh -> render": what it adds; the worst scene's Chamfer: 6.5 / 7.3 / 6.1 mm.) The bounds below follow from the
method, not from one machine's run: a rendered surface point is within half a sample diagonal (7 mm spacing:
5 mm) of a sample of its face, except near occluding edges, where a depth-buffer cell (3 x 3 pixels, about 1 cm)
mixes two surfaces; a kept sample lies within the depth its cell's nearest surface spans there (5 mm plus the
face's slope across the cell: more for faces seen at a grazing angle, which the gaps between pieces show); two
independent 1024-point samplings of the same surfaces at 1 cm voxels differ by about half a voxel (Chamfer ~5 mm).
Lavapipe's small differences between CPU models move none of these by more than a pixel's footprint (3 mm).
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

import dexsingrasp_ms  # noqa: F401
from dexsingrasp_ms import scene_config as sc
from dexsingrasp_ms.envs import mesh_cloud as mc
from dexsingrasp_ms.envs.pointcloud import CropBox, crop_mask, process_pointcloud


def test_box_samples_cover_every_face_on_a_grid():
    pts, nrm, face = mc.box_samples((0.02, 0.03, 0.01), 0.005)
    half = np.array([0.02, 0.03, 0.01])
    assert np.allclose(np.abs(pts[np.arange(len(pts)), np.abs(nrm).argmax(1)]), half[np.abs(nrm).argmax(1)])
    assert np.array_equal(pts, mc.box_samples((0.02, 0.03, 0.01), 0.005)[0])  # seeded: the same samples
    assert (np.abs(pts) <= half + 1e-12).all()
    assert sorted(set(face.tolist())) == [0, 1, 2, 3, 4, 5]
    # the x = +half face: one sample in each of 12 x 4 cells of 5 x 5 mm (0.06 x 0.02 m)
    plus_x = face == 1
    assert plus_x.sum() == 12 * 4 and np.allclose(nrm[plus_x], [1, 0, 0])


def _camera(**kw):
    # at x = -0.5 looking along +x (SAPIEN's camera frame: x forward), 64 x 48 pixels
    return mc.PinholeCamera((-0.5, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), 64, 48, 1.0, 0.01, 2.0, **kw)


def _cloud(boxes, cams, spacing=0.004):
    samples = [[mc.box_samples(h, spacing) for h in boxes]]
    k = len(boxes)
    return mc.MeshCloud(samples, torch.arange(k)[None] + 10, torch.zeros(1, k, 3, dtype=torch.uint8), cams, "cpu")


def _pose(x, y=0.0, z=0.0, yaw=0.0):
    return [x, y, z, math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def test_a_box_behind_another_is_hidden_and_back_faces_are_never_seen():
    """Two equal cubes on the camera's axis: only the near cube's face towards the camera is in the cloud; moved
    aside, the far cube's front face appears too. No sample of a face turned away is ever kept."""
    cloud = _cloud([(0.03, 0.03, 0.03)] * 2, [_camera()])
    out = cloud.render(torch.tensor([[_pose(0.0), _pose(0.2)]]))
    xyz, seg = out["xyzw"][0, :, :3], out["segmentation"][0, :, 0]
    assert len(xyz) and (seg == 10).all()
    assert torch.allclose(xyz[:, 0], torch.full_like(xyz[:, 0], -0.03))  # the near face only
    out = cloud.render(torch.tensor([[_pose(0.0, y=0.1), _pose(0.2, y=-0.1)]]))
    seg = out["segmentation"][0, :, 0]
    assert (seg == 10).any() and (seg == 11).any()
    faces_x = out["xyzw"][0, :, 0]
    assert not torch.isclose(faces_x, torch.tensor(0.03)).any() and not torch.isclose(faces_x, torch.tensor(0.23)).any()


def test_several_envs_give_the_one_env_clouds():
    """The batched path (every sample, masked) and the one-env path (only the facing faces' samples) keep the same
    samples, in the same order."""
    cams = [_camera(), mc.PinholeCamera((0.5, 0.05, 0.1), (0.0, 0.0, 0.0, 1.0), 64, 48, 1.0, 0.01, 2.0)]
    cloud = _cloud([(0.03, 0.03, 0.03), (0.02, 0.05, 0.03), (0.01, 0.01, 0.04)], cams)
    poses = torch.tensor([[_pose(0.0), _pose(0.1, 0.08, yaw=0.4), _pose(-0.1, -0.05, 0.02, yaw=-1.0)],
                          [_pose(0.02, 0.01), _pose(0.12, 0.0, yaw=1.2), _pose(-0.15, 0.05)]])  # fmt: skip
    both = cloud.render(poses)
    for e in range(2):
        one = cloud.render(poses[e : e + 1])
        kept = both["xyzw"][e, :, 3] > 0.5
        assert torch.equal(both["xyzw"][e][kept], one["xyzw"][0])
        assert torch.equal(both["segmentation"][e][kept], one["segmentation"][0])


def test_the_env_option_and_its_bad_value():
    with pytest.raises(ValueError, match="pointcloud_source must be 'render' or 'mesh', got 'raytrace'"):
        gym.make("DexSinGrasp-D4", obs_mode="pointcloud", pointcloud_source="raytrace")


def test_the_mesh_source_needs_no_renderer_and_gives_the_same_observation_keys():
    env = gym.make("DexSinGrasp-D8", obs_mode="pointcloud", pointcloud_source="mesh", render_backend="none")
    try:
        obs, _ = env.reset(seed=4)
        again, _ = env.reset(seed=4)
        assert env.unwrapped._sensors == {} or len(env.unwrapped._sensors) == 0  # no camera is rendered
        pc = obs["pointcloud"]
        assert pc["xyzw"].shape == (1, 1024, 4) and pc["rgb"].shape == (1, 1024, 3)
        assert pc["segmentation"].shape == (1, 1024, 1) and bool((pc["xyzw"][..., 3] == 1).all())
        assert all(torch.equal(pc[k], again["pointcloud"][k]) for k in pc)  # the same scene, the same cloud
    finally:
        env.close()
    sparse = gym.make("DexSinGrasp-SO", obs_mode="pointcloud", pointcloud_source="mesh", render_backend="none")
    try:  # the target alone: fewer samples in view than points asked for, still exactly 1024 points
        pc = sparse.reset(seed=0)[0]["pointcloud"]
        assert pc["xyzw"].shape == (1, 1024, 4) and bool((pc["xyzw"][..., 3] == 1).all())
    finally:
        sparse.close()


@pytest.mark.parametrize("task", ["D8", "R8"])
def test_the_mesh_source_agrees_with_the_rendered_cloud(task):
    """One scene per task, the student's view (no robot): the bounds of the module docstring."""
    env = gym.make(f"DexSinGrasp-{task}", obs_mode="pointcloud", render_backend="cpu")
    try:
        u = env.unwrapped
        env.reset(seed=2)
        gen = torch.Generator().manual_seed(2)
        for _ in range(40):
            env.step(torch.rand(1, 22, generator=gen) * 2 - 1)
        from mani_skill.envs.utils.observations import sensor_data_to_pointcloud

        raw = sensor_data_to_pointcloud(u._get_obs_with_sensor_data(u.get_info()), u._sensors)["pointcloud"]
        mesh = u.mesh_pointcloud()
        robot = torch.cat([link.per_scene_id.reshape(-1) for link in u.agent.robot.links]).long()
        ids = torch.unique(torch.cat([u._exclude_seg_ids.long(), robot]))

        def kept(pcd):
            xyz = pcd["xyzw"][0, :, :3]
            ok = (pcd["xyzw"][0, :, 3] > 0.5) & ~torch.isin(pcd["segmentation"][0, :, 0].long(), ids)
            return xyz[ok & crop_mask(xyz[None], CropBox(), sc.TABLE_HEIGHT)[0]]

        d = torch.cdist(kept(raw), kept(mesh))
        assert d.min(1).values.quantile(0.9) < 0.010  # what the mesh source misses: within a cell
        assert d.min(0).values.quantile(0.9) < 0.010  # what it adds: within its cell's surface span
        a = process_pointcloud(raw, 1024, CropBox(), sc.TABLE_HEIGHT, ids)["xyzw"][0, :, :3]
        b = process_pointcloud(mesh, 1024, CropBox(), sc.TABLE_HEIGHT, ids)["xyzw"][0, :, :3]
        dd = torch.cdist(a, b)
        assert 0.5 * (dd.min(1).values.mean() + dd.min(0).values.mean()) < 0.009  # about half a 1 cm voxel
    finally:
        env.close()


def test_the_steps_body_reads_give_the_cloud_a_fresh_read_gives():
    """The observation's cloud takes the step's body poses (``read_bodies``) instead of reading them again."""
    env = gym.make("DexSinGrasp-D8", obs_mode="pointcloud", pointcloud_source="mesh", render_backend="none")
    try:
        env.reset(seed=2)
        u = env.unwrapped
        gen = torch.Generator().manual_seed(0)
        for _ in range(5):
            env.step(torch.rand(1, *env.action_space.shape[-1:], generator=gen) * 2 - 1)
        assert u._mesh_cloud[3] is not None  # the floating hand: every cloud body is read by read_bodies
        from_reads, fresh = u.mesh_pointcloud(u.read_bodies()), u.mesh_pointcloud()
        assert all(torch.equal(from_reads[k], fresh[k]) for k in fresh)
    finally:
        env.close()


def test_thin_valid_picks_evenly_spaced_valid_entries_of_every_row():
    from dexsingrasp_ms.envs.pointcloud import thin_valid

    def reference(valid, m):  # the valid entries in order, then m evenly spaced ranks among them
        out = []
        for row in valid:
            idx = row.nonzero()[:, 0].tolist() or [0]
            out.append([idx[(i * len(idx)) // min(m, len(row))] for i in range(min(m, len(row)))])
        return torch.tensor(out)

    gen = torch.Generator().manual_seed(0)
    for b, n, m, p in [(1, 500, 128, 0.6), (3, 200, 64, 0.1), (4, 50, 128, 0.5), (2, 300, 32, 0.0), (2, 40, 8, 1.0)]:
        valid = torch.rand(b, n, generator=gen) < p
        assert torch.equal(thin_valid(valid, m), reference(valid, m)), (b, n, m, p)


def test_crop_mask_is_the_box_above_the_table_for_any_leading_shape():
    box, top = CropBox(), 0.5
    gen = torch.Generator().manual_seed(1)
    xyz = (torch.rand(2, 3, 400, 3, generator=gen) - 0.5) * torch.tensor([0.7, 0.7, 1.2]) + torch.tensor([0, 0, top])
    x, y, z = xyz.unbind(-1)
    inside = (x >= box.x[0]) & (x <= box.x[1]) & (y >= box.y[0]) & (y <= box.y[1])
    inside &= (z - top >= box.z[0]) & (z - top <= box.z[1])
    assert 0 < int(inside.sum()) < inside.numel()
    assert torch.equal(crop_mask(xyz, box, top), inside)
    assert torch.equal(crop_mask(xyz[0, 0], box, top), inside[0, 0])
