"""DAgger for the point-cloud student (dexsingrasp_ms.distill.dagger): a tiny two-round run end to
end with the shipped D-4 teacher network, its labels, its mixing, and resume without duplicated or
dropped labelled steps."""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest
import torch

import dexsingrasp_ms  # noqa: F401
from dexsingrasp_ms.distill import trajectories as tj
from dexsingrasp_ms.distill.dagger import DaggerConfig, round_outcome, train_dagger

ROOT = os.path.join(os.path.dirname(__file__), "..")
TEACHER = os.path.join(ROOT, "checkpoints", "teacher_D4.pt")


def tiny(out: str, **kw) -> DaggerConfig:
    base = dict(
        out_dir=out, mix={"D4": 1.0}, teachers={"D4": f"ckpt:{TEACHER}"}, rounds=1, round0_episodes=2,
        round_episodes=2, chunk_size=1, beta0=0.5, encoder_epochs=1, encoder_max_clouds=64, encoder_stride=10,
        hidden=(64, 64), bc_steps=30, bc_batch=64, progress=False,
    )  # fmt: skip
    base.update(kw)
    return DaggerConfig(**base)


def episodes(round_dir: str, obs_keys=("state",)) -> list[tj.Episode]:
    return [ep for c in tj.find_chunks(os.path.join(round_dir, "D4")) for ep in tj.read_chunk(c, obs_keys=obs_keys)]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("dagger") / "run")
    return out, train_dagger(tiny(out), log=lambda *_: None)


def test_two_rounds_end_to_end(run):
    out, result = run
    hist = result["history"]
    assert [h["round"] for h in hist] == [0, 1]
    assert [h["beta"] for h in hist] == [1.0, 0.5]
    assert [h["driver"] for h in hist] == ["teacher", "student round 0"]
    assert all(h["episodes"] == 2 for h in hist)
    assert hist[1]["total_steps"] == hist[0]["labelled_steps"] + hist[1]["labelled_steps"]
    for r in (0, 1):
        assert os.path.isfile(os.path.join(out, "students", f"round_{r:03d}.pt"))
    # the shipped file is the last round's student, and the evaluator's student:PATH loads it
    from dexsingrasp_ms.policies.specs import make_policy
    from dexsingrasp_ms.policies.student import load_student_checkpoint

    last = load_student_checkpoint(os.path.join(out, "students", "round_001.pt"))
    final = load_student_checkpoint(result["student"])
    assert all(torch.equal(final["model"][k], v) for k, v in last["model"].items())
    assert final["dagger"]["round"] == 1 and final["steps"] == hist[1]["total_steps"]
    policy = make_policy(f"student:{result['student']}", 1)
    assert policy(torch.zeros(1, 275)).shape == (1, 22)
    with open(os.path.join(out, "history.json")) as f:
        assert [h["round"] for h in json.load(f)["rounds"]] == [0, 1]


def test_labels_are_the_teacher_mean_on_the_stored_state(run):
    """Every stored label equals the teacher network's mean action on the privileged state stored
    beside the student's observation (the teacher is stateless, so this holds step by step)."""
    from dexsingrasp_ms.policies.specs import make_policy

    out, _ = run
    teacher = make_policy(f"ckpt:{TEACHER}", 1)
    for r in (0, 1):
        for ep in episodes(os.path.join(out, "rounds", f"round_{r:03d}")):
            state = torch.from_numpy(ep.obs["state"][: ep.length])
            with torch.no_grad():
                want = torch.stack([torch.as_tensor(teacher(s[None]))[0] for s in state]).numpy()
            np.testing.assert_allclose(ep.teacher_mean_action, want, atol=1e-5, rtol=0)


