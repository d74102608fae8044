"""How closely the mesh point-cloud source (``pointcloud_source="mesh"``) matches the rendered cloud.

For each task, ``--scenes`` seeded scenes (train split), each after ``--steps`` seeded random actions (so the hand
and some pieces have moved), both sources see the same simulator state:

* the raw clouds inside the crop (no table, no shelf; ``--student``: no robot): how far each rendered point lies
  from the nearest mesh-source point (median, 90th percentile: what the mesh source misses) and each mesh-source
  point from the nearest rendered one (90th percentile: what it adds);
* the processed clouds (crop, table removed, 1024 points, the student's view without the robot): the symmetric
  Chamfer distance (mean nearest-neighbour distance both ways, mm) and the share of points on the target, the
  neighbours and the robot in each.

    python research/mesh_cloud_agreement.py --tasks D8 R8 Irregular --scenes 20
    python research/mesh_cloud_agreement.py --tasks D8 --scenes 1 --png docs/pointcloud_sources.png
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import gymnasium as gym  # noqa: E402
from mani_skill.envs.utils.observations import sensor_data_to_pointcloud  # noqa: E402

import dexsingrasp_ms  # noqa: E402, F401
from dexsingrasp_ms import scene_config as sc  # noqa: E402
from dexsingrasp_ms.envs.pointcloud import CropBox, crop_mask, process_pointcloud  # noqa: E402


def _parts(u, seg: torch.Tensor) -> dict[str, float]:
    target = torch.isin(seg, u.target.per_scene_id.long())
    robot = torch.isin(seg, torch.cat([link.per_scene_id.reshape(-1) for link in u.agent.robot.links]).long())
    n = max(1, len(seg))
    return dict(target=float(target.sum()) / n, robot=float(robot.sum()) / n,
                neighbours=float((~target & ~robot).sum()) / n)  # fmt: skip


def _chamfer_mm(a: torch.Tensor, b: torch.Tensor) -> float:
    d = torch.cdist(a, b)
    return 500.0 * float(d.min(1).values.mean() + d.min(0).values.mean())


def compare(u, student: bool) -> dict:
    info = u.get_info()
    raw = sensor_data_to_pointcloud(u._get_obs_with_sensor_data(info), u._sensors)["pointcloud"]
    mesh = u.mesh_pointcloud()
    excl = u._exclude_seg_ids.long()
    robot = torch.cat([link.per_scene_id.reshape(-1) for link in u.agent.robot.links]).long()
    ids = torch.unique(torch.cat([excl, robot])) if student else excl
    box = CropBox()

    def kept(pcd):
        xyz = pcd["xyzw"][0, :, :3]
        ok = (pcd["xyzw"][0, :, 3] > 0.5) & ~torch.isin(pcd["segmentation"][0, :, 0].long(), ids)
        return xyz[ok & crop_mask(xyz[None], box, sc.TABLE_HEIGHT)[0]]

    r, m = kept(raw), kept(mesh)
    d = torch.cdist(r, m)
    to_mesh, to_render = d.min(1).values, d.min(0).values
    out = dict(render_points=len(r), mesh_points=len(m),
               render_to_mesh_median_mm=1e3 * float(to_mesh.median()), render_to_mesh_p90_mm=1e3 * float(
                   to_mesh.quantile(0.9)), mesh_to_render_p90_mm=1e3 * float(to_render.quantile(0.9)))  # fmt: skip
    a = process_pointcloud(raw, u.num_points, box, sc.TABLE_HEIGHT, ids)
    b = process_pointcloud(mesh, u.num_points, box, sc.TABLE_HEIGHT, ids)
    out["chamfer_mm"] = _chamfer_mm(a["xyzw"][0, :, :3], b["xyzw"][0, :, :3])
    pa, pb = _parts(u, a["segmentation"][0, :, 0].long()), _parts(u, b["segmentation"][0, :, 0].long())
    for k in pa:
        out[f"{k}_share_render"], out[f"{k}_share_mesh"] = pa[k], pb[k]
    out["_clouds"] = (a["xyzw"][0, :, :3], b["xyzw"][0, :, :3])
    return out


def picture(clouds, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(9, 8))
    for col, (name, xyz) in enumerate(zip(("rendered", "mesh (no rendering)"), clouds, strict=True)):
        p = xyz.numpy()
        axes[0, col].scatter(p[:, 0], p[:, 1], s=2, c=p[:, 2], cmap="viridis")
        axes[0, col].set_title(f"{name}: top view (x, y)")
        axes[0, col].set_aspect("equal")
        axes[1, col].scatter(p[:, 0], p[:, 2], s=2, c=p[:, 1], cmap="viridis")
        axes[1, col].set_title(f"{name}: side view (x, z)")
        axes[1, col].set_aspect("equal")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=["D8", "R8", "Irregular"])
    p.add_argument("--scenes", type=int, default=20)
    p.add_argument("--steps", type=int, default=40, help="random actions before the comparison")
    p.add_argument("--student", action="store_true", help="processed clouds without the robot (the student's)")
    p.add_argument("--png", default=None, help="a picture of the first scene's two processed clouds")
    a = p.parse_args()
    torch.set_num_threads(1)
    for task in a.tasks:
        env = gym.make(f"DexSinGrasp-{task}", obs_mode="pointcloud", render_backend="cpu")
        u = env.unwrapped
        rows = []
        for s in range(a.scenes):
            env.reset(seed=s)
            gen = torch.Generator().manual_seed(s)
            for _ in range(a.steps):
                env.step(torch.rand(1, 22, generator=gen) * 2 - 1)
            rows.append(compare(u, a.student))
            if a.png and s == 0 and task == a.tasks[0]:
                picture(rows[0]["_clouds"], a.png)
        env.close()
        keys = [k for k in rows[0] if not k.startswith("_")]
        mean = {k: float(np.mean([r[k] for r in rows])) for k in keys}
        worst = max(r["chamfer_mm"] for r in rows)
        print(f"{task} ({a.scenes} scenes): " + ", ".join(f"{k} {v:.3f}" for k, v in mean.items())
              + f"; worst chamfer {worst:.2f} mm", flush=True)


if __name__ == "__main__":
    main()
