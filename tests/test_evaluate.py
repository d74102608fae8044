"""The evaluator (``dexsingrasp_ms.eval``, ``scripts/evaluate.py``): seeded SR / AS, tables, specs."""

import csv
import io
import json
import os
import re
import sys

import pytest
import torch

from dexsingrasp_ms import eval as ev
from dexsingrasp_ms.envs.observation import OBS_DIM

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "scripts"))
import evaluate as evaluate_cli  # noqa: E402

CFG = dict(progress=False)


@pytest.fixture(scope="module")
def scripted_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("scripted")
    run = ev.evaluate("scripted", ["SO"], ev.EvalConfig(episodes=2, **CFG), out_dir=str(out), log=None)
    return run, out


def test_same_seeds_give_the_same_sr_and_as(scripted_run):
    run, _ = scripted_run
    first = run["tasks"]["SO"]
    again = ev.evaluate_task("SO", "scripted", ev.EvalConfig(episodes=2, **CFG))
    assert first["seeds"] == again["seeds"] == [0, 1]
    assert first["first_success_step"] == again["first_success_step"]
    assert (first["sr"], first["as"]) == (again["sr"], again["as"])
    assert first["sr"] == 100.0
    assert all(0 < s < 300 for s in first["first_success_step"])
    assert first["as"] == pytest.approx(sum(first["first_success_step"]) / 2)


def test_failures_count_as_300_steps():
    res = ev.evaluate_task("SO", "zero", ev.EvalConfig(episodes=2, seed_offset=5, **CFG))
    assert res["sr"] == 0.0 and res["successes"] == 0
    assert res["as"] == 300.0 and res["max_episode_steps"] == 300
    assert res["first_success_step"] == [-1, -1] and res["seeds"] == [5, 6]