def test_round_zero_is_noisy_teacher_and_round_one_mixes_at_beta(run):
    out, _ = run
    r0 = episodes(os.path.join(out, "rounds", "round_000"))
    for ep in r0:  # DART: executed = mean + N(0, 0.1) (clipped), label = mean
        d = ep.actions - ep.teacher_mean_action
        assert 0.07 < float(d[np.abs(ep.actions) < 0.99].std()) < 0.13
    r1 = episodes(os.path.join(out, "rounds", "round_001"))
    same = np.concatenate([np.all(ep.actions == ep.teacher_mean_action, axis=1) for ep in r1])
    # beta 0.5: each step runs the teacher's action with probability 0.5 (the student's is never
    # bit-equal to it): the share lies within 4 binomial standard deviations of 0.5
    n = len(same)
    assert n >= 100 and abs(float(same.mean()) - 0.5) < 4 * (0.25 / n) ** 0.5


def test_resume_neither_duplicates_nor_drops_labelled_steps(run, tmp_path):
    """Kill after round 1's first chunk: the resumed run re-collects only the missing episode and
    aggregates exactly the straight run's steps; a finished run resumes to itself."""
    out, result = run
    cut = str(tmp_path / "cut")
    shutil.copytree(out, cut)
    chunks = tj.find_chunks(os.path.join(cut, "rounds", "round_001", "D4"))
    assert len(chunks) == 2
    for ext in (".json", ".h5"):
        os.remove(chunks[-1][: -len(".json")] + ext)
    os.remove(os.path.join(cut, "students", "round_001.pt"))
    os.remove(os.path.join(cut, "student.pt"))
    with open(os.path.join(cut, "history.json")) as f:
        h = json.load(f)
    h["rounds"] = h["rounds"][:1]
    with open(os.path.join(cut, "history.json"), "w") as f:
        json.dump(h, f)
    resumed = train_dagger(tiny(cut), log=lambda *_: None)
    for r in (0, 1):
        a = episodes(os.path.join(out, "rounds", f"round_{r:03d}"), obs_keys=("state", "student_state"))
        b = episodes(os.path.join(cut, "rounds", f"round_{r:03d}"), obs_keys=("state", "student_state"))
        assert [e.seed for e in a] == [e.seed for e in b] and len({e.seed for e in a}) == len(a)
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x.teacher_mean_action, y.teacher_mean_action)
            np.testing.assert_array_equal(x.obs["student_state"], y.obs["student_state"])
    assert resumed["history"][1]["total_steps"] == result["history"][1]["total_steps"]
    assert round_outcome(os.path.join(cut, "rounds", "round_001")) == round_outcome(
        os.path.join(out, "rounds", "round_001")
    )
    again = train_dagger(tiny(cut), log=lambda *_: None)
    assert again["history"] == resumed["history"]


def test_bad_settings_name_the_value(tmp_path):
    with pytest.raises(ValueError, match="beta0"):
        train_dagger(tiny(str(tmp_path), beta0=1.5))
    with pytest.raises(ValueError, match="round_seed_stride"):
        train_dagger(tiny(str(tmp_path), round_seed_stride=3))
    with pytest.raises(ValueError, match="XX"):
        train_dagger(tiny(str(tmp_path), mix={"XX": 1.0}))


def test_the_shipped_locked_palm_student_states_its_palm_teachers_and_source_and_solves_a_d4_episode():
    """checkpoints/student_locked.pt: DAgger round 3 from the default teachers, on their (the default, locked) palm
    and the mesh cloud source it was trained on, which it states; it solves D-4 seed 900001 of its selection run."""
    from dexsingrasp_ms.eval.runner import EvalConfig, evaluate_task
    from dexsingrasp_ms.policies.specs import make_policy
    from dexsingrasp_ms.policies.student import load_student_checkpoint

    path = os.path.join(ROOT, "checkpoints", "student_locked.pt")
    ckpt = load_student_checkpoint(path)
    assert ckpt["dagger"]["round"] == 3 and ckpt["hand_env_kwargs"] == {"action_config": {"lock_rotation": True}}
    assert ckpt["dagger"]["config"]["teachers"] == {t: f"ckpt:checkpoints/teacher_{t}.pt" for t in ("D4", "D6", "D8")}
    assert ckpt["dagger"]["config"]["mix"] == {"D4": 1.0, "D6": 2.0, "D8": 2.0}
    policy = make_policy(f"student:{path}", 1)
    assert policy.env_kwargs["action_config"] == {"lock_rotation": True}
    assert policy.env_kwargs["pointcloud_source"] == "mesh"
    res = evaluate_task("D4", policy, EvalConfig(episodes=1, seed_offset=900001, progress=False))
    assert res["success"] == [True]


