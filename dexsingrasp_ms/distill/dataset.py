"""Teacher data as training sets: clouds for the autoencoder, 275-D trajectories for the student.

The student's observation at step t is ``[student_state_t (147), encoder(cloud_t) (128)]``: the same
pieces the env computes with ``student_obs`` / ``student_encoder`` (stored clouds are fp16; the
encoder sees them as fp32, measured from the table top like the env does). Its target is the
teacher's mean action at t. A trajectory of T steps uses observations 0..T-1 (the stored T + 1st
observation is the one after the last action).
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass

import numpy as np
import torch

from dexsingrasp_ms import scene_config as sc
from dexsingrasp_ms.cloud_encoder import encode_clouds
from dexsingrasp_ms.distill import trajectories as tj
from dexsingrasp_ms.envs.observation import STUDENT_DIM, STUDENT_STATE_DIM


def _episodes(root, obs_keys=tj.OBS_KEYS):
    """(task, Episode) for every episode of every chunk under ``root`` (a folder or a list of them)."""
    roots = [root] if isinstance(root, (str, os.PathLike)) else list(root)
    chunks = [c for r in roots for c in tj.find_chunks(str(r))]
    if not chunks:
        raise tj.DatasetError(f"{root}: no teacher-data chunks (<task>_<first>.json + .h5) found")
    for path in chunks:
        task = tj.read_chunk_meta(path)["dexsingrasp"].get("task", "?")
        for ep in tj.read_chunk(path, obs_keys=obs_keys):
            yield task, ep


def load_clouds(root, max_clouds: int | None = None, stride: int = 1, seed: int = 0) -> torch.Tensor:
    """(M, N, 3) float32 clouds of the teacher data under ``root`` (every ``stride``-th step of each
    episode, then at most ``max_clouds`` of them drawn with ``seed``), z measured from the table."""
    clouds = [ep.obs["pointcloud"][::stride] for _, ep in _episodes(root, obs_keys=("pointcloud",))]
    allc = torch.from_numpy(np.concatenate(clouds).astype(np.float32))
    if max_clouds is not None and len(allc) > max_clouds:
        g = torch.Generator().manual_seed(seed)
        allc = allc[torch.randperm(len(allc), generator=g)[:max_clouds]]
    return allc - allc.new_tensor([0.0, 0.0, sc.TABLE_HEIGHT])


def load_cloud_steps(root, stride: int = 1) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Student states (M, 147), raw clouds (M, N, 3; float16, z from the table top) and teacher
    labels (M, 22) of every ``stride``-th step under ``root``: the training data of a student whose
    encoder is trained with it (:mod:`dexsingrasp_ms.distill.finetune`)."""
    states, clouds, labels = [], [], []
    for task, ep in _episodes(root, obs_keys=("student_state", "pointcloud")):
        t = ep.length
        state = ep.obs["student_state"][:t:stride]
        if state.shape[1] != STUDENT_STATE_DIM:
            raise tj.DatasetError(
                f"{root}: episode {ep.episode_id} of {task} has {state.shape[1]}-D student pieces, "
                f"expected {STUDENT_STATE_DIM}"
            )
        states.append(torch.from_numpy(state.astype(np.float32)))
        c = ep.obs["pointcloud"][:t:stride].astype(np.float32) - np.float32([0.0, 0.0, sc.TABLE_HEIGHT])
        clouds.append(torch.from_numpy(c.astype(np.float16)))
        labels.append(torch.from_numpy(ep.teacher_mean_action[::stride].astype(np.float32)))
    return torch.cat(states), torch.cat(clouds), torch.cat(labels)


