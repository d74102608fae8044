"""Demo: the shipped D-8 teacher singulates and lifts; a video, its SR line and a point-cloud picture.

    python scripts/demo.py                       # outputs/demo/{video .mp4, trajectory .h5/.json, pointcloud.png}
    python scripts/demo.py --task SO --seed 3 --out outputs/demo_so --policy ckpt:checkpoints/teacher_SO.pt
    python scripts/demo.py --policy topdown      # the straight top-down grasp, which D-8 defeats

The hand runs ``--policy`` (any evaluator spec; default the shipped learned teacher
``checkpoints/teacher_D8.pt``, on the 168-D state and the env's default hand: a clone of ``scripted-locked``,
which tips the +x and -x neighbours over, then grasps the target and lifts it to the goal, with PPO's residual
on top that does it in about half the steps). Then ``--sr-episodes`` seeded episodes
(``scripts/evaluate.py``'s evaluator, seeds from 0) give the SR / AS line. The video is ManiSkill's
RecordEpisode output (the CPU renderer works).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import matplotlib
import numpy as np
import torch
from mani_skill.utils.wrappers.record import RecordEpisode

import dexsingrasp_ms
from dexsingrasp_ms.eval.runner import EvalConfig, evaluate_task
from dexsingrasp_ms.hand_options import make_env_for
from dexsingrasp_ms.io_utils import atomic_output
from dexsingrasp_ms.policies.specs import make_policy

DEFAULT_POLICY = "ckpt:" + str(Path(__file__).resolve().parent.parent / "checkpoints" / "teacher_D8.pt")

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def save_pointcloud_png(xyz: np.ndarray, rgb: np.ndarray, path: Path, title: str):
    fig = plt.figure(figsize=(10, 5))
    for i, (elev, azim) in enumerate([(35, -60), (89, -90)]):
        ax = fig.add_subplot(1, 2, i + 1, projection="3d")
        ax.scatter(xyz[:, 0], xyz[:, 1], xyz[:, 2], c=rgb / 255.0, s=3)
        ax.view_init(elev, azim)
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        ax.set_zlabel("z")
        ax.set_title(f"{title} ({'side' if i == 0 else 'top'} view)")
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="D8", choices=list(dexsingrasp_ms.TASKS))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="outputs/demo")
    parser.add_argument("--policy", default=DEFAULT_POLICY, help="policy spec (default: the shipped D-8 teacher)")
    parser.add_argument("--sr-episodes", type=int, default=10, help="seeded episodes of the SR line (0: none)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env_id = f"DexSinGrasp-{args.task}"

    policy = make_policy(args.policy, 1)
    # the env options the policy was made for (its hand, the rotation action, the student's point clouds; the
    # shipped D-8 teacher: the defaults)
    env_kwargs = dict(obs_mode="state", num_envs=1, sim_backend="physx_cpu", render_mode="rgb_array")
    env_kwargs.update(getattr(policy, "env_kwargs", None) or {})
    env = make_env_for(policy, args.task, **env_kwargs)
    name = f"{env_id}_seed{args.seed}"
    env = RecordEpisode(env, str(out), save_trajectory=True, save_video=True, trajectory_name=name, video_fps=30)
    obs, _ = env.reset(seed=args.seed)
    policy.reset()
    steps = 0
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        steps += 1
        if terminated.any() or truncated.any():
            break
    success = bool(info["success"][0])
    first = int(info["first_success_step"][0])
    env.close()
    print(f"{env_id} seed {args.seed} ({args.policy}): success={success} first_success_step={first} steps={steps}")
    if args.sr_episodes > 0:
        res = evaluate_task(args.task, policy, EvalConfig(episodes=args.sr_episodes, progress=False))
        print(f"{env_id} {args.policy}: SR {res['sr']:.0f}% AS {res['as']:.1f} over {res['episodes']} seeded episodes "
              f"(seeds 0..{res['episodes'] - 1})")

    pc_env = gym.make(env_id, obs_mode="pointcloud", num_envs=1, sim_backend="physx_cpu")
    pc_obs, _ = pc_env.reset(seed=args.seed)
    pcd = pc_obs["pointcloud"]
    xyz = pcd["xyzw"][0, :, :3].numpy()
    rgb = pcd["rgb"][0].numpy().astype(np.float32)
    save_pointcloud_png(xyz, rgb, out / "pointcloud.png", f"{env_id}, {len(xyz)} points")
    pc_env.close()
    print(f"wrote {sorted(p.name for p in out.iterdir())} to {out}")


if __name__ == "__main__":
    main()
