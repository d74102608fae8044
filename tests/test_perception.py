"""Real-robot point-cloud pipeline (dexsingrasp_ms.perception) on synthetic data and on our env cameras."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

import dexsingrasp_ms  # noqa: F401  (registers the envs)
from dexsingrasp_ms.envs.dexsingrasp_env import CUBE_HALF
from dexsingrasp_ms.envs.pointcloud import crop_mask
from dexsingrasp_ms.geometry import box_surface_points, min_distances, quat_apply
from dexsingrasp_ms.perception import (
    MANISKILL_DEPTH_SCALE,
    CropBox,
    backproject,
    cam2world_gl_to_cv,
    extrinsic_cv_to_cam2world,
    frames_from_maniskill,
    fuse_rgbd,
    icp,
    process_rgbd,
    remove_points_in_boxes,
    rotation_angle,
    voxel_downsample,
)
from dexsingrasp_ms.scene_config import TABLE_HEIGHT

SEED = 0
ZERO_STEPS = 3


def rotation(axis, angle: float) -> torch.Tensor:
    a = torch.as_tensor(axis, dtype=torch.float64)
    a = a / a.norm()
    k = torch.zeros(3, 3, dtype=torch.float64)
    k[0, 1], k[0, 2], k[1, 2] = -a[2], a[1], -a[0]
    k = k - k.T
    return torch.eye(3, dtype=torch.float64) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def rigid(axis, angle_deg: float, translation) -> torch.Tensor:
    t = torch.eye(4, dtype=torch.float64)
    t[:3, :3] = rotation(axis, math.radians(angle_deg))
    t[:3, 3] = torch.as_tensor(translation, dtype=torch.float64)
    return t


def chamfer(a: torch.Tensor, b: torch.Tensor) -> float:
    """Symmetric Chamfer distance: mean of both directions' mean nearest-neighbour distances (metres)."""
    a, b = a.float()[None], b.float()[None]
    return 0.5 * float(min_distances(a, b).mean() + min_distances(b, a).mean())


# ----------------------------------------------------------------------------------- synthetic
K = torch.tensor([[100.0, 0.0, 31.5], [0.0, 110.0, 23.5], [0.0, 0.0, 1.0]], dtype=torch.float64)
H, W = 48, 64


def plane_depth(c2w: torch.Tensor, normal, offset: float, pixel_offset: float = 0.0) -> torch.Tensor:
    """Depth image (z in the camera frame) of the world plane n.x = offset seen by an OpenCV camera."""
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    rays = torch.stack([(u + pixel_offset - K[0, 2]) / K[0, 0], (v + pixel_offset - K[1, 2]) / K[1, 1]], -1)
    rays = torch.cat([rays, torch.ones(H, W, 1, dtype=torch.float64)], -1)  # camera rays with z = 1
    n = torch.as_tensor(normal, dtype=torch.float64)
    n_cam = c2w[:3, :3].T @ n
    # point = c + z * R ray  on the plane:  n.c + z n_cam.ray = offset
    return (offset - n @ c2w[:3, 3]) / (rays @ n_cam)


def test_backproject_plane_is_exact():
    # camera 0.5 m above the world origin looking straight down (OpenCV: z forward = world -z)
    c2w = torch.eye(4, dtype=torch.float64)
    c2w[:3, :3] = torch.tensor([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]], dtype=torch.float64)
    c2w[:3, 3] = torch.tensor([0.1, -0.2, 0.5], dtype=torch.float64)
    depth = torch.full((H, W), 0.5, dtype=torch.float64)
    depth[0, 0] = 0.0  # no return
    depth[1, 2] = float("nan")
    depth[2, 3] = float("inf")
    depth[3, 4] = 0.9  # beyond max_depth
    pts, pix = backproject(depth, K, c2w, max_depth=0.8, return_pixels=True)
    assert pts.shape == (H * W - 4, 3) and pts.dtype == torch.float64
    u, v = pix % W, pix // W
    expected = torch.stack([0.1 + 0.5 * (u - K[0, 2]) / K[0, 0], -0.2 - 0.5 * (v - K[1, 2]) / K[1, 1]], -1)
    torch.testing.assert_close(pts[:, :2], expected.double(), atol=1e-12, rtol=0)
    torch.testing.assert_close(pts[:, 2], torch.zeros(len(pts), dtype=torch.float64), atol=1e-12, rtol=0)
    # the principal point's ray hits the point straight below the camera
    centre = backproject(np.full((1, 1), 0.5), [[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1]], c2w)
    torch.testing.assert_close(centre[0], torch.tensor([0.1, -0.2, 0.0], dtype=torch.float64))

    # a tilted camera and a tilted plane, depth in int16 millimetres, half-pixel centres (SAPIEN style)
    c2w = torch.eye(4, dtype=torch.float64)
    c2w[:3, :3] = rotation([0.2, 1.0, 0.1], 2.6)
    c2w[:3, 3] = torch.tensor([0.05, 0.02, 0.6], dtype=torch.float64)
    normal, offset = torch.tensor([0.1, -0.2, 1.0], dtype=torch.float64), 0.03
    normal = normal / normal.norm()
    depth = plane_depth(c2w, normal, offset, pixel_offset=0.5)
    assert bool((depth > 0.2).all())
    pts = backproject(depth, K, c2w, pixel_offset=0.5)
    torch.testing.assert_close(pts @ normal, torch.full((H * W,), offset, dtype=torch.float64), atol=1e-12, rtol=0)
    mm = torch.round(depth * 1000).to(torch.int16)[..., None]  # (H, W, 1) like ManiSkill
    pts_mm = backproject(mm, K, c2w, depth_scale=MANISKILL_DEPTH_SCALE, pixel_offset=0.5)
    assert float((pts_mm @ normal - offset).abs().max()) < 1e-3


