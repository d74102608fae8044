"""The paper tables: published numbers beside ours, content-keyed cache, safe imports, the Multi-Stage
row's singulation-only expert."""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import time
from pathlib import Path

import pytest
import torch

from dexsingrasp_ms.envs.observation import OBS_SLICES
from dexsingrasp_ms.eval.paper import ROWS, TABLES, markdown, side_by_side
from dexsingrasp_ms.policies.specs import make_policy

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("paper_tables", ROOT / "scripts" / "paper_tables.py")
pt = importlib.util.module_from_spec(spec)
spec.loader.exec_module(pt)


def test_every_table_has_the_papers_numbers_and_our_rows():
    dense = TABLES["dense"]
    assert dense.sr["Ours (Teacher)"] == (98, 99, 97) and dense.steps["Ours (Teacher)"] == (100, 115, 138)
    assert TABLES["random"].sr["GraspReward-Only"] == (73, 61, 33)
    curriculum = TABLES["curriculum"]
    assert curriculum.sr["Training from scratch"] == (90, 75, 97, 74, 26, 0) and not curriculum.steps
    for name, table in TABLES.items():
        assert all(len(v) == len(table.tasks) for v in [*table.sr.values(), *table.steps.values()]), name
        for row in ROWS[name]:
            assert row.paper is None or row.paper in table.sr, (name, row.name)
            assert set(row.specs) <= set(table.tasks) and (row.specs or row.missing), (name, row.name)


def test_cells_read_ours_then_the_papers():
    res = {("Ours (Teacher)", "D4"): dict(sr=95.0, **{"as": 189.85})}
    rows = {r["method"]: r for r in side_by_side("dense", res)}
    assert rows["Ours (Teacher)"]["D4 SR"] == "95 (98)" and rows["Ours (Teacher)"]["D4 AS"] == "190 (100)"
    assert rows["Ours (Teacher)"]["D6 SR"] == "— (99)"
    assert rows["Scripted controller (ours)"]["D4 SR"] == "—"  # a row of ours only: no paper number
    text = markdown("random", {})
    assert "R-n stages" in text and "| Ours (Teacher) | — (97) |" in text


def test_cache_keys_follow_the_tasks_arrangements(tmp_path, monkeypatch):
    """A cell cached on other R-n arrangements is not reused: the key holds the task's data file."""
    from dexsingrasp_ms import tasks

    before = pt.cell_key("scripted", "R4", 100)
    dense = pt.cell_key("scripted", "D4", 100)
    other = tmp_path / "other.npz"
    other.write_bytes(b"other arrangements")
    monkeypatch.setattr(tasks, "RANDOM_DATA", other)
    assert pt.cell_key("scripted", "R4", 100) != before
    assert pt.cell_key("scripted", "D4", 100) == dense  # D-n reads no data file


def test_cache_keys_follow_file_content_and_imports_refuse_stale_results(tmp_path):
    a, b = tmp_path / "a.pt", tmp_path / "b.pt"
    a.write_bytes(b"weights-1")
    shutil.copy(a, b)
    assert pt.spec_files(f"multistage:scripted-singulation,{a},0.16") == [str(a)]
    assert pt.spec_files(f"multistage:{a},ckpt:{b}") == [str(a), str(b)]
    assert pt.cell_key(f"ckpt:{a}", "D4", 100) == pt.cell_key(f"ckpt:{b}", "D4", 100)  # same bytes, same cell
    assert pt.cell_key(f"ckpt:{a}", "D4", 100) != pt.cell_key(f"ckpt:{a}", "D6", 100)
    b.write_bytes(b"weights-2")
    assert pt.cell_key(f"ckpt:{a}", "D4", 100) != pt.cell_key(f"ckpt:{b}", "D4", 100)
    with pytest.raises(FileNotFoundError):
        pt.cell_key(f"ckpt:{tmp_path / 'missing.pt'}", "D4", 100)
    res = dict(policy=f"ckpt:{a}", episodes=2, seeds=[0, 1], sr=50.0, **{"as": 200.0})
    old = tmp_path / "old.json"
    old.write_text(json.dumps(dict(created="2000-01-01T00:00:00", tasks={"D4": res})))
    new = tmp_path / "new.json"
    new.write_text(json.dumps(dict(created=time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime(time.time() + 60)),
                                   tasks={"D4": res})))  # fmt: skip
    cache = tmp_path / "cache"
    os.makedirs(cache)
    assert pt.import_results([str(old)], str(cache)) == 0  # older than the checkpoint: refused
    assert pt.import_results([str(new)], str(cache)) == 1
    cached = json.loads((cache / f"{pt.cell_key(f'ckpt:{a}', 'D4', 2)}.json").read_text())
    assert cached["sr"] == 50.0 and cached["imported_from"] == str(new)
    missing, broken = tmp_path / "nope" / "results.json", tmp_path / "broken.json"
    broken.write_text("{not json")
    for bad, what in ((missing, "no results file"), (broken, "not a results JSON")):
        with pytest.raises(SystemExit, match=what) as e:
            pt.import_results([str(bad)], str(cache))
        assert str(bad) in str(e.value)


def test_the_singulation_only_expert_tips_then_hovers_and_never_grasps():
    import gymnasium as gym

    import dexsingrasp_ms  # noqa: F401

    env = gym.make("DexSinGrasp-D4", obs_mode="state", num_envs=1, sim_backend="physx_cpu", render_backend="none")
    policy = make_policy("scripted-singulation", 1)
    obs, _ = env.reset(seed=3)
    policy.reset()
    z0 = float(obs[0, OBS_SLICES["object_pos"]][2])
    for _ in range(220):
        obs, _, _, _, info = env.step(policy(obs))
    assert policy.phase() == ["grasp_raise"] and not bool(info["success"][0])
    assert float(info["singulation_dist"].max()) > 0.15  # a side neighbour was tipped away
    assert abs(float(obs[0, OBS_SLICES["object_pos"]][2]) - z0) < 0.01  # the target is still on the table
    env.close()
    ms = make_policy("multistage:scripted-singulation,checkpoints/teacher_SO.pt,0.2", 1)
    assert ms.threshold == 0.2 and ms.sing.p.singulation_only and torch.is_tensor(ms(torch.zeros(1, 168)))


def test_a_baseline_row_is_placed_beside_the_papers():
    from dexsingrasp_ms.eval.paper import paper_numbers

    ours = {"D4": dict(sr=25.0, **{"as": 240.0}), "R4": dict(sr=0.0, **{"as": 300.0})}
    lines = paper_numbers("GraspReward-Only", ours)
    assert lines == ["Evaluation on dense arrangements: D4 SR 25 (66) AS 240 (202)",
                     "Evaluation on random arrangements: R4 SR 0 (73) AS 300 (179)"]  # fmt: skip
    assert paper_numbers("Nobody", {"D4": dict(sr=1.0, **{"as": 1.0})}) == []


def test_the_xarm_rows_run_the_hand_on_the_arm():
    from dexsingrasp_ms.policies.specs import spec_env_kwargs

    for table in ("dense", "random"):
        (row,) = [r for r in ROWS[table] if "xArm6" in r.name]
        assert row.paper is None and set(row.specs) == set(TABLES[table].tasks)
        assert all(spec_env_kwargs(s) == {"robot_uids": "xarm6_leap_hand"} for s in row.specs.values())
