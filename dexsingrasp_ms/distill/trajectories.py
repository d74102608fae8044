"""Teacher-data files: ManiSkill's trajectory format (``.h5`` + ``.json``) plus the student's pieces.

One *chunk* holds consecutive episodes of one task and is the pair ``<task>_<first>.h5`` /
``<task>_<first>.json`` (``<first>``: the chunk's first attempt index, 6 digits). Both are written
to temporary files and renamed into place, the ``.json`` last, so a chunk exists exactly when its
``.json`` does; an ``.h5`` without one is an interrupted write and is ignored.

The layout is ManiSkill's (``mani_skill.trajectory.replay_trajectory`` replays it; ``env_id`` carries
the ``dexsingrasp_ms:`` prefix so the replay tool imports our package itself):

* ``traj_<id>/actions`` (T, A) float32, ``terminated`` / ``truncated`` / ``success`` / ``fail`` (T,)
  bool, ``rewards`` (T,) float32;
* ``traj_<id>/env_states/...`` (T + 1, ...) the env's state dict at the reset and after each step
  (actors, articulations, controller targets, task state);
* ``traj_<id>/obs/pointcloud`` (T + 1, 1024, 3) float16: the student's cloud (robot removed);
  ``obs/student_state`` (T + 1, 147) float32: the student's non-visual pieces
  (:data:`~dexsingrasp_ms.envs.observation.STUDENT_STATE_PIECES`); ``obs/state`` (T + 1, 168): the
  teacher's observation;
* ``traj_<id>/teacher_mean_action`` (T, A) float32: the teacher's mean (deterministic) action.

The ``.json`` has ManiSkill's ``env_info`` / ``episodes`` (``episode_id``, ``episode_seed``,
``reset_kwargs``, ``control_mode``, ``elapsed_steps``, ``info``) and our ``dexsingrasp`` block (task,
teacher, attempt range, format version).
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field

import h5py
import numpy as np

from dexsingrasp_ms.io_utils import atomic_output, write_json_atomic

FORMAT_VERSION = 1
CHUNK_RE = re.compile(r"^(?P<task>[A-Za-z0-9]+)_(?P<first>\d{6})\.json$")
STEP_KEYS = ("actions", "teacher_mean_action", "terminated", "truncated", "success", "fail", "rewards")
OBS_KEYS = ("pointcloud", "student_state")


class DatasetError(ValueError):
    """A teacher-data file that is missing pieces, truncated or corrupted (the message names it)."""


@dataclass
class Episode:
    """One recorded episode, numpy arrays as stored (see the module docstring)."""

    episode_id: int
    seed: int
    actions: np.ndarray
    teacher_mean_action: np.ndarray
    rewards: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    success: np.ndarray
    fail: np.ndarray
    obs: dict[str, np.ndarray]
    env_states: dict
    info: dict = field(default_factory=dict)

    @property
    def length(self) -> int:
        return int(self.actions.shape[0])


def chunk_name(task: str, first_attempt: int) -> str:
    return f"{task}_{first_attempt:06d}"


def _write_tree(group: h5py.Group, tree: dict) -> None:
    for k, v in tree.items():
        if isinstance(v, dict):
            _write_tree(group.create_group(k, track_order=True), v)
        else:
            arr = np.asarray(v)
            kw = dict(compression="gzip", compression_opts=4) if arr.ndim >= 2 and arr.nbytes > 65536 else {}
            group.create_dataset(k, data=arr, **kw)


def write_chunk(directory: str, name: str, episodes: list[Episode], env_info: dict, meta: dict) -> tuple[str, str]:
    """Write episodes as ``directory/name.h5`` + ``.json`` atomically; returns both paths."""
    h5_path = os.path.join(directory, name + ".h5")
    json_path = os.path.join(directory, name + ".json")
    with atomic_output(h5_path) as tmp, h5py.File(tmp, "w") as f:
        for ep in episodes:
            g = f.create_group(f"traj_{ep.episode_id}", track_order=True)
            for k in STEP_KEYS:
                g.create_dataset(k, data=getattr(ep, k))
            _write_tree(g.create_group("obs", track_order=True), ep.obs)
            _write_tree(g.create_group("env_states", track_order=True), ep.env_states)
    episodes_json = [
        dict(
            episode_id=ep.episode_id,
            episode_seed=ep.seed,
            reset_kwargs=dict(seed=ep.seed, options={}),
            control_mode=env_info.get("env_kwargs", {}).get("control_mode", "dexsingrasp"),
            elapsed_steps=ep.length,
            info=ep.info,
        )
        for ep in episodes
    ]
    data = dict(
        env_info=env_info,
        source_type="teacher",
        source_desc=meta.get("teacher", ""),
        episodes=episodes_json,
        dexsingrasp=dict(format_version=FORMAT_VERSION, **meta),
    )
    write_json_atomic(json_path, data)
    return h5_path, json_path


# --------------------------------------------------------------------------------------- reading
def read_json(path: str) -> dict:
    try:
        with open(path) as f:
            data = json.load(f)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DatasetError(f"{path}: cannot read JSON ({e})") from e
    if not isinstance(data, dict):
        raise DatasetError(f"{path}: not a JSON object")
    return data


def find_chunks(root: str) -> list[str]:
    """Sorted ``.json`` paths of the complete chunks under ``root`` (a folder, searched recursively,
    or one chunk's ``.json`` / ``.h5``)."""
    if os.path.isfile(root):
        path = root[:-3] + ".json" if root.endswith(".h5") else root
        if not os.path.isfile(path):
            raise DatasetError(f"{root}: no chunk metadata file {path}")
        return [path]
    if not os.path.isdir(root):
        raise FileNotFoundError(f"teacher data {root!r} does not exist")
    out = []
    for d, _, files in os.walk(root):
        out += [os.path.join(d, f) for f in files if CHUNK_RE.match(f)]
    return sorted(out)


def read_chunk_meta(json_path: str) -> dict:
    """The chunk's ``.json``, checked: ManiSkill keys and our ``dexsingrasp`` block."""
    data = read_json(json_path)
    for key in ("env_info", "episodes", "dexsingrasp"):
        if key not in data:
            raise DatasetError(f"{json_path}: chunk metadata lacks {key!r}")
    version = data["dexsingrasp"].get("format_version")
    if version != FORMAT_VERSION:
        raise DatasetError(f"{json_path}: format_version {version!r}, this code reads {FORMAT_VERSION}")
    return data


def _read_tree(group: h5py.Group) -> dict:
    return {k: (_read_tree(v) if isinstance(v, h5py.Group) else v[()]) for k, v in group.items()}


def read_chunk(json_path: str, obs_keys=OBS_KEYS, env_states: bool = False) -> list[Episode]:
    """Every episode of one chunk, validated; errors are :class:`DatasetError` naming the file."""
    meta = read_chunk_meta(json_path)
    h5_path = json_path[: -len(".json")] + ".h5"
    if not os.path.isfile(h5_path):
        raise DatasetError(f"{h5_path}: missing (its metadata {json_path} exists)")
    out = []
    try:
        f = h5py.File(h5_path, "r")
    except OSError as e:
        raise DatasetError(f"{h5_path}: cannot open trajectory file, truncated or corrupted ({e})") from e
    with f:
        for ep in meta["episodes"]:
            tid = f"traj_{ep['episode_id']}"
            where = f"{h5_path} [{tid}]"
            if tid not in f:
                raise DatasetError(f"{where}: listed in {json_path} but not in the file")
            g = f[tid]
            try:
                steps = {k: g[k][()] for k in STEP_KEYS}
                obs = {k: g["obs"][k][()] for k in obs_keys}
                states = _read_tree(g["env_states"]) if env_states else {}
            except KeyError as e:
                raise DatasetError(f"{where}: missing dataset {e}") from e
            except OSError as e:
                raise DatasetError(f"{where}: unreadable data, truncated or corrupted ({e})") from e
            t = steps["actions"].shape[0]
            for k, v in steps.items():
                if v.shape[0] != t:
                    raise DatasetError(f"{where}: {k} has {v.shape[0]} steps, actions have {t}")
            for k, v in obs.items():
                if v.shape[0] != t + 1:
                    raise DatasetError(f"{where}: obs/{k} has {v.shape[0]} entries, expected {t + 1} (steps + 1)")
                if not np.isfinite(v).all():
                    raise DatasetError(f"{where}: obs/{k} contains NaN or inf")
            if not np.isfinite(steps["teacher_mean_action"]).all():
                raise DatasetError(f"{where}: teacher_mean_action contains NaN or inf")
            out.append(
                Episode(
                    episode_id=int(ep["episode_id"]), seed=int(ep["episode_seed"]), obs=obs, env_states=states,
                    info=ep.get("info", {}), **steps,
                )
            )  # fmt: skip
    return out