def test_process_rgbd_small_and_empty_scenes():
    """Few valid points are repeated up to num_points; an empty crop gives all-zero points."""
    c2w = torch.eye(4, dtype=torch.float64)
    c2w[:3, :3] = torch.tensor([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]], dtype=torch.float64)
    c2w[:3, 3] = torch.tensor([0.0, 0.0, 0.5], dtype=torch.float64)
    depth = torch.zeros(H, W, dtype=torch.float64)
    depth[20:25, 30:32] = 0.45  # ten points 5 cm above the table
    frame = dict(depth=depth, intrinsic=K, cam2world=c2w)
    res = fuse_rgbd([frame, frame], num_points=64)
    assert res.points.shape == (64, 3) and res.num_candidates == 20
    assert len(torch.unique(res.points, dim=0)) == 10
    torch.testing.assert_close(res.points[:, 2], torch.full((64,), 0.05))
    torch.testing.assert_close(res.icp_transforms[1], torch.eye(4, dtype=torch.float64))  # identical frames
    empty = dict(frame, depth=torch.zeros(H, W))
    out = process_rgbd([empty, empty], sampler="fps")
    assert out.shape == (1024, 3) and not out.any()
    table = dict(frame, depth=torch.full((H, W), 0.499))  # 1 mm above the table: dropped as table
    assert not process_rgbd([table], table_margin=0.002, box=CropBox(z=(0.0, 0.45))).any()


def test_extrinsic_conversions():
    c2w = torch.eye(4, dtype=torch.float64)
    c2w[:3, :3] = rotation([1.0, -0.3, 0.4], 1.1)
    c2w[:3, 3] = torch.tensor([0.3, -0.1, 0.2], dtype=torch.float64)
    extrinsic = torch.linalg.inv(c2w)[None, :3]  # (1, 3, 4) world -> camera, as ManiSkill's
    torch.testing.assert_close(extrinsic_cv_to_cam2world(extrinsic)[0], c2w)
    gl = c2w @ torch.diag(torch.tensor([1.0, -1.0, -1.0, 1.0], dtype=torch.float64))
    torch.testing.assert_close(cam2world_gl_to_cv(gl), c2w)


def test_icp_synthetic_box_is_exact():
    target = torch.as_tensor(box_surface_points([0.045, 0.03, 0.06], n=1024, seed=1), dtype=torch.float64)
    true = rigid([0.3, -0.5, 1.0], 8.0, [0.01, -0.008, 0.005])  # maps target to source
    source = target @ true[:3, :3].T + true[:3, 3]
    for method in ("point_to_point", "point_to_plane"):
        t, info = icp(source, target, max_iterations=60, method=method)
        err = t @ true  # identity when t undoes the transform
        assert float((err - torch.eye(4, dtype=torch.float64)).abs().max()) < 1e-4, (method, info)
        assert info["converged"] and info["fitness"] == 1.0 and info["rmse"] < 1e-6
    # a good initial guess is kept; shuffling and subsetting the source changes nothing
    t, info = icp(source.flip(0)[::2], target, init=torch.linalg.inv(true))
    assert info["iterations"] <= 2 and float((t @ true - torch.eye(4, dtype=torch.float64)).abs().max()) < 1e-6
    # deterministic
    a, _ = icp(source, target, trim=0.8)
    b, _ = icp(source, target, trim=0.8)
    assert torch.equal(a, b)


