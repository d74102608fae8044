"""The curriculum runner: stage order, warm starts, per-stage budgets, teachers, resume after an
interruption (with a stub trainer), and one real run of 0-1 PPO iterations per stage.

The real run uses the D stages (SO, D-4, D-6, D-8) only when the R-n data file
(dexsingrasp_ms/clutter/data/random_arrangements.npz) is missing, and all seven stages otherwise."""

import json
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch

from dexsingrasp_ms.policies.checkpoint import load_checkpoint
from dexsingrasp_ms.rl import PPOConfig
from dexsingrasp_ms.rl import curriculum as cur
from dexsingrasp_ms.rl.curriculum import CurriculumConfig, run_curriculum
from dexsingrasp_ms.rl.teacher import TeacherConfig


class StubTrainer:
    """Records each stage's PPOConfig and writes a fake best.pt (its content names the stage)."""

    def __init__(self, fail_on: str | None = None):
        self.calls: list[PPOConfig] = []
        self.fail_on = fail_on

    def __call__(self, cfg: PPOConfig | TeacherConfig):
        self.calls.append(cfg)
        ckpt = Path(cfg.run_dir) / "checkpoints"
        ckpt.mkdir(parents=True, exist_ok=True)
        (ckpt / "latest.pt").write_text(f"{cfg.env_id} partial")
        if cfg.env_id.endswith(self.fail_on or "-"):
            self.fail_on = None
            raise KeyboardInterrupt  # killed mid-stage
        (ckpt / "best.pt").write_text(cfg.env_id)
        iteration = getattr(cfg, "iterations", 0)
        return SimpleNamespace(best=ckpt / "best.pt", iteration=iteration, best_eval={"success_rate": 0.5})


def test_walks_all_stages_with_warm_starts_and_writes_teachers(tmp_path):
    stub = StubTrainer()
    cfg = CurriculumConfig(run_dir=str(tmp_path), iterations=7, stage_iterations={"D8": 11}, init_from="pre.pt",
                           ppo=PPOConfig(num_envs=3))  # fmt: skip
    state = run_curriculum(cfg, train_fn=stub, require_random_data=False)
    stages = ["SO", "D4", "D6", "D8", "R4", "R6", "R8"]
    assert [c.env_id for c in stub.calls] == [f"DexSinGrasp-{s}" for s in stages]
    assert [c.iterations for c in stub.calls] == [7, 7, 7, 11, 7, 7, 7]
    assert all(c.num_envs == 3 and not c.resume for c in stub.calls)
    assert stub.calls[0].init_from == "pre.pt"
    for prev, call in zip(stub.calls, stub.calls[1:], strict=False):
        assert call.init_from == str(Path(prev.run_dir) / "checkpoints" / "best.pt")
    assert [Path(c.run_dir).name for c in stub.calls] == [f"{i:02d}_{s}" for i, s in enumerate(stages)]
    assert (tmp_path / "teacher_D8.pt").read_text() == "DexSinGrasp-D8"
    assert (tmp_path / "teacher_R8.pt").read_text() == "DexSinGrasp-R8"
    on_disk = json.loads((tmp_path / cur.STATE_FILE).read_text())
    assert on_disk == state and list(state["completed"]) == stages and state["current"] is None
    # running it again does nothing
    again = StubTrainer()
    run_curriculum(cfg, train_fn=again, require_random_data=False)
    assert again.calls == []


def test_resumes_at_the_interrupted_stage(tmp_path):
    cfg = CurriculumConfig(run_dir=str(tmp_path), stages=("SO", "D4", "D6", "D8"), iterations=3)
    stub = StubTrainer(fail_on="D6")
    with pytest.raises(KeyboardInterrupt):
        run_curriculum(cfg, train_fn=stub)
    state = json.loads((tmp_path / cur.STATE_FILE).read_text())
    assert list(state["completed"]) == ["SO", "D4"] and state["current"] == "D6"
    stub2 = StubTrainer()
    run_curriculum(cfg, train_fn=stub2)
    assert [c.env_id for c in stub2.calls] == ["DexSinGrasp-D6", "DexSinGrasp-D8"]
    assert stub2.calls[0].resume and not stub2.calls[1].resume  # D6 continues from its latest.pt
    assert stub2.calls[0].init_from == str(tmp_path / "01_D4" / "checkpoints" / "best.pt")
    with pytest.raises(ValueError, match=cur.STATE_FILE):
        run_curriculum(replace(cfg, stages=("SO", "D4")), train_fn=StubTrainer())