def load_first_steps(root) -> tuple[torch.Tensor, list[torch.Tensor], list[torch.Tensor], list[str], list[int]]:
    """Every episode's first cloud (M, N, 3; float32, z from the table top), its teacher labels and executed
    actions (lists of (T_i, 22)), task and seed: the data of a routed student's turn classifier
    (:mod:`dexsingrasp_ms.distill.turn_router`)."""
    clouds, labels, executed, tasks, seeds = [], [], [], [], []
    for task, ep in _episodes(root, obs_keys=("pointcloud",)):
        clouds.append(torch.from_numpy(ep.obs["pointcloud"][0].astype(np.float32)))
        labels.append(torch.from_numpy(ep.teacher_mean_action.astype(np.float32)))
        executed.append(torch.from_numpy(ep.actions.astype(np.float32)))
        tasks.append(task)
        seeds.append(ep.seed)
    xyz = torch.stack(clouds)
    return xyz - xyz.new_tensor([0.0, 0.0, sc.TABLE_HEIGHT]), labels, executed, tasks, seeds


@dataclass
class StudentDataset:
    """Per-trajectory tensors: ``obs[i]`` (T_i, 275), ``actions[i]`` (T_i, 22)."""

    obs: list[torch.Tensor]
    actions: list[torch.Tensor]
    tasks: list[str]
    seeds: list[int]

    def __len__(self) -> int:
        return len(self.obs)

    @property
    def num_steps(self) -> int:
        return int(sum(len(o) for o in self.obs))

    def summary(self) -> dict:
        per_task: dict[str, int] = {}
        for t in self.tasks:
            per_task[t] = per_task.get(t, 0) + 1
        return dict(trajectories=len(self), steps=self.num_steps, per_task=per_task)

    def normalizer(self, min_std: float = 0.02) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and std over all steps (the student's input normaliser), std at least ``min_std``.

        The floor matters: pieces that barely vary in the teacher data (the ignored palm-rotation
        actions in ``prev_action``, the palm's Euler angles) would otherwise be scaled by ~1000, and
        the student's own small deviations there would feed back as huge inputs."""
        x = torch.cat(self.obs)
        return x.mean(0), x.std(0).clamp(min=min_std)


def build_student_dataset(root, encoder, max_trajectories: int | None = None, progress: bool = True):
    """Read the teacher data under ``root`` (a folder or a list of folders) and encode every step's
    cloud with the frozen ``encoder``."""
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(desc="encoding clouds", unit="traj", file=sys.stderr, dynamic_ncols=True)
    obs, acts, tasks, seeds = [], [], [], []
    try:
        for task, ep in _episodes(root):
            if max_trajectories is not None and len(obs) >= max_trajectories:
                break
            t = ep.length
            state = torch.from_numpy(ep.obs["student_state"][:t].astype(np.float32))
            if state.shape[1] != STUDENT_STATE_DIM:
                raise tj.DatasetError(
                    f"{root}: episode {ep.episode_id} of {task} has {state.shape[1]}-D student pieces, "
                    f"expected {STUDENT_STATE_DIM}"
                )
            feat = encode_clouds(encoder, ep.obs["pointcloud"][:t])
            obs.append(torch.cat([state, feat], dim=1))
            acts.append(torch.from_numpy(ep.teacher_mean_action.astype(np.float32)))
            tasks.append(task)
            seeds.append(ep.seed)
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    assert all(o.shape[1] == STUDENT_DIM for o in obs)
    return StudentDataset(obs, acts, tasks, seeds)


def trajectory_batch(ds: StudentDataset, idx: list[int]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Trajectories ``idx`` padded to the longest: obs (B, T, 275), actions (B, T, A), mask (B, T)."""
    t = max(len(ds.obs[i]) for i in idx)
    a_dim = ds.actions[idx[0]].shape[1]
    obs = torch.zeros(len(idx), t, STUDENT_DIM)
    act = torch.zeros(len(idx), t, a_dim)
    mask = torch.zeros(len(idx), t, dtype=torch.bool)
    for b, i in enumerate(idx):
        n = len(ds.obs[i])
        obs[b, :n], act[b, :n], mask[b, :n] = ds.obs[i], ds.actions[i], True
    return obs, act, mask