def test_remove_points_in_rotated_box():
    centre = torch.tensor([0.1, -0.05, 0.2], dtype=torch.float64)
    rot = rotation([0.0, 0.0, 1.0], math.radians(30.0))
    half = torch.tensor([0.05, 0.02, 0.03], dtype=torch.float64)
    q = [math.cos(math.radians(15.0)), 0.0, 0.0, math.sin(math.radians(15.0))]  # wxyz, 30 deg about z
    pose = torch.tensor([[*centre.tolist(), *q]], dtype=torch.float64)
    local = torch.tensor(
        [
            [0.0, 0.0, 0.0],  # centre: inside
            [0.049, 0.019, 0.029],  # near a corner: inside
            [0.055, 0.0, 0.0],  # inside only with the 1 cm margin
            [0.0, 0.0, 0.045],  # outside even with the margin
            [0.0, 0.031, 0.0],  # 1.1 cm beyond the y face: outside
        ],
        dtype=torch.float64,
    )
    pts = local @ rot.T + centre
    # inside the box if it were axis-aligned, but 3.8 cm off the rotated box's axis
    pts = torch.cat([pts, (centre + torch.tensor([0.045, -0.018, 0.0], dtype=torch.float64))[None]])
    keep = remove_points_in_boxes(pts, pose, half, margin=0.01)
    assert keep.tolist() == [False, False, False, True, True, True]
    keep0 = remove_points_in_boxes(pts, pose, half, margin=0.0)
    assert keep0.tolist() == [False, False, True, True, True, True]
    unrotated = torch.tensor([[*centre.tolist(), 1.0, 0.0, 0.0, 0.0]], dtype=torch.float64)
    assert not bool(remove_points_in_boxes(pts[-1:], unrotated, half, margin=0.0))
    # an unnormalised quaternion, batched points, a second box and K = 0
    pose2 = torch.cat([pose, torch.tensor([[0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0]], dtype=torch.float64)])
    pose2[0, 3:] *= 3.0
    keep2 = remove_points_in_boxes(torch.stack([pts, torch.zeros_like(pts)]), pose2, [0.05, 0.02, 0.03])
    assert keep2[0].tolist() == [False, False, False, True, True, True] and not keep2[1].any()
    assert remove_points_in_boxes(pts, torch.zeros(0, 7), torch.zeros(0, 3)).all()


def test_bad_inputs_name_the_argument():
    c2w = torch.eye(4)
    depth = torch.ones(4, 5)
    with pytest.raises(ValueError, match="intrinsic"):
        backproject(depth, torch.eye(4), c2w)
    with pytest.raises(ValueError, match="intrinsic"):
        backproject(depth, torch.tensor([[float("nan"), 0, 0], [0, 1, 0], [0, 0, 1]]), c2w)
    with pytest.raises(ValueError, match="cam2world"):
        backproject(depth, torch.eye(3), torch.eye(3))
    with pytest.raises(ValueError, match="cam2world"):
        backproject(depth, torch.eye(3), 2 * torch.eye(4))
    with pytest.raises(ValueError, match="depth"):
        backproject(torch.ones(2, 4, 5), torch.eye(3), c2w)
    with pytest.raises(ValueError, match="depth_scale"):
        backproject(depth, torch.eye(3), c2w, depth_scale=0.0)
    pts = torch.rand(10, 3)
    with pytest.raises(ValueError, match="source"):
        icp(torch.rand(10, 2), pts)
    with pytest.raises(ValueError, match="target"):
        icp(pts, torch.rand(10, 3, 1))
    with pytest.raises(ValueError, match="init"):
        icp(pts, pts, init=torch.full((4, 4), float("inf")))
    with pytest.raises(ValueError, match="trim"):
        icp(pts, pts, trim=0.0)
    with pytest.raises(ValueError, match="method"):
        icp(pts, pts, method="plane")
    with pytest.raises(ValueError, match="target_normals"):
        icp(pts, pts, method="point_to_plane", target_normals=torch.rand(9, 3))
    with pytest.raises(ValueError, match="half_sizes"):
        remove_points_in_boxes(pts, torch.zeros(2, 7), torch.ones(3, 3))
    with pytest.raises(ValueError, match="box_poses"):
        remove_points_in_boxes(pts, torch.zeros(2, 6), torch.ones(2, 3))
    with pytest.raises(ValueError, match="quaternions"):
        remove_points_in_boxes(pts, torch.zeros(1, 7), torch.ones(1, 3))
    frame = dict(depth=depth, intrinsic=torch.eye(3), cam2world=c2w)
    with pytest.raises(ValueError, match="frames"):
        process_rgbd([])
    with pytest.raises(ValueError, match=r"frames\[1\]"):
        process_rgbd([frame, dict(depth=depth)])
    with pytest.raises(ValueError, match=r"frames\[0\].*intrinsic"):
        process_rgbd([dict(frame, intrinsic=torch.ones(2, 2))])
    with pytest.raises(ValueError, match="sampler"):
        process_rgbd([frame], sampler="random")
    with pytest.raises(ValueError, match="num_points"):
        process_rgbd([frame], num_points=0)