def test_alternative_orders(tmp_path):
    stub = StubTrainer()
    run_curriculum(CurriculumConfig(run_dir=str(tmp_path / "r2d"), order="random-to-dense", iterations=1),
                   train_fn=stub, require_random_data=False)  # fmt: skip
    assert [c.env_id[-2:] for c in stub.calls] == ["SO", "R4", "R6", "R8", "D4", "D6", "D8"]
    assert all(c.init_from for c in stub.calls[1:])
    stub = StubTrainer()
    run_curriculum(CurriculumConfig(run_dir=str(tmp_path / "scratch"), order="scratch", iterations=1),
                   train_fn=stub, require_random_data=False)  # fmt: skip
    assert [c.env_id[-2:] for c in stub.calls] == ["D4", "D6", "D8", "R4", "R6", "R8"]
    assert all(c.init_from is None for c in stub.calls)
    assert (tmp_path / "scratch" / "teacher_D8.pt").exists()
    with pytest.raises(ValueError, match="X9"):
        run_curriculum(CurriculumConfig(run_dir=str(tmp_path / "bad"), stages=("SO", "X9")), train_fn=stub)


def test_missing_random_data_is_reported_up_front(tmp_path, monkeypatch):
    import dexsingrasp_ms.tasks as tasks

    monkeypatch.setattr(tasks, "RANDOM_DATA", tmp_path / "none.npz")
    with pytest.raises(FileNotFoundError, match="none.npz"):
        run_curriculum(CurriculumConfig(run_dir=str(tmp_path / "c")), train_fn=StubTrainer())


def test_real_tiny_curriculum_warm_starts_each_stage(tmp_path):
    stages = ("SO", "D4", "D6", "D8") + (("R4", "R6", "R8") if cur.random_data_available() else ())
    if len(stages) == 4:
        print("R-n data missing: real curriculum test runs the D stages only")
    ppo = PPOConfig(horizon=2, num_minibatches=1, update_epochs=1, actor_hidden=(16,), critic_hidden=(16,),
                    eval_episodes=0, progress=False)  # fmt: skip
    cfg = CurriculumConfig(run_dir=str(tmp_path), stages=stages, iterations=1, stage_iterations={"D6": 0}, ppo=ppo)
    state = run_curriculum(cfg)
    assert list(state["completed"]) == list(stages)
    best = {s: load_checkpoint(state["completed"][s]["best"]) for s in stages}
    for prev, stage in zip(stages, stages[1:], strict=False):
        latest = load_checkpoint(tmp_path / f"{stages.index(stage):02d}_{stage}" / "checkpoints" / "latest.pt")
        assert latest["init_from"] == state["completed"][prev]["best"]
        assert latest["config"]["env_id"] == f"DexSinGrasp-{stage}"
    # D6 ran 0 iterations: its best is exactly the D4 policy it was warm-started from
    for k, v in best["D4"]["model"].items():
        assert torch.equal(v, best["D6"]["model"][k]), k
    assert not torch.equal(best["SO"]["model"]["log_std"], best["D4"]["model"]["log_std"])  # D4 trained on
    for t in ("D8", "R8") if "R8" in stages else ("D8",):
        teacher = load_checkpoint(tmp_path / f"teacher_{t}.pt")
        assert torch.equal(teacher["model"]["actor.0.weight"], best[t]["model"]["actor.0.weight"])


def test_teacher_algo_passes_teacher_configs_and_keeps_every_stage(tmp_path):
    stub = StubTrainer()
    teacher = TeacherConfig(rounds=5, demo_episodes=30)
    cfg = CurriculumConfig(run_dir=str(tmp_path), stages=("SO", "D4", "D8"), algo="teacher", teacher=teacher,
                           stage_iterations={"D8": 9})  # fmt: skip
    state = run_curriculum(cfg, train_fn=stub, require_random_data=False)
    assert all(isinstance(c, TeacherConfig) and c.demo_episodes == 30 for c in stub.calls)
    assert [c.rounds for c in stub.calls] == [5, 5, 9]  # --stage-iterations: a stage's DAgger rounds
    assert stub.calls[0].init_from is None
    assert stub.calls[2].init_from == str(Path(stub.calls[1].run_dir) / "checkpoints" / "best.pt")
    for s in ("SO", "D4", "D8"):
        assert (tmp_path / f"teacher_{s}.pt").read_text() == f"DexSinGrasp-{s}"
        assert state["teachers"][s] == str(tmp_path / f"teacher_{s}.pt")


def test_teacher_layout_side_pieces_reach_the_random_stages_only(tmp_path):
    stub = StubTrainer()
    teacher = TeacherConfig(layout_side_pieces=("1x1/1x1", "1x2/1x1"))
    cfg = CurriculumConfig(run_dir=str(tmp_path), stages=("D8", "R4", "R6"), algo="teacher", teacher=teacher)
    run_curriculum(cfg, train_fn=stub, require_random_data=False)
    assert [c.layout_side_pieces for c in stub.calls] == [(), ("1x1/1x1", "1x2/1x1"), ("1x1/1x1", "1x2/1x1")]
    for c in stub.calls:
        c.validate()  # the dense stage's config no longer carries the R-n-only option
