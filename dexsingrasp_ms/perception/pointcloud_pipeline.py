"""RGB-D frames -> one fused, refined, cropped, 1024-point scene cloud (the paper's real-robot pipeline).

See the package docstring (:mod:`dexsingrasp_ms.perception`) for the steps and conventions.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import torch

from dexsingrasp_ms.envs.pointcloud import CropBox, crop_mask, process_pointcloud
from dexsingrasp_ms.geometry import quat_apply
from dexsingrasp_ms.perception.backproject import as_float64, backproject, check_shape
from dexsingrasp_ms.perception.icp import estimate_normals, icp, rotation_angle, voxel_downsample

SAMPLERS = ("voxel", "fps")


def remove_points_in_boxes(points: Any, box_poses: Any, half_sizes: Any, margin: float = 0.01) -> torch.Tensor:
    """Keep mask (..., P) of the points (..., P, 3) outside every inflated oriented box.

    Robot self-filtering: approximate each robot link by a box and drop the points it contains.
    ``box_poses`` (K, 7) are box centres and orientations in the points' frame as
    ``[x, y, z, qw, qx, qy, qz]`` (wxyz quaternions, normalised here); ``half_sizes`` (K, 3) or
    (3,) are the boxes' half extents along their own axes, each grown by ``margin`` (metres).
    A point on an inflated box's surface counts as inside. K = 0 keeps everything.

    Batched boxes: ``box_poses`` may also be (..., K, 7) with leading dims that broadcast against
    the points' leading dims (e.g. (B, K, 7) from the agents' ``collision_boxes()`` for points
    (B, P, 3): each env's cloud against its own robot); the mask then has the broadcast shape.
    """
    pts = as_float64(points, "points")
    if pts.dim() < 2 or pts.shape[-1] != 3:
        raise ValueError(f"points must have shape (..., P, 3), got {tuple(pts.shape)}")
    poses = as_float64(box_poses, "box_poses", pts.device)
    if poses.dim() <= 2:
        check_shape(poses, "box_poses", (None, 7))
    else:
        if poses.shape[-1] != 7 or poses.dim() - 2 > pts.dim() - 2:
            raise ValueError(
                f"box_poses must have shape (K, 7) or (..., K, 7) with at most the points' {pts.dim() - 2} "
                f"leading dims, got {tuple(poses.shape)} for points {tuple(pts.shape)}"
            )
        check_shape(poses.reshape(-1, 7), "box_poses", (None, 7))  # finite
    num_boxes = poses.shape[-2]
    batch = poses.shape[:-2]
    try:
        out_shape = torch.broadcast_shapes(pts.shape[:-1], (*batch, 1))
    except RuntimeError as err:
        raise ValueError(f"box_poses {tuple(poses.shape)} do not broadcast with points {tuple(pts.shape)}") from err
    half = as_float64(half_sizes, "half_sizes", pts.device)
    if half.shape == (3,):
        half = half.expand(num_boxes, 3)
    check_shape(half, "half_sizes", (num_boxes, 3))
    if bool((half < 0).any()):
        raise ValueError("half_sizes must be >= 0")
    if not margin >= 0:
        raise ValueError(f"margin must be >= 0, got {margin}")
    keep = torch.ones(out_shape, dtype=torch.bool, device=pts.device)
    if num_boxes == 0:
        return keep
    norm = poses[..., 3:].norm(dim=-1, keepdim=True)
    if bool((norm < 1e-8).any()):
        raise ValueError("box_poses quaternions must be non-zero")
    q_inv = poses[..., 3:] / norm * poses.new_tensor([1.0, -1.0, -1.0, -1.0])
    for k in range(num_boxes):  # K is a few dozen links at most; this keeps memory at (..., P, 3)
        # (..., 1, 7) box k of every batch entry against its (..., P, 3) points
        local = quat_apply(q_inv[..., k, None, :], pts - poses[..., k, None, :3])
        keep &= ~(local.abs() <= half[k] + margin).all(dim=-1)
    return keep


@dataclass
class FusedCloud:
    """Result of :func:`fuse_rgbd`.

    ``points``: (num_points, 3) float32 world points (all zero if nothing survived the filters);
    ``cam2world``: each frame's (4, 4) float64 camera-to-world after ICP refinement (frame 0 as
    given); ``icp_transforms``: the (4, 4) correction applied to each frame (identity for frame 0
    and for refinements that were rejected); ``icp_info``: per refined frame, the ICP info dict
    plus ``accepted``; ``candidates``: (M, 3) float32, the fused points that passed the crop, table
    and robot filters, in camera then pixel order (the cloud before downsampling).
    """

    points: torch.Tensor
    cam2world: list[torch.Tensor]
    icp_transforms: list[torch.Tensor]
    icp_info: list[dict[str, Any]] = field(default_factory=list)
    candidates: torch.Tensor | None = None

    @property
    def num_candidates(self) -> int:
        """Number of fused points that passed the filters (M)."""
        return 0 if self.candidates is None else int(self.candidates.shape[0])


def _check_frames(frames: Sequence[Mapping[str, Any]]) -> None:
    if isinstance(frames, Mapping) or len(frames) == 0:
        raise ValueError("frames must be a non-empty list of dicts with depth, intrinsic and cam2world")
    for i, f in enumerate(frames):
        if not isinstance(f, Mapping):
            raise ValueError(f"frames[{i}] must be a dict, got {type(f).__name__}")
        missing = [k for k in ("depth", "intrinsic", "cam2world") if k not in f]
        if missing:
            raise ValueError(f"frames[{i}] lacks {missing}")


def fuse_rgbd(
    frames: Sequence[Mapping[str, Any]],
    num_points: int = 1024,
    box: CropBox | None = None,
    table_height: float = 0.0,
    table_margin: float = 0.004,
    refine_with_icp: bool = True,
    sampler: str = "voxel",
    robot_boxes: tuple[Any, Any] | None = None,
    robot_box_margin: float = 0.01,
    icp_voxel: float = 0.01,
    icp_table_band: float = 0.02,
    icp_max_correspondence_distance: float = 0.02,
    icp_max_iterations: int = 30,
    icp_trim: float = 0.5,
    icp_method: str = "point_to_point",
    icp_min_fitness: float = 0.3,
    icp_max_correction: tuple[float, float] = (0.03, 0.1),
) -> FusedCloud:
    """Back-project, ICP-refine, fuse, crop, drop table and robot, sample ``num_points``; see :func:`process_rgbd`.

    ICP refinement aligns each frame ``i >= 1`` onto frame 0 (init identity) using each frame's
    points inside the crop box extended down to ``icp_table_band`` below the table top (the table
    plane is most of the overlap between facing views), voxel-downsampled at ``icp_voxel``; the
    robot boxes are removed first. ``icp_method`` picks point-to-point or point-to-plane ICP (see
    :func:`~dexsingrasp_ms.perception.icp`). A result is rejected (identity kept) if its fitness is below
    ``icp_min_fitness`` or it moves by more than ``icp_max_correction`` (metres, radians): a
    calibration should need only a small correction.

    ICP can only refine what the views share. The simulated envs' two cameras face each other
    across the clutter and share little besides the table plane and the cube tops, which leave x, y
    and yaw weakly constrained: there the refinement moves even exact extrinsics by millimetres and
    fractions of a degree, and cannot undo a degree-sized error. Pass ``refine_with_icp=False``
    when the extrinsics are exact (simulation) or the views barely overlap.
    """
    _check_frames(frames)
    box = CropBox() if box is None else box
    _check_fuse_options(num_points, sampler, icp_method)
    clouds = _backproject_frames(frames)
    device = clouds[0].device
    clouds = [c.to(device) for c in clouds]
    cam2world = [as_float64(f["cam2world"], "cam2world", device) for f in frames]
    robot_keep = _robot_filter(robot_boxes, robot_box_margin, device)

    eye = torch.eye(4, dtype=torch.float64, device=device)
    corrections = [eye.clone() for _ in frames]
    infos: list[dict[str, Any]] = []
    if refine_with_icp and len(frames) > 1:
        icp_box = CropBox(x=box.x, y=box.y, z=(-icp_table_band, box.z[1]))

        def icp_points(p: torch.Tensor) -> torch.Tensor:
            p = p[crop_mask(p, icp_box, table_height) & robot_keep(p)]
            return p[voxel_downsample(p, icp_voxel)]

        icp_options = dict(
            max_iterations=icp_max_iterations,
            max_correspondence_distance=icp_max_correspondence_distance,
            trim=icp_trim,
            method=icp_method,
        )
        infos = _refine_onto_first(
            clouds, cam2world, corrections, icp_points, icp_options, icp_min_fitness, icp_max_correction
        )

    xyz = torch.cat(clouds, dim=0)
    valid = crop_mask(xyz, box, table_height) & (xyz[:, 2] - table_height >= table_margin) & robot_keep(xyz)
    return FusedCloud(
        points=_sample_points(xyz, valid, num_points, box, table_height, sampler),
        cam2world=cam2world,
        icp_transforms=corrections,
        icp_info=infos,
        candidates=xyz[valid].to(torch.float32),
    )


def _check_fuse_options(num_points: int, sampler: str, icp_method: str) -> None:
    if not isinstance(num_points, int) or num_points <= 0:
        raise ValueError(f"num_points must be a positive int, got {num_points!r}")
    if sampler not in SAMPLERS:
        raise ValueError(f"sampler must be 'voxel' or 'fps', got {sampler!r}")
    if icp_method not in ("point_to_point", "point_to_plane"):
        raise ValueError(f"icp_method must be 'point_to_point' or 'point_to_plane', got {icp_method!r}")


def _backproject_frames(frames: Sequence[Mapping[str, Any]]) -> list[torch.Tensor]:
    """Each frame's world points (:func:`backproject` with the frame's options); errors name the frame."""
    clouds = []
    for i, f in enumerate(frames):
        try:
            clouds.append(
                backproject(
                    f["depth"],
                    f["intrinsic"],
                    f["cam2world"],
                    depth_scale=float(f.get("depth_scale", 1.0)),
                    max_depth=f.get("max_depth"),
                    pixel_offset=float(f.get("pixel_offset", 0.0)),
                )
            )
        except ValueError as err:
            raise ValueError(f"frames[{i}]: {err}") from err
    return clouds


def _robot_filter(robot_boxes: tuple[Any, Any] | None, margin: float, device: torch.device):
    """``keep(points (P, 3)) -> (P,) bool``: the points outside every robot box (all, without boxes)."""
    robot_poses = None
    if robot_boxes is not None:
        robot_poses = as_float64(robot_boxes[0], "robot_boxes poses", device)
        if robot_poses.dim() == 3 and robot_poses.shape[0] == 1:  # (1, K, 7): a one-env collision_boxes()
            robot_poses = robot_poses[0]

    def robot_keep(p: torch.Tensor) -> torch.Tensor:
        if robot_poses is None:
            return torch.ones(p.shape[0], dtype=torch.bool, device=p.device)
        return remove_points_in_boxes(p, robot_poses, robot_boxes[1], margin=margin)

    return robot_keep


def _refine_onto_first(
    clouds: list[torch.Tensor],
    cam2world: list[torch.Tensor],
    corrections: list[torch.Tensor],
    icp_points,
    icp_options: dict[str, Any],
    min_fitness: float,
    max_correction: tuple[float, float],
) -> list[dict[str, Any]]:
    """ICP of each frame ``i >= 1``'s ``icp_points`` onto frame 0's; an accepted result (fitness at least
    ``min_fitness``, correction within ``max_correction``) is applied in place to ``clouds[i]``,
    ``cam2world[i]`` and ``corrections[i]``. Returns one info dict per refined frame."""
    infos: list[dict[str, Any]] = []
    target = icp_points(clouds[0])
    target_normals = None
    if icp_options["method"] == "point_to_plane" and target.shape[0] >= 3:
        target_normals = estimate_normals(target)
    for i in range(1, len(clouds)):
        source = icp_points(clouds[i])
        if source.shape[0] < 3 or target.shape[0] < 3:
            infos.append(dict(accepted=False, reason="too few points in the crop"))
            continue
        t, info = icp(source, target, target_normals=target_normals, **icp_options)
        small = float(t[:3, 3].norm()) <= max_correction[0] and rotation_angle(t) <= max_correction[1]
        info["accepted"] = bool(info["fitness"] >= min_fitness and small)
        infos.append(info)
        if info["accepted"]:
            corrections[i] = t
            clouds[i] = clouds[i] @ t[:3, :3].T + t[:3, 3]
            cam2world[i] = t @ cam2world[i]
    return infos


def _sample_points(
    xyz: torch.Tensor, valid: torch.Tensor, num_points: int, box: CropBox, table_height: float, sampler: str
) -> torch.Tensor:
    """(num_points, 3) float32: the envs' sampler on the fused points, only the ``valid`` ones eligible."""
    xyzw = torch.cat([xyz, valid[:, None].to(xyz.dtype)], dim=-1).to(torch.float32)
    if xyzw.shape[0] < num_points:  # the samplers return min(N, num_points) rows: pad with invalid points
        xyzw = torch.cat([xyzw, xyzw.new_zeros(num_points - xyzw.shape[0], 4)])
    out = process_pointcloud(
        dict(xyzw=xyzw[None]),
        num_points,
        box,
        table_height,
        torch.zeros(0, dtype=torch.long),
        sampler=sampler,
    )
    return out["xyzw"][0, :, :3].contiguous()