# ------------------------------------------------------------------------------ env cameras
@pytest.fixture(scope="module")
def env_frames():
    """(frames, env pointcloud (1024, 3), target cube centre) after reset(SEED) and after ZERO_STEPS
    zero-action steps, from an ``rgbd`` and a ``pointcloud`` env run in lockstep."""
    kw = dict(num_envs=1, sim_backend="physx_cpu", render_backend="cpu")
    rgbd = gym.make("DexSinGrasp-D4", obs_mode="rgbd", **kw)
    pcd = gym.make("DexSinGrasp-D4", obs_mode="pointcloud", **kw)
    try:
        out = []
        o1, _ = rgbd.reset(seed=SEED)
        o2, _ = pcd.reset(seed=SEED)
        for step in range(2):
            if step:
                action = torch.zeros(rgbd.action_space.shape)
                for _ in range(ZERO_STEPS):
                    o1, *_ = rgbd.step(action)
                    o2, *_ = pcd.step(action)
            xyzw = o2["pointcloud"]["xyzw"][0]
            assert bool((xyzw[:, 3] == 1).all())
            params = {name: {k: v.clone() for k, v in p.items()} for name, p in o1["sensor_param"].items()}
            target = rgbd.unwrapped.target.pose.p[0].double().clone()
            out.append((frames_from_maniskill(o1), xyzw[:, :3].clone(), target, params))
        return out
    finally:
        rgbd.close()
        pcd.close()


def test_env_camera_conventions(env_frames):
    """Back-projected env depth (int16 mm, half-pixel centres) lands on the table plane (z = TABLE_HEIGHT)
    and on the target cube's top face (z = 2 * CUBE_HALF) to 1-1.5 mm; the GL and CV camera poses agree."""
    frames, _, target, params = env_frames[0]
    for p in params.values():
        gl, cv = p["cam2world_gl"][0], p["extrinsic_cv"][0]
        torch.testing.assert_close(cam2world_gl_to_cv(gl), extrinsic_cv_to_cam2world(cv), atol=1e-5, rtol=0)
    top = TABLE_HEIGHT + 2 * CUBE_HALF
    for f in frames:
        pts = backproject(f["depth"], f["intrinsic"], f["cam2world"], pixel_offset=f["pixel_offset"])
        # no point below the table; those within 5 mm of its plane are on it (measured 98.8 % within 1 mm;
        # the rest are cube and finger sides just above it)
        dz = pts[:, 2] - TABLE_HEIGHT
        assert float(dz.min()) > -0.001
        table = dz[dz.abs() < 0.005]
        assert len(table) > 3000 and float((table.abs() < 0.001).double().mean()) > 0.95
        near = ((pts[:, :2] - target[:2]).norm(dim=-1) < 0.5 * CUBE_HALF) & ((pts[:, 2] - top).abs() < 0.01)
        assert int(near.sum()) > 20
        assert float((pts[near, 2] - top).abs().max()) < 0.0015


def test_process_rgbd_matches_env_pointcloud(env_frames):
    """Our pipeline on the env's depth images vs the env's own ``obs_mode="pointcloud"`` cloud.

    Both are hand-included 1024-point voxel samples of the same surfaces, but tiny coordinate
    differences (depth and positions are both rounded to mm) change which voxels get picked, so
    the symmetric Chamfer distance has a sampling floor of ~3 mm. Measured (seed 0, after reset /
    after 3 zero steps): 3.2 / 3.5 mm without ICP (bound 6 mm) and 3.6 / 4.1 mm with the default
    ICP refinement (bound 7 mm), whose correction of the exact extrinsics was 3.6 / 4.0 mm and
    0.17 / 0.19 deg (bounds 8 mm, 1 deg). Geometry before sampling: every env point lies within
    1.4 mm (mean 0.6 mm) of our fused cloud (bounds 2.5 mm, mean 1 mm).
    """
    box = CropBox()
    for frames, ref, _, _ in env_frames:
        plain = fuse_rgbd(frames, refine_with_icp=False)
        d = min_distances(ref[None], plain.candidates[None])[0]
        assert float(d.max()) < 0.0025 and float(d.mean()) < 0.001
        assert chamfer(plain.points, ref) < 0.006
        refined = fuse_rgbd(frames)
        assert chamfer(refined.points, ref) < 0.007
        (info,) = refined.icp_info
        correction = refined.icp_transforms[1]
        assert info["accepted"] and info["fitness"] > 0.3
        assert float(correction[:3, 3].norm()) < 0.008 and math.degrees(rotation_angle(correction)) < 1.0
        torch.testing.assert_close(refined.cam2world[1], correction @ frames[1]["cam2world"])
        for out in (plain.points, refined.points):
            assert out.shape == (1024, 3) and out.dtype == torch.float32
            x, y, z = out.double().unbind(-1)
            assert bool(((x >= box.x[0]) & (x <= box.x[1]) & (y >= box.y[0]) & (y <= box.y[1])).all())
            assert bool((z - TABLE_HEIGHT > 0.003).all() & (z - TABLE_HEIGHT <= box.z[1]).all())
            assert len(torch.unique(out, dim=0)) == 1024
    # deterministic, and process_rgbd is fuse_rgbd's points
    frames = env_frames[0][0]
    assert torch.equal(process_rgbd(frames), fuse_rgbd(frames).points)