def test_shipped_student_acts_from_its_checkpoint_alone():
    """checkpoints/student.pt holds the network and its frozen encoder: ``student:PATH`` and the env's
    ``student_encoder=PATH`` need nothing else (and load it without unpickling code)."""
    import gymnasium as gym

    from dexsingrasp_ms.policies.specs import make_policy
    from dexsingrasp_ms.policies.student import load_student_checkpoint

    path = os.path.join(ROOT, "checkpoints", "student.pt")
    ckpt = load_student_checkpoint(path)
    assert ckpt["dagger"]["round"] == 4 and ckpt["network"] == "mlp"
    assert ckpt["finetune"]["end_to_end"] and ckpt["finetune"]["steps"] == 1500  # DAgger, then end-to-end
    policy = make_policy(f"student:{path}", 1)
    env = gym.make("DexSinGrasp-D4", num_envs=1, sim_backend="physx_cpu", render_backend="cpu", **policy.env_kwargs)
    try:
        obs, _ = env.reset(seed=0)
        assert obs["student"].shape == (1, 275)
        for _ in range(3):
            a = policy(obs)
            assert a.shape == (1, 22) and bool(torch.isfinite(a).all()) and float(a.abs().max()) <= 1.0
            obs, *_ = env.step(a)
    finally:
        env.close()


def test_finetune_trains_the_encoder_end_to_end_or_keeps_it_frozen(run, tmp_path):
    from dexsingrasp_ms.distill.dataset import load_cloud_steps
    from dexsingrasp_ms.distill.finetune import FinetuneConfig, finetune_student
    from dexsingrasp_ms.policies.specs import make_policy
    from dexsingrasp_ms.policies.student import load_student_checkpoint

    out, result = run
    rounds = (os.path.join(out, "rounds", "round_000"), os.path.join(out, "rounds", "round_001"))
    state, clouds, labels = load_cloud_steps(list(rounds), stride=5)
    assert state.shape[1] == 147 and clouds.shape[1:] == (1024, 3) and labels.shape == (len(state), 22)
    base = load_student_checkpoint(result["student"])
    arms = {}
    for e2e in (True, False):
        cfg = FinetuneConfig(student=result["student"], data=rounds, out=str(tmp_path / f"{e2e}.pt"), end_to_end=e2e,
                             steps=4, batch=8, stride=5, encoder_lr=3e-4, ema=0.0)  # fmt: skip
        lines: list[str] = []
        finetune_student(cfg, log=lines.append)
        progress = [ln.split(":")[0] for ln in lines if ln.startswith("[finetune] step ")]
        assert progress == [f"[finetune] step {k}/4" for k in (1, 2, 3, 4)]  # a long fit shows its progress
        arms[e2e] = load_student_checkpoint(cfg.out)
        assert arms[e2e]["finetune"]["end_to_end"] is e2e
        make_policy(f"student:{cfg.out}", 1)  # loads like any student (its embedded encoder)
    enc_changed = lambda ck: any(not torch.equal(ck["encoder"][k], v) for k, v in base["encoder"].items())  # noqa: E731
    pol_changed = lambda ck: any(not torch.equal(ck["model"][k], v) for k, v in base["model"].items())  # noqa: E731
    assert enc_changed(arms[True]) and pol_changed(arms[True])
    assert not enc_changed(arms[False]) and pol_changed(arms[False])
    with pytest.raises(ValueError, match="data"):
        finetune_student(FinetuneConfig(student=result["student"], data=()), log=lambda *_: None)


