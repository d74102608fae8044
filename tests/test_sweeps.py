"""Ray sweeps (evaluation and teacher-data collection) equal the local runs, also when a worker dies.

A local Ray instance with 2 CPUs; Ray is the optional ``distributed`` extra (the test extra has it)."""

from __future__ import annotations

import glob
import json
import os
import signal
import threading
import time

import h5py
import numpy as np
import pytest

ray = pytest.importorskip("ray")

from dexsingrasp_ms.distill.collect import CollectConfig, collect, collect_on_ray  # noqa: E402
from dexsingrasp_ms.eval.runner import EvalConfig, evaluate  # noqa: E402
from dexsingrasp_ms.eval.sweep import Chunk, evaluate_on_ray, merge_chunks, plan_chunks  # noqa: E402

TIMING_KEYS = ("wall_time_s", "created")


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, object_store_memory=256 * 1024**2)
    yield ray
    ray.shutdown()


def _strip(run: dict) -> dict:
    """A run record without its timings (the only fields a sweep may change)."""
    out = {k: v for k, v in run.items() if k not in TIMING_KEYS}
    out["tasks"] = {t: {k: v for k, v in r.items() if k not in TIMING_KEYS} for t, r in run["tasks"].items()}
    return out


def test_plan_and_merge_check_every_episode_once():
    chunks = plan_chunks([("S", "scripted")], ["SO", "D4"], episodes=7, chunk_size=3)
    assert [(c.task, c.start, c.count) for c in chunks] == [
        ("SO", 0, 3), ("SO", 3, 3), ("SO", 6, 1), ("D4", 0, 3), ("D4", 3, 3), ("D4", 6, 1)
    ]  # fmt: skip
    cfg = EvalConfig(episodes=4, seed_offset=10)

    def part(seeds, firsts):
        return dict(task="SO", seeds=seeds, first_success_step=firsts, max_episode_steps=300, wall_time_s=1.0)

    merged = merge_chunks([part([12, 13], [-1, 40]), part([10, 11], [20, 30])], cfg, "S", "scripted")
    assert merged["seeds"] == [10, 11, 12, 13] and merged["first_success_step"] == [20, 30, -1, 40]
    assert merged["sr"] == 75.0 and merged["as"] == (20 + 30 + 300 + 40) / 4 and merged["wall_time_s"] == 2.0
    with pytest.raises(RuntimeError, match=r"missing \[12, 13\]"):
        merge_chunks([part([10, 11], [1, 2])], cfg, "S", "scripted")
    with pytest.raises(RuntimeError, match=r"duplicated or foreign \[11\]"):
        merge_chunks([part([10, 11], [1, 2]), part([11, 12, 13], [1, 2, 3])], cfg, "S", "scripted")
    assert Chunk("S", "scripted", "SO", 0, 3).count == 3


def test_ray_evaluation_sweep_equals_the_local_run(local_ray, tmp_path):
    """2 tasks x 10 seeds, chunks of 3 (uneven on purpose): same records and the same files."""
    cfg = EvalConfig(episodes=10, progress=False)
    local = evaluate("scripted", ["SO", "D4"], cfg, method="Scripted", out_dir=str(tmp_path / "local"), log=None)
    (swept,) = evaluate_on_ray([("Scripted", "scripted")], ["SO", "D4"], cfg, chunk_size=3,
                               out_dirs={"Scripted": str(tmp_path / "ray")}, log=None)  # fmt: skip
    assert _strip(swept) == _strip(local)
    assert len(set(local["tasks"]["D4"]["first_success_step"])) > 1  # a non-trivial comparison
    assert _strip(json.loads((tmp_path / "local" / "results.json").read_text())) == _strip(
        json.loads((tmp_path / "ray" / "results.json").read_text())
    )
    for name in ("SO.json", "D4.json"):
        a, b = (json.loads((tmp_path / d / name).read_text()) for d in ("local", "ray"))
        a.pop("wall_time_s"), b.pop("wall_time_s")
        assert a == b, name


def _parent(pid: int) -> int:
    with open(f"/proc/{pid}/stat") as f:
        return int(f.read().rsplit(")", 1)[1].split()[1])


def _is_ours(pid: int) -> bool:
    """Whether ``pid`` descends from this test process (our local Ray started its workers), so that
    a sweep of another Ray session on the same machine is never touched."""
    me = os.getpid()
    while pid > 1:
        if pid == me:
            return True
        pid = _parent(pid)
    return False