def test_process_rgbd_fps_and_robot_boxes(env_frames):
    frames, ref, target, _ = env_frames[0]
    fps = process_rgbd(frames, sampler="fps", refine_with_icp=False)
    assert fps.shape == (1024, 3) and len(torch.unique(fps, dim=0)) == 1024
    assert chamfer(fps, ref) < 0.008  # measured 4.5 mm: a different sampler than the env's voxel one
    # cut the target cube out as if it were a robot link
    pose = torch.cat([target, torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64)])[None]
    half = torch.full((1, 3), CUBE_HALF, dtype=torch.float64)
    full = fuse_rgbd(frames, refine_with_icp=False)
    cut = fuse_rgbd(frames, refine_with_icp=False, robot_boxes=(pose, half))
    assert cut.num_candidates < full.num_candidates - 200
    assert bool(remove_points_in_boxes(cut.points, pose, half, margin=0.009).all())
    assert not bool(remove_points_in_boxes(full.points, pose, half, margin=0.009).all())


def test_icp_recovers_camera_perturbation(env_frames):
    """A 1 deg + 5 mm world-frame error of the right camera's extrinsics, undone by ICP.

    The target is the *unperturbed* right-camera cloud: the two cameras face each other and share
    little geometry besides the table plane (which leaves x, y and yaw free), so left<-right ICP
    cannot recover the error (measured: both methods end 5-9 mm / 0.2-2.8 deg off, also with exact
    extrinsics). Point-to-plane ICP of the perturbed cloud (crop + table band, 1 cm voxels) onto the
    unperturbed one recovers it to 0.0001 mm / 0.0001 deg (bounds 0.5 mm, 0.05 deg). Point-to-point
    ICP stalls ~3.5 mm / 0.2 deg short (the table's pixel spacing along the view is 1-2 cm; bound
    6 mm, 0.5 deg, i.e. it still removes most of the rotation).
    """
    frames = env_frames[0][0]
    right = frames[1]
    pert = rigid([0.3, 1.0, 0.5], 1.0, [0.003, -0.004, 0.0])  # |t| = 5 mm
    icp_box = CropBox(z=(-0.02, 0.45))

    def cloud(c2w: torch.Tensor) -> torch.Tensor:
        p = backproject(right["depth"], right["intrinsic"], c2w, pixel_offset=right["pixel_offset"])
        return p[crop_mask(p, icp_box, TABLE_HEIGHT)]

    target = cloud(right["cam2world"])
    source = cloud(pert @ right["cam2world"])
    source = source[voxel_downsample(source, 0.01)]
    t, info = icp(source, target, method="point_to_plane", max_correspondence_distance=0.02)
    err = t @ pert
    assert info["converged"] and info["fitness"] > 0.99
    assert float(err[:3, 3].norm()) < 0.0005 and math.degrees(rotation_angle(err)) < 0.05
    refined = t @ pert @ right["cam2world"]
    assert float((refined - right["cam2world"]).abs().max()) < 0.001
    t, info = icp(source, target, max_correspondence_distance=0.02)
    err = t @ pert
    assert float(err[:3, 3].norm()) < 0.006 and math.degrees(rotation_angle(err)) < 0.5


# ------------------------------------------------------------------- robot self-filter boxes
LOWER_STEPS = 20  # steps of a palm-down action (action[2] = -0.5): the fingers end among the cube tops


def urdf_collision_boxes(path) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """link -> (origin xyz, origin rpy, size) of its box collision in a URDF."""
    import xml.etree.ElementTree as ET

    out = {}
    for link in ET.parse(path).getroot().iter("link"):
        for col in link.iter("collision"):
            box = col.find("geometry/box")
            if box is None:
                continue
            origin = col.find("origin")
            xyz = np.array([float(v) for v in origin.get("xyz", "0 0 0").split()])
            rpy = np.array([float(v) for v in origin.get("rpy", "0 0 0").split()])
            out[link.get("name")] = (xyz, rpy, np.array([float(v) for v in box.get("size").split()]))
    return out