def test_a_student_of_the_rotation_teachers_records_and_runs_their_palm(tmp_path):
    """The R-n teachers run with the rotation action on (their checkpoints record ``action_config``): the
    collection runs them on that palm, the student records it, and ``student:PATH`` applies it. A mix
    whose teachers need different palms is refused, naming them."""
    from dexsingrasp_ms.distill.collect import check_learner_hand
    from dexsingrasp_ms.policies.specs import make_policy
    from dexsingrasp_ms.policies.student import load_student_checkpoint

    rot = {"action_config": {"enable_rotation": True}}
    r4 = f"ckpt:{os.path.join(ROOT, 'checkpoints', 'teacher_rotation_R4.pt')}"
    enc = os.path.join(ROOT, "checkpoints", "student.pt")
    cfg = tiny(str(tmp_path / "r"), mix={"R4": 1.0}, teachers={"R4": r4}, rounds=0, round0_episodes=1, encoder=enc)
    result = train_dagger(cfg, log=lambda *_: None)
    (chunk,) = tj.find_chunks(os.path.join(cfg.round_dir(0), "R4"))
    assert tj.read_chunk_meta(chunk)["env_info"]["env_kwargs"]["action_config"] == rot["action_config"]
    assert load_student_checkpoint(result["student"])["hand_env_kwargs"] == rot
    student = make_policy(f"student:{result['student']}", 1)
    assert student.env_kwargs["action_config"] == rot["action_config"]
    # the D-n student (default palm) may not drive an R-n teacher's episodes, nor one student learn both palms
    with pytest.raises(ValueError, match="hand options"):
        check_learner_hand(make_policy(f"student:{enc}", 1), rot, "R4")
    mixed = tiny(str(tmp_path / "m"), mix={"D4": 1.0, "R4": 1.0}, teachers={"D4": f"ckpt:{TEACHER}", "R4": r4})
    with pytest.raises(ValueError, match="different hand options"):
        train_dagger(mixed, log=lambda *_: None)


def test_a_given_encoder_is_copied_into_the_run_and_a_resume_keeps_the_copy(tmp_path):
    """``encoder=PATH`` (the random preset reads checkpoints/student.pt): the first fit copies the encoder into
    RUN/encoder.pt, and a resume encodes with that copy even after PATH changed, so every round of a run is
    encoded by the same weights. A file without an encoder is refused before anything is written."""
    from dexsingrasp_ms.cloud_encoder import load_encoder
    from dexsingrasp_ms.distill.dagger import _encoder
    from dexsingrasp_ms.io_utils import load_torch_file, torch_save_atomic

    src = str(tmp_path / "enc.pt")
    shutil.copyfile(os.path.join(ROOT, "checkpoints", "student.pt"), src)
    cfg = tiny(str(tmp_path / "run"), encoder=src)
    first = _encoder(cfg, os.path.join(cfg.out_dir, "encoder.pt"), log=lambda *_: None)
    assert os.path.isfile(os.path.join(cfg.out_dir, "encoder.pt"))
    ck = load_torch_file(src)
    ck["encoder"] = {k: v + 1.0 if v.is_floating_point() else v for k, v in ck["encoder"].items()}
    torch_save_atomic(ck, src)  # the source changes between two sessions of the run
    again = _encoder(cfg, os.path.join(cfg.out_dir, "encoder.pt"), log=lambda *_: None)
    kept = again.state_dict()
    for k, v in first.state_dict().items():
        assert torch.equal(v, kept[k]), k
    changed = load_encoder(src).state_dict()
    assert any(not torch.equal(v, changed[k]) for k, v in first.state_dict().items())
    bad = str(tmp_path / "bad.pt")
    torch_save_atomic({"policy": {}}, bad)
    other = tiny(str(tmp_path / "run2"), encoder=bad)
    with pytest.raises(ValueError, match="bad.pt"):
        _encoder(other, os.path.join(other.out_dir, "encoder.pt"), log=lambda *_: None)
    assert not os.path.exists(os.path.join(other.out_dir, "encoder.pt"))