def _eval_chunk_pids() -> list[int]:
    """Our Ray's worker processes that are running an evaluation chunk now."""
    pids = []
    for path in glob.glob("/proc/[0-9]*/cmdline"):
        try:
            with open(path, "rb") as f:
                if f.read().startswith(b"ray::_eval_chunk") and _is_ours(int(path.split("/")[2])):
                    pids.append(int(path.split("/")[2]))
        except (OSError, ValueError, IndexError):
            continue
    return pids


def test_a_worker_killed_mid_sweep_loses_and_duplicates_nothing(local_ray):
    cfg = EvalConfig(episodes=6, progress=False)
    local = evaluate("scripted", ["D4"], cfg, method="Scripted", log=None)
    out: dict = {}

    def run():
        out["run"] = evaluate_on_ray([("Scripted", "scripted")], ["D4"], cfg, chunk_size=3, log=None)[0]

    sweep = threading.Thread(target=run)
    sweep.start()
    killed, deadline = None, time.time() + 120
    while killed is None and time.time() < deadline and sweep.is_alive():
        pids = _eval_chunk_pids()
        if pids:
            time.sleep(1.0)  # well inside the chunk's first episode
            os.kill(pids[0], signal.SIGKILL)
            killed = pids[0]
        time.sleep(0.05)
    sweep.join(timeout=300)
    assert killed is not None, "no worker was seen running a chunk"
    assert not sweep.is_alive() and "run" in out
    assert _strip(out["run"]) == _strip(local)


def _h5_tree(path) -> dict:
    out = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda name, obj: out.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None)
    return out


def test_ray_collection_writes_the_local_files(local_ray, tmp_path):
    """D-4 with the scripted teacher, 2 episodes in chunks of 1 attempt: same chunk files, same data."""
    base = dict(episodes=2, mix={"D4": 1.0}, chunk_size=1, progress=False)
    a = collect(CollectConfig(out_dir=str(tmp_path / "local"), **base), log=None)
    b = collect_on_ray(CollectConfig(out_dir=str(tmp_path / "ray"), **base), log=None)
    assert {k: v for k, v in a.items() if k != "_wall_time_s"} == {k: v for k, v in b.items() if k != "_wall_time_s"}
    names = sorted(os.listdir(tmp_path / "local" / "D4"))
    assert names == sorted(os.listdir(tmp_path / "ray" / "D4")) and len(names) >= 4
    for name in names:
        pa, pb = tmp_path / "local" / "D4" / name, tmp_path / "ray" / "D4" / name
        if name.endswith(".json"):
            ja, jb = json.loads(pa.read_text()), json.loads(pb.read_text())
            assert ja == jb, name
        else:
            ta, tb = _h5_tree(pa), _h5_tree(pb)
            assert ta.keys() == tb.keys() and ta
            for k in ta:
                np.testing.assert_array_equal(ta[k], tb[k], err_msg=f"{name}:{k}")


@pytest.mark.slow
def test_a_dagger_run_collected_on_ray_labels_the_same_steps(local_ray, tmp_path):
    """``DaggerConfig.ray``: each round's chunks run as Ray tasks; the rounds hold the in-process run's episodes."""
    from dexsingrasp_ms.distill.dagger import DaggerConfig, train_dagger

    root = os.path.join(os.path.dirname(__file__), "..", "checkpoints")
    base = dict(
        mix={"D4": 1.0}, teachers={"D4": f"ckpt:{root}/teacher_D4.pt"}, rounds=1, round0_episodes=1, round_episodes=2,
        chunk_size=1, encoder=f"{root}/student_locked.pt", hidden=(32, 32), bc_steps=10, bc_batch=32, progress=False,
    )  # fmt: skip
    here = train_dagger(DaggerConfig(out_dir=str(tmp_path / "here"), **base), log=lambda *_: None)["history"]
    there = train_dagger(DaggerConfig(out_dir=str(tmp_path / "ray"), ray="local", **base), log=lambda *_: None)
    keys = ("round", "episodes", "labelled_steps", "rollout_sr", "total_steps")
    assert [{k: h[k] for k in keys} for h in there["history"]] == [{k: h[k] for k in keys} for h in here]
    assert all(h["round_s"] >= h["collect_s"] + h["train_s"] for h in here)
    for r in ("round_000", "round_001"):
        names = sorted(os.listdir(tmp_path / "here" / "rounds" / r / "D4"))
        assert names == sorted(os.listdir(tmp_path / "ray" / "rounds" / r / "D4")) and names