def process_rgbd(
    frames: Sequence[Mapping[str, Any]],
    num_points: int = 1024,
    box: CropBox | None = None,
    table_height: float = 0.0,
    table_margin: float = 0.004,
    refine_with_icp: bool = True,
    sampler: str = "voxel",
    robot_boxes: tuple[Any, Any] | None = None,
    **kwargs: Any,
) -> torch.Tensor:
    """The scene cloud (num_points, 3) float32, world frame, from calibrated RGB-D frames.

    Args:
        frames: one dict per camera with ``depth`` (H, W) (metres after ``depth_scale``),
            ``intrinsic`` (3, 3) OpenCV, ``cam2world`` (4, 4) OpenCV camera-to-world and optional
            ``depth_scale`` (default 1.0), ``max_depth`` and ``pixel_offset`` (default 0.0; 0.5 for
            SAPIEN images, see :func:`~dexsingrasp_ms.perception.frames_from_maniskill`).
        num_points: points returned (exactly; repeats if fewer survive).
        box: crop around the clutter centre, x/y in world metres, z above ``table_height``
            (default :class:`~dexsingrasp_ms.envs.pointcloud.CropBox`, as the simulated envs).
        table_height: world z of the table top.
        table_margin: points less than this above the table are the table and are dropped.
        refine_with_icp: align frames[1:] onto frames[0] with ICP before fusing (see :func:`fuse_rgbd`
            for when that helps).
        sampler: ``"voxel"`` (one point per 1 cm voxel, then evenly spaced) or ``"fps"``, exactly as
            the envs' ``pointcloud_sampler``.
        robot_boxes: optional ``(box_poses (K, 7), half_sizes (K, 3))`` of robot links to cut out
            (see :func:`remove_points_in_boxes`), grown by ``robot_box_margin`` (default 1 cm);
            ``box_poses`` may be (1, K, 7), e.g. a one-env ``env.unwrapped.agent.collision_boxes()``
            as is, which reproduces the ``student_obs=True`` cloud (robot removed); the simulated
            envs' default cloud keeps the hand.
        kwargs: ICP and filtering options of :func:`fuse_rgbd`.

    Deterministic: the same frames give the same cloud. Use :func:`fuse_rgbd` for the refined
    extrinsics and ICP statistics too.
    """
    return fuse_rgbd(
        frames,
        num_points=num_points,
        box=box,
        table_height=table_height,
        table_margin=table_margin,
        refine_with_icp=refine_with_icp,
        sampler=sampler,
        robot_boxes=robot_boxes,
        **kwargs,
    ).points