def test_results_files_tables_csv_and_plot(scripted_run, tmp_path):
    run, out = scripted_run
    task_file, run_file = out / "SO.json", out / "results.json"
    assert json.loads(task_file.read_text())["sr"] == 100.0
    assert json.loads(run_file.read_text())["tasks"]["SO"]["episodes"] == 2
    assert not [p for p in os.listdir(out) if p.endswith(".tmp")]  # atomic writes leave nothing behind
    # a second method, merged as --compare does
    tasks = {
        "SO": dict(task="SO", sr=50.0, episodes=2, **{"as": 175.0}),
        "D8": dict(task="D8", sr=0.0, episodes=2, **{"as": 300.0}),
    }
    other = dict(method="Other", policy="x", tasks=tasks)
    other_file = tmp_path / "other.json"
    ev.write_json(str(other_file), other)
    runs = ev.load_runs([str(run_file), str(other_file)])
    assert [r["method"] for r in runs] == ["Scripted", "Other"]
    paths = ev.write_reports(runs, str(tmp_path / "cmp"))
    md = open(paths["markdown"]).read()
    assert "| Method | SO SR (%) ↑ | SO AS ↓ | D-8 SR (%) ↑ | D-8 AS ↓ |" in md
    assert "| Scripted | **100.0** |" in md and "| Other | 50.0 | 175.0 | **0.0** | **300.0** |" in md
    rows = list(csv.DictReader(io.StringIO(open(paths["csv"]).read())))
    assert rows[0]["method"] == "Scripted" and float(rows[0]["SO_SR"]) == 100.0 and rows[0]["D8_SR"] == ""
    assert float(rows[1]["D8_AS"]) == 300.0
    with open(paths["plot"], "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"


def test_cli_compare_writes_merged_table(scripted_run, tmp_path, capsys):
    _, out = scripted_run
    rc = evaluate_cli.main(["--compare", str(out / "results.json"), str(out / "SO.json"), "--out", str(tmp_path)])
    assert rc == 0
    for name in ("table.md", "table.csv", "table.png"):
        assert (tmp_path / name).is_file()
    assert "| Scripted |" in capsys.readouterr().out


@pytest.mark.parametrize(
    "spec,named",
    [
        ("bogus", "bogus"),
        ("ckpt:/nonexistent/best.pt", "/nonexistent/best.pt"),
        ("ckpt:", "ckpt:"),
        ("multistage:only_one.pt", "multistage:only_one.pt"),
    ],
)
def test_bad_policy_spec_names_it(spec, named, capsys):
    with pytest.raises(ev.PolicySpecError, match=re.escape(named)):
        ev.make_policy(spec, 1)
    assert evaluate_cli.main(["--policy", spec, "--tasks", "SO", "--episodes", "1"]) == 2
    assert named in capsys.readouterr().err


def test_bad_arguments_are_rejected():
    with pytest.raises(ValueError, match="D9"):
        ev.normalize_task("D9")
    names = [ev.normalize_task(t) for t in ("D-8", "r4", "DexSinGrasp-SO", "irregular")]
    assert names == ["D8", "R4", "SO", "Irregular"]
    with pytest.raises(ValueError, match="physx_cuda"):
        ev.evaluate_task("SO", "zero", ev.EvalConfig(episodes=2, num_envs=2, **CFG))


def test_missing_random_arrangements_are_skipped(monkeypatch):
    import dexsingrasp_ms.tasks as tasks

    monkeypatch.setattr(tasks, "RANDOM_DATA", tasks.RANDOM_DATA.with_name("no_such_file.npz"))
    run = ev.evaluate("zero", ["R4"], ev.EvalConfig(episodes=1, **CFG), log=None)
    assert run["tasks"] == {} and "missing" in run["skipped"]["R4"]
    assert "Skipped R-4" in ev.markdown_table([dict(run, tasks={"SO": dict(sr=0.0, episodes=1, **{"as": 300.0})})])


def test_checkpoint_and_multistage_specs(tmp_path):
    rl = pytest.importorskip("dexsingrasp_ms.rl")
    try:
        from dexsingrasp_ms.policies.checkpoint import FORMAT, atomic_save
        from dexsingrasp_ms.policies.networks import ActorCritic
        from dexsingrasp_ms.rl.config import PPOConfig

        cfg = dict(PPOConfig().__dict__, actor_hidden=[8], critic_hidden=[8])
        model = ActorCritic(OBS_DIM, 22, actor_hidden=(8,), critic_hidden=(8,))
        ckpt = dict(format=FORMAT, model=model.state_dict(), config=cfg, obs_dim=OBS_DIM, act_dim=22, iteration=0)
        path = atomic_save(ckpt, tmp_path / "tiny.pt")
        ev.make_policy(f"ckpt:{path}", 1)
    except Exception as e:  # the RL package is developed in parallel; its format may move
        pytest.skip(f"cannot build a checkpoint with dexsingrasp_ms.rl: {e}")
    policy = ev.make_policy(f"ckpt:{path}", 1)
    assert ev.policy_label(f"ckpt:{path}").endswith("tiny")
    ms = ev.make_policy(f"multistage:{path},{path},0.2", 1)
    assert isinstance(ms, rl.MultiStagePolicy) and ms.threshold == 0.2
    obs = torch.zeros(1, OBS_DIM)
    assert policy(obs).shape == (1, 22) and ms(obs).shape == (1, 22)
    res = ev.evaluate_task("SO", f"ckpt:{path}", ev.EvalConfig(episodes=1, **CFG))
    assert res["episodes"] == 1 and 0.0 <= res["sr"] <= 100.0


def test_every_shipped_policy_runs_on_the_palm_it_was_made_on():
    """The palm's lock is the default; the files made on the compliant palm state it and are evaluated there, as
    are the scripted specs tuned on it; ``scripted-locked`` / ``scripted-singulation`` and the files made on the
    locked palm (they state it) on the locked one; the R-n teachers (rotation on) and the xArm6 where the lock does
    not apply."""
    from dexsingrasp_ms.eval.runner import EvalConfig, make_env
    from dexsingrasp_ms.policies.specs import make_policy

    root = os.path.join(os.path.dirname(__file__), "..", "checkpoints")
    specs = {
        f"ckpt:{os.path.join(root, 'teacher_compliant_D4.pt')}": False,
        f"student:{os.path.join(root, 'student.pt')}": False,
        f"ckpt:{os.path.join(root, 'teacher_D4.pt')}": True,
        f"student:{os.path.join(root, 'student_locked.pt')}": True,
        "scripted": False,
        "scripted-fast": False,
        "topdown": False,
        "scripted-locked": True,
        "scripted-singulation": True,
        "zero": True,  # the default
    }
    for spec, locked in specs.items():
        policy = make_policy(spec, 1)
        env = make_env("D4", EvalConfig(), policy_env_kwargs=getattr(policy, "env_kwargs", None))
        try:
            assert env.unwrapped.agent.action_config.lock_rotation is locked, spec
        finally:
            env.close()
    # --env-kwargs go over the policy's options key by key: a compliant-palm policy on the locked palm
    lock = EvalConfig(env_kwargs={"action_config": {"lock_rotation": True}})
    env = make_env("D4", lock, policy_env_kwargs={"action_config": {"lock_rotation": False, "finger_smoothing": 0.2}})
    try:
        cfg = env.unwrapped.agent.action_config
        assert cfg.lock_rotation and cfg.finger_smoothing == 0.2
    finally:
        env.close()
    turn = make_policy(f"ckpt:{os.path.join(root, 'teacher_rotation_R4.pt')}", 1)
    assert turn.env_kwargs == {"action_config": {"enable_rotation": True}}
    assert make_policy("scripted-xarm", 1).env_kwargs == {"robot_uids": "xarm6_leap_hand"}


def test_env_kwargs_of_the_cli_must_be_a_json_object(capsys):
    assert evaluate_cli.parse_args(["--env-kwargs", '{"action_config": {"lock_rotation": true}}']).env_kwargs == {
        "action_config": {"lock_rotation": True}
    }
    for bad in ("{lock", "[1]"):
        with pytest.raises(SystemExit):
            evaluate_cli.parse_args(["--env-kwargs", bad])
        assert bad in capsys.readouterr().err