@pytest.fixture(scope="module")
def student_lockstep():
    """Snapshots after reset(SEED) and after LOWER_STEPS palm-down steps of an ``rgbd`` env and a
    ``pointcloud`` env with ``student_obs=True`` (robot left out by segmentation) run in lockstep:
    dicts with the rgbd frames, the student cloud ``ref`` (1024, 3), the rgbd env's
    ``collision_boxes()``, the hand link poses (17, 7) and the 21 reward points (21, 3)."""
    from dexsingrasp_ms.agents.leap_hand import HAND_LINKS

    # on the compliant palm, where the bounds below were measured on two renderer set-ups: the locked palm
    # (the default) holds the hand level under the cube tops' push, and its fingers end ~1 cm lower, 9.8 mm above
    # the table, inside the floor band (on one set-up, this pose only)
    kw = dict(num_envs=1, sim_backend="physx_cpu", render_backend="cpu", action_config={"lock_rotation": False})
    rgbd = gym.make("DexSinGrasp-D4", obs_mode="rgbd", **kw)
    pcd = gym.make("DexSinGrasp-D4", obs_mode="pointcloud", student_obs=True, **kw)
    try:
        out = []
        o1, _ = rgbd.reset(seed=SEED)
        o2, _ = pcd.reset(seed=SEED)
        action = torch.zeros(rgbd.action_space.shape)
        action[2] = -0.5
        for step in range(2):
            if step:
                for _ in range(LOWER_STEPS):
                    o1, *_ = rgbd.step(action)
                    o2, *_ = pcd.step(action)
            agent = rgbd.unwrapped.agent
            xyzw = o2["pointcloud"]["xyzw"][0]
            assert bool((xyzw[:, 3] == 1).all())
            poses, half = agent.collision_boxes()
            _, points = agent.hand_keypoints()
            out.append(
                dict(
                    frames=frames_from_maniskill(o1),
                    ref=xyzw[:, :3].clone(),
                    boxes=(poses.clone(), half.clone()),
                    box_links=list(agent.collision_box_links),
                    link_poses=torch.stack([agent.robot.links_map[n].pose.raw_pose[0] for n in HAND_LINKS]),
                    reward_points=points[0].clone(),
                )
            )
            # both envs are in the same state
            torch.testing.assert_close(pcd.unwrapped.agent.collision_boxes()[0], poses)
        return out
    finally:
        rgbd.close()
        pcd.close()


def test_collision_boxes_floating_hand(student_lockstep):
    """17 boxes, one per hand link, placed by the URDF collision origins; the hand's own points are inside.

    Checked against the URDF text (not the SAPIEN shapes the method reads): each box centre lies at its
    collision origin in the link frame (so at the origin's distance from the link origin), its half
    sizes are half the URDF sizes and, the origins having no rotation, it is oriented as its link.
    At reset and after moving, the 17 link origins and the index / middle / ring fingertip points (20
    of the 21 reward points) lie inside the boxes (margin 0); the thumb's fingertip point (tip origin
    + 2 cm along the tip's local z) does not: the thumb tip box extends along -z, and the point needs
    a margin of 17.8 mm to fall in it, 17.2 mm to fall in the nearest box (thumb_dip's).
    """
    from dexsingrasp_ms.agents.leap_hand import ASSET_DIR, HAND_LINKS, REWARD_POINT_NAMES

    urdf = urdf_collision_boxes(ASSET_DIR / "floating_leap_hand_right.urdf")
    assert sorted(urdf) == sorted(HAND_LINKS)
    for snap in student_lockstep:
        poses, half = snap["boxes"]
        assert poses.shape == (1, 17, 7) and half.shape == (17, 3) and poses.dtype == torch.float32
        assert sorted(snap["box_links"]) == sorted(HAND_LINKS)
        for k, name in enumerate(snap["box_links"]):
            xyz, rpy, size = (torch.as_tensor(v, dtype=torch.float32) for v in urdf[name])
            assert not rpy.any()
            link = snap["link_poses"][HAND_LINKS.index(name)]
            centre, quat = poses[0, k, :3], poses[0, k, 3:]
            assert abs(float((centre - link[:3]).norm()) - float(xyz.norm())) < 1e-5
            torch.testing.assert_close(centre, link[:3] + quat_apply(link[3:], xyz), atol=1e-6, rtol=0)
            torch.testing.assert_close(half[k], size / 2, atol=1e-7, rtol=0)
            sign = 1.0 if float(quat @ link[3:]) > 0 else -1.0  # q and -q are the same rotation
            torch.testing.assert_close(sign * quat, link[3:], atol=1e-6, rtol=0)
        keep = remove_points_in_boxes(snap["reward_points"], poses[0], half, margin=0.0)
        assert [REWARD_POINT_NAMES[i] for i in torch.nonzero(keep).flatten()] == ["thumb_fingertip_point"]
        thumb = snap["reward_points"][-1:]
        assert bool(remove_points_in_boxes(thumb, poses[0], half, margin=0.0170))
        assert not bool(remove_points_in_boxes(thumb, poses[0], half, margin=0.0175))


