"""Real-robot point-cloud processing (DexSinGrasp, Sec. "real-world deployment"), in numpy/torch.

Pipeline (:func:`process_rgbd`, or :func:`fuse_rgbd` for the intermediate results):

1. **Back-project** each camera's depth image to world points with its intrinsics and calibrated
   extrinsics (:func:`backproject`).
2. **Refine** the extrinsics of cameras 1.. onto camera 0 with point-to-point ICP (:func:`icp`,
   Kabsch updates, trimmed, rejecting pairs beyond a distance) on the region around the clutter,
   table included, voxel-downsampled; the correction is applied to the whole frame. ICP needs
   shared geometry: the simulated envs' facing cameras share little, so it is no help there with
   exact extrinsics (see :func:`fuse_rgbd`); ``method="point_to_plane"`` converges exactly where
   point-to-point stalls on sparsely sampled planes.
3. **Fuse** the frames (concatenated, camera order then row-major pixel order).
4. **Crop** to a box around the clutter centre (:class:`CropBox`, the same one the simulated envs
   use), **drop the table** (points less than ``table_margin`` above it) and, optionally, the
   **robot** (:func:`remove_points_in_boxes` with one box per link: in simulation
   ``env.unwrapped.agent.collision_boxes()``, on a robot the same boxes at its measured joints).
5. **Downsample** to exactly ``num_points`` (1,024) points with the envs' samplers: ``"voxel"``
   (one point per occupied 1 cm voxel, then evenly spaced) or ``"fps"``.

Everything is deterministic and free of simulator imports.

Conventions: camera frames are OpenCV's (x right, y down, z forward); ``cam2world`` (4, 4) maps
camera to world coordinates; depths are metres after multiplying by ``depth_scale`` (ManiSkill's
int16 millimetre images need 0.001); SAPIEN intrinsics put pixel centres at half-integers, so its
images need ``pixel_offset=0.5`` (OpenCV / real cameras: 0.0). Quaternions are wxyz. World z is
up and the table top is at ``table_height``. :func:`frames_from_maniskill` turns an
``obs_mode="rgbd"`` observation into frames with all of that set, so that ``process_rgbd`` on
those frames reproduces the envs' ``obs_mode="pointcloud"`` cloud (hand included), and with
``robot_boxes=agent.collision_boxes()`` their ``student_obs=True`` cloud (robot left out).
"""

from __future__ import annotations

from dexsingrasp_ms.envs.pointcloud import CropBox
from dexsingrasp_ms.perception.backproject import (
    MANISKILL_DEPTH_SCALE,
    SAPIEN_PIXEL_OFFSET,
    backproject,
    cam2world_gl_to_cv,
    extrinsic_cv_to_cam2world,
    frames_from_maniskill,
)
from dexsingrasp_ms.perception.icp import (
    estimate_normals,
    icp,
    kabsch,
    knn_indices,
    nearest_neighbors,
    plane_step,
    rotation_angle,
    voxel_downsample,
)
from dexsingrasp_ms.perception.pointcloud_pipeline import FusedCloud, fuse_rgbd, process_rgbd, remove_points_in_boxes

__all__ = [
    "MANISKILL_DEPTH_SCALE",
    "SAPIEN_PIXEL_OFFSET",
    "CropBox",
    "FusedCloud",
    "backproject",
    "cam2world_gl_to_cv",
    "estimate_normals",
    "extrinsic_cv_to_cam2world",
    "frames_from_maniskill",
    "fuse_rgbd",
    "icp",
    "kabsch",
    "knn_indices",
    "nearest_neighbors",
    "plane_step",
    "process_rgbd",
    "remove_points_in_boxes",
    "rotation_angle",
    "voxel_downsample",
]