def test_episode_weights_set_how_often_each_episode_is_drawn(tmp_path):
    """``fit_student(..., episode_weights)``: an episode of weight 0 is never drawn (its labels do not pull the
    fit), a heavier one pulls it towards its labels; bad weights are refused naming the count."""
    from dexsingrasp_ms.cloud_encoder import PointNetEncoder
    from dexsingrasp_ms.distill.dagger import fit_student
    from dexsingrasp_ms.distill.dataset import StudentDataset
    from dexsingrasp_ms.policies.student_networks import STUDENT_DIM

    g = torch.Generator().manual_seed(0)
    x = torch.randn(50, STUDENT_DIM, generator=g)
    obs = [x, x.clone()]  # the same states ...
    acts = [torch.full((50, 22), 0.5), torch.full((50, 22), -0.5)]  # ... with opposite labels: the weighted mean fits
    ds = StudentDataset(obs, acts, ["D4", "D4"], [0, 1])
    cfg = tiny(str(tmp_path), hidden=(32,), bc_steps=300, bc_lr=1e-2, bc_ema=0.0)
    enc = PointNetEncoder()

    def mean_action(weights):
        ckpt, _ = fit_student([ds], enc, "enc.pt", cfg, {}, weights)
        from dexsingrasp_ms.policies.student import model_from_checkpoint

        with torch.no_grad():
            return float(model_from_checkpoint(ckpt)(torch.cat(obs)).mean())

    assert mean_action([1.0, 0.0]) == pytest.approx(0.5, abs=0.05)
    assert mean_action([0.0, 1.0]) == pytest.approx(-0.5, abs=0.05)
    assert mean_action([3.0, 1.0]) == pytest.approx(0.25, abs=0.1)  # drawn 3 : 1 -> mean 0.25
    assert abs(mean_action(None)) < 0.1
    for bad in ([1.0], [1.0, -1.0], [0.0, 0.0], [1.0, float("nan")]):
        with pytest.raises(ValueError, match="episode_weights must be 2"):
            fit_student([ds], enc, "enc.pt", cfg, {}, bad)


def test_ray_collects_each_round_and_the_fit_gets_its_threads(tmp_path, monkeypatch):
    """``ray`` hands each round's collection to ``collect_on_ray`` (the same chunk files as ``collect``:
    tests/test_sweeps.py); ``fit_threads`` holds while the fit runs and the process's setting comes back."""
    from dexsingrasp_ms.distill import dagger

    calls, threads = [], []
    real_collect, real_fit = dagger.collect, dagger.fit_student

    def fake_ray(ccfg, address=None, log=print):
        calls.append((ccfg.out_dir, ccfg.learner, address))
        return real_collect(ccfg, log=log)

    def fit(*a, **kw):
        threads.append(torch.get_num_threads())
        return real_fit(*a, **kw)

    monkeypatch.setattr(dagger, "collect_on_ray", fake_ray)
    monkeypatch.setattr(dagger, "fit_student", fit)
    before = torch.get_num_threads()
    cfg = tiny(str(tmp_path / "run"), round0_episodes=1, round_episodes=1, ray="auto", fit_threads=1, bc_steps=5,
               pointcloud_source="mesh",
               encoder=os.path.join(ROOT, "checkpoints", "student_locked.pt"))  # fmt: skip
    hist = train_dagger(cfg, log=lambda *_: None)["history"]
    assert [c[2] for c in calls] == ["auto", "auto"] and calls[1][1] == cfg.student_path(0)
    assert threads == [1, 1] and torch.get_num_threads() == before
    assert all(h["round_s"] >= h["collect_s"] + h["train_s"] for h in hist)
    with pytest.raises(ValueError, match="fit_threads must be >= 0"):
        train_dagger(tiny(str(tmp_path / "bad"), fit_threads=-1))