def test_collision_boxes_xarm_match_sapien_shapes():
    """xArm6 hand: 25 boxes (8 arm shapes: 2 boxes, 6 cylinders as bounding boxes; 17 hand boxes), each
    equal to SAPIEN's own link pose * shape local pose; the arm's URDF boxes have their URDF sizes."""
    import hand_env  # noqa: F401  (registers DexSinGraspTestHandOnly-v0)
    import sapien

    from dexsingrasp_ms.agents.leap_hand import ASSET_DIR, HAND_LINKS

    env = gym.make(
        "DexSinGraspTestHandOnly-v0",
        num_envs=1,
        sim_backend="physx_cpu",
        render_backend="none",
        robot_uids="xarm6_leap_hand",
    )
    try:
        env.reset(seed=SEED)
        env.step(torch.full(env.action_space.shape, 0.3))  # move every joint off zero
        agent = env.unwrapped.agent
        poses, half = agent.collision_boxes()
        assert poses.shape == (1, 25, 7) and half.shape == (25, 3)
        arm = [f"link{i}" for i in range(1, 7)]
        names = agent.collision_box_links
        assert names[:8] == ["link_base", *arm[:5], "link5", "link6"] and sorted(names[8:]) == sorted(HAND_LINKS)
        urdf = urdf_collision_boxes(ASSET_DIR / "xarm6_leap_hand_right.urdf")
        k = 0
        for link in agent.robot.links:
            comp = link._objs[0]
            for shape in comp.collision_shapes:
                expected = comp.entity_pose * shape.local_pose
                torch.testing.assert_close(poses[0, k, :3], torch.tensor(expected.p), atol=1e-5, rtol=0)
                q = torch.tensor(expected.q)
                sign = 1.0 if float(q @ poses[0, k, 3:]) > 0 else -1.0
                torch.testing.assert_close(sign * poses[0, k, 3:], q, atol=1e-5, rtol=0)
                if isinstance(shape, sapien.physx.PhysxCollisionShapeCylinder):
                    want = [shape.half_length, shape.radius, shape.radius]
                    torch.testing.assert_close(half[k], torch.tensor(want, dtype=torch.float32))
                else:
                    assert isinstance(shape, sapien.physx.PhysxCollisionShapeBox)
                    size = torch.as_tensor(urdf[link.name][2], dtype=torch.float32)
                    torch.testing.assert_close(half[k], size / 2)
                k += 1
        assert k == 25
    finally:
        env.close()


def test_remove_points_in_batched_boxes():
    """(B, K, 7) box poses filter each env's (B, P, 3) points with its own boxes; (K, 7) poses broadcast."""
    pts = torch.tensor([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0]], dtype=torch.float64)
    poses = torch.tensor(
        [[[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]], [[0.2, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]]], dtype=torch.float64
    )  # env 0's box at the first point, env 1's at the second
    keep = remove_points_in_boxes(torch.stack([pts, pts]), poses, [0.05, 0.05, 0.05])
    assert keep.tolist() == [[False, True], [True, False]]
    # (1, K, 7) against (P, 3) points is too many leading dims; against (1, P, 3) it is one env
    assert remove_points_in_boxes(pts[None], poses[:1], [0.05] * 3).tolist() == [[False, True]]
    # (B, K, 7) poses and unbatched points: one mask per env
    assert remove_points_in_boxes(pts[None], poses, [0.05] * 3).tolist() == [[False, True], [True, False]]
    with pytest.raises(ValueError, match="box_poses"):
        remove_points_in_boxes(pts, poses, [0.05] * 3)
    with pytest.raises(ValueError, match="box_poses"):
        remove_points_in_boxes(torch.stack([pts] * 3), poses, [0.05] * 3)


def floor_band(frames, points: torch.Tensor) -> float:
    """Height (m) of one pixel's footprint at the farthest of ``points`` from any camera: max D / fx.

    The lowest pixel row of a face that clears the crop floor lies within this height above it."""
    far = 0.0
    for f in frames:
        cam = torch.as_tensor(f["cam2world"], dtype=torch.float64)[:3, 3]
        fx = float(torch.as_tensor(f["intrinsic"])[0, 0])
        far = max(far, float((points.double() - cam).norm(dim=1).max()) / fx)
    return far


