"""checkpoints/MANIFEST.json lists every shipped file, truthfully; each listed file loads and runs on the env of
its task and hand, and those on the env defaults run on ``gym.make(task)`` with no options."""

import hashlib
import json
import os
import sys

import gymnasium as gym
import pytest
import torch

import dexsingrasp_ms
from dexsingrasp_ms.hand_options import check_env, hand_of_options
from dexsingrasp_ms.policies.specs import make_policy

ROOT = os.path.join(os.path.dirname(__file__), "..")
MANIFEST = json.load(open(os.path.join(ROOT, "checkpoints", "MANIFEST.json")))
ENTRIES = MANIFEST["files"]


def test_every_shipped_file_is_listed_once_with_its_hash():
    listed = [e["file"] for e in ENTRIES]
    assert len(listed) == len(set(listed))
    on_disk = sorted(f"checkpoints/{f}" for f in os.listdir(os.path.join(ROOT, "checkpoints")) if f.endswith(".pt"))
    assert sorted(listed) == on_disk
    for e in ENTRIES:
        assert hashlib.sha256(open(os.path.join(ROOT, e["file"]), "rb").read()).hexdigest() == e["sha256"], e["file"]


def test_the_manifest_is_what_its_writer_reads_from_the_files():
    sys.path.insert(0, os.path.join(ROOT, "scripts"))
    try:
        from write_manifest import describe
    finally:
        sys.path.pop(0)
    from pathlib import Path

    for e in ENTRIES:
        fresh = describe(Path(ROOT) / e["file"])
        assert {k: v for k, v in fresh.items() if k != "test"} == {k: v for k, v in e.items() if k != "test"}


@pytest.mark.parametrize("entry", ENTRIES, ids=[e["file"].split("/")[-1] for e in ENTRIES])
def test_a_listed_file_loads_and_runs_on_its_task_and_hand(entry):
    policy = make_policy(entry["spec"].replace("checkpoints/", os.path.join(ROOT, "checkpoints") + "/"), 1)
    assert hand_of_options(policy.env_kwargs) == hand_of_options(entry["hand"])
    kwargs = dict(render_backend="cpu") if entry["observation"] == "pointcloud" else dict(render_backend="none")
    # the defaults of the hand (a student also needs the point clouds it reads, which check_env checks too)
    seen = dict(obs_mode="pointcloud") if entry["observation"] == "pointcloud" else {}
    defaults = gym.make(dexsingrasp_ms.tasks.env_id(entry["task"]), **kwargs, **seen)
    try:
        if entry["default_hand"]:
            check_env(policy, defaults)
        else:
            with pytest.raises(ValueError, match="make_env_for"):
                check_env(policy, defaults)
    finally:
        defaults.close()
    env = dexsingrasp_ms.make_env_for(policy, entry["task"], **kwargs)
    try:
        obs, _ = env.reset(seed=0)
        policy.reset()
        action = policy(obs)
        assert action.shape[-1] == env.action_space.shape[-1] and torch.isfinite(action).all()
        env.step(action)
    finally:
        env.close()