def test_self_filter_reproduces_student_cloud(student_lockstep):
    """``process_rgbd(frames, robot_boxes=agent.collision_boxes())`` ~ the env's ``student_obs`` cloud.

    The student cloud drops the robot by segmentation; our pipeline drops the points inside the hand's
    collision boxes grown by 1 cm (``robot_box_margin``, the default; rendered hand points lie within
    1.1 mm outside the boxes). The hand is really in the unfiltered view: 1,666 / 3,129 fused points
    (at reset / after the palm went down to 16 cm above the table) within 5 mm of its boxes, 257 / 512
    of the 1,024 sampled ones. Measured (seed 0, at reset / after LOWER_STEPS):

    * filtered: symmetric Chamfer distance to the student cloud 2.0 / 3.3 mm (bound 5 mm; the voxel
      sampling floor is ~3 mm, see ``test_process_rgbd_matches_env_pointcloud``); 99th percentile of
      our points' nearest distance to the student cloud 9.6 / 9.9 mm (bound 15 mm); every student point
      is within 0.64 / 0.71 mm on average of our filtered fused points (bound 1 mm; up to 13 mm for cube
      points within the margin of a finger).
    * none of our points beyond 2 cm from the student cloud, except in the floor band. The cameras look
      across the table from 18-21 cm up, at 160 x 120 (fx 87.7 px), so one pixel spans up to
      D_max / fx = 6.3 mm at the farthest crop point (D_max 0.55 m). The lowest pixel row of each visible
      cube face that clears the crop floor (``table_margin``, 4 mm) lies somewhere in
      [4, 4 + 6.3] mm above the table, decided by the rasteriser's sub-pixel coverage: one sparse row
      (2-5 fused points within 1 cm, against 20-36 on a face), which the 1,024-point sample of either
      cloud keeps or skips independently. Points in that band are held to the Chamfer / percentile
      bounds only; the band lies below the lowest visible hand point (17 mm), so no hand remnant can
      hide in it. Measured on two renderer set-ups (Mesa lavapipe on two x86-64 CPU models): max
      distance 13.5 / 17.5 mm on one; 13.5 / 48.8 mm on the other, whose 3 points beyond 2 cm lie at
      4.2-8.0 mm above the table (max above the band 11.9 mm).
    * unfiltered: Chamfer 25.8 / 16.6 mm (bound > 12 mm); our points' distance to the student cloud
      max 224 / 94 mm (bound > 3 cm), 25 / 47 % of them beyond 2 cm (bound > 20 %).
    """
    for snap in student_lockstep:
        frames, ref, (poses, half) = snap["frames"], snap["ref"], snap["boxes"]
        full = fuse_rgbd(frames, refine_with_icp=False)
        cut = fuse_rgbd(frames, refine_with_icp=False, robot_boxes=(poses, half))
        # the hand is in view (so the filter has something to remove), and gone after filtering
        assert int((~remove_points_in_boxes(full.candidates, poses[0], half, margin=0.005)).sum()) > 1000
        assert int((~remove_points_in_boxes(full.points, poses[0], half, margin=0.005)).sum()) > 200
        assert bool(remove_points_in_boxes(cut.points, poses[0], half, margin=0.0099).all())
        # filtered ~ student cloud
        assert chamfer(cut.points, ref) < 0.005
        d = min_distances(cut.points[None], ref[None])[0]
        assert float(d.quantile(0.99)) < 0.015
        band = TABLE_HEIGHT + 0.004 + floor_band(frames, cut.candidates)
        assert 0.006 < band - TABLE_HEIGHT - 0.004 < 0.007  # one pixel at 0.55 m, fx 87.7
        assert not bool((d[cut.points[:, 2] >= band] > 0.02).any())
        assert float((d > 0.02).double().mean()) < 0.01  # strays in the band are rare
        assert float(min_distances(ref[None], cut.candidates[None]).mean()) < 0.001
        # unfiltered: the hand points are extra
        assert chamfer(full.points, ref) > 0.012
        d = min_distances(full.points[None], ref[None])[0]
        assert float(d.max()) > 0.03 and float((d > 0.02).double().mean()) > 0.2
        # the (1, K, 7) poses as returned and their (K, 7) env-0 slice give the same cloud
        assert torch.equal(process_rgbd(frames, refine_with_icp=False, robot_boxes=(poses[0], half)), cut.points)
    # after lowering, the fingers reach in among the cubes (9 cm tall): visible hand points down to
    # 1.7 cm above the table (26 cm at reset)
    frames, (poses, half) = student_lockstep[1]["frames"], student_lockstep[1]["boxes"]
    full = fuse_rgbd(frames, refine_with_icp=False)
    hand = full.candidates[~remove_points_in_boxes(full.candidates, poses[0], half, margin=0.005)]
    assert float(hand[:, 2].min()) - TABLE_HEIGHT < 0.05
    # ... but stay above the floor band the stray check leaves out
    assert float(hand[:, 2].min()) > TABLE_HEIGHT + 0.004 + floor_band(frames, full.candidates)
