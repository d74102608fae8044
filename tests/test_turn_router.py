"""The routed student (dexsingrasp_ms/distill/turn_router.py): a turn classifier on the first cloud picks the
student; a turned episode starts with the teachers' quarter turn."""

import pytest
import torch

from dexsingrasp_ms.distill.turn_router import (
    PREV_ROTATION,
    ROTATION_ACTIONS,
    YAW_ACTION,
    RoutedStudent,
    RouterConfig,
    TurnClassifier,
    best_threshold,
    bev_image,
    classification_report,
    episode_split,
    fit_turn_classifier,
    turn_length,
    turn_value,
)
from dexsingrasp_ms.policies.student_networks import ACT_DIM, STUDENT_DIM, StudentMLP


def test_bev_image_marks_occupied_cells_and_top_heights_on_a_batch():
    xyz = torch.tensor([[[-0.25, -0.25, 0.01], [-0.24, -0.24, 0.03], [0.0, 0.0, 0.05], [0.3, 0.0, 0.2]],
                        [[0.2499, 0.2499, 0.02], [0.0, 0.0, 0.04], [0.0, 0.0, 0.09], [0.1, -0.1, 0.5]]])  # fmt: skip
    valid = torch.tensor([[True, True, True, True], [True, True, True, False]])
    img = bev_image(xyz, valid, cells=40, half=0.25, height_scale=0.05)
    assert img.shape == (2, 2, 40, 40)
    # env 0: two points in cell (0, 0) (top 0.03), one in (20, 20); the point at x = 0.3 lies outside
    assert img[0, 0].sum() == 2 and img[0, 0, 0, 0] == 1 and img[0, 0, 20, 20] == 1
    assert img[0, 1, 0, 0] == pytest.approx(0.6) and img[0, 1, 20, 20] == pytest.approx(1.0)
    # env 1: the top of two points, the last corner cell; the invalid point is left out
    assert img[1, 0].sum() == 2 and img[1, 0, 39, 39] == 1
    assert img[1, 1, 20, 20] == pytest.approx(1.8) and img[1, 1, 16, 24] == 0


def _layouts(n: int, seed: int, sign: float = 1.0):
    """Clouds of a 3 cm target block at the centre and four side blocks; on a turn layout (~1 in 4) the +x piece
    is a long bar reaching 0.2 m out (the R-n piece that lies radially). First-step labels turn on those."""
    g = torch.Generator().manual_seed(seed)
    clouds, first = [], torch.zeros(n, ACT_DIM)
    for i in range(n):
        turn = float(torch.rand(1, generator=g)) < 0.25
        parts = [torch.tensor([0.0, 0.0]), torch.tensor([0.0, 0.08]), torch.tensor([-0.08, 0.0]),
                 torch.tensor([0.0, -0.08])]  # fmt: skip
        pts = [c + (torch.rand(200, 2, generator=g) - 0.5) * 0.03 for c in parts]
        lo, hi = (0.05, 0.2) if turn else (0.065, 0.095)
        bar = torch.rand(224, 2, generator=g) * torch.tensor([hi - lo, 0.03]) + torch.tensor([lo, -0.015])
        xy = torch.cat([*pts, bar]) + (torch.rand(2, generator=g) - 0.5) * 0.02
        clouds.append(torch.cat([xy, torch.rand(len(xy), 1, generator=g) * 0.03], 1))
        first[i, YAW_ACTION] = sign if turn else float(torch.rand(1, generator=g)) * 0.2
    return torch.stack(clouds), first


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_the_classifier_learns_the_turn_layouts_and_picks_its_threshold_on_held_out_episodes(sign):
    clouds, first = _layouts(120, seed=1, sign=sign)
    lines = []
    clf, thr, value, report = fit_turn_classifier(clouds, first, RouterConfig(steps=200, seed=0), log=lines.append)
    assert value == sign and 0 < thr < 1 and len(lines) == 3
    held = report["held_out"]
    assert held["episodes"] == 24 and held["turn_episodes"] > 0
    assert held["precision"] == 1.0 and held["recall"] == 1.0 and held["auc"] == 1.0
    test, test_first = _layouts(60, seed=2, sign=sign)
    routed = RoutedStudent(StudentMLP(hidden=(8,)), StudentMLP(hidden=(8,)), clf, thr, value, 5)
    assert torch.equal(routed.route(test), test_first[:, YAW_ACTION] == sign)
    assert report["best_f1_threshold"] == thr
    # a threshold given in the config is the router's; the held-out report is read at it
    _, fixed, _, rep = fit_turn_classifier(clouds, first, RouterConfig(steps=200, threshold=0.999), log=lines.append)
    assert fixed == 0.999 and rep["best_f1_threshold"] == thr and rep["held_out"]["threshold"] == 0.999
    assert rep["held_out"]["recall"] < 1.0
    with pytest.raises(ValueError, match="threshold must be in"):
        RouterConfig(threshold=1.0).validate()


def test_turn_value_and_length_read_the_teachers_turns():
    lab = torch.zeros(40, ACT_DIM)
    lab[:32, YAW_ACTION] = 1.0
    with pytest.raises(ValueError, match="no turn"):
        turn_value(torch.zeros(3, ACT_DIM))
    both = torch.zeros(2, ACT_DIM)
    both[0, YAW_ACTION], both[1, YAW_ACTION] = 1.0, -1.0
    with pytest.raises(ValueError, match="both signs"):
        turn_value(both)
    assert turn_value(lab[:1]) == 1.0
    # a learner that did not turn: the label turns at step 0 only; that episode does not count
    learner = torch.zeros(40, ACT_DIM)
    short = torch.zeros(40, ACT_DIM)
    short[0, YAW_ACTION] = 1.0
    assert turn_length([lab, lab, short], [lab, lab.clone(), learner], 1.0) == 32
    shorter = lab.clone()
    shorter[20:, YAW_ACTION] = 0.0
    assert turn_length([lab, shorter, shorter], [lab, shorter, shorter], 1.0) == 20
    with pytest.raises(ValueError, match="no episode starts"):
        turn_length([short], [learner], 1.0)


def test_split_threshold_and_report():
    tr, va = episode_split(50, 0.2, 3)
    assert (tr, va) == episode_split(50, 0.2, 3) and len(va) == 10
    assert not set(tr) & set(va) and sorted(tr + va) == list(range(50))
    prob = torch.tensor([0.9, 0.7, 0.6, 0.2, 0.1])
    label = torch.tensor([True, True, False, False, False])
    assert best_threshold(prob, label) == 0.6  # 0.6 < t < 0.7 separates them; the lowest such grid point
    r = classification_report(prob, label, 0.5)
    assert (r["true_turns"], r["false_turns"], r["precision"], r["recall"], r["auc"]) == (2, 1, 2 / 3, 1.0, 1.0)


def test_routed_actions_on_a_batch():
    torch.manual_seed(0)
    turn, straight = StudentMLP(hidden=(16,)), StudentMLP(hidden=(16,))
    routed = RoutedStudent(turn, straight, TurnClassifier(cells=8), 0.5, -1.0, turn_steps=3)
    obs = torch.randn(64, STUDENT_DIM)
    turned = torch.arange(64) % 2 == 0
    step = torch.arange(64) % 6
    prev = torch.rand(64, 3) * 2 - 1
    with torch.no_grad():
        a, own = routed(obs, turned, step, prev)
        at = turn(obs)
        x = obs.clone()
        x[:, PREV_ROTATION] = prev  # the straight student reads its own previous rotation action
        ast = straight(x)
    keep = [i for i in range(ACT_DIM) if i != YAW_ACTION]
    assert torch.equal(a[turned][:, keep], at[turned][:, keep])
    turning = turned & (step < 3)
    assert torch.all(a[turning, YAW_ACTION] == -1.0)
    assert torch.equal(a[turned & ~turning, YAW_ACTION], at[turned & ~turning, YAW_ACTION])
    assert torch.all(a[~turned][:, ROTATION_ACTIONS] == 0)
    assert torch.equal(a[~turned][:, 6:], ast[~turned][:, 6:]) and torch.equal(a[~turned][:, :3], ast[~turned][:, :3])
    assert torch.equal(own, ast[:, ROTATION_ACTIONS].clamp(-1, 1))
    assert not torch.equal(straight(obs)[~turned], ast[~turned])  # the substitution matters
    with pytest.raises(ValueError, match="turn_steps"):
        RoutedStudent(turn, straight, TurnClassifier(cells=8), 0.5, 1.0, turn_steps=0)


def _routed_checkpoint(path, bias: float, turn_steps: int = 32):
    """A routed checkpoint of two small random students (one encoder) whose classifier always (bias > 0) or never
    turns; the turn student carries the R-n teachers' rotation palm."""
    from dexsingrasp_ms.cloud_encoder import PointNetEncoder
    from dexsingrasp_ms.distill.bc import student_checkpoint
    from dexsingrasp_ms.distill.turn_router import router_entry
    from dexsingrasp_ms.io_utils import torch_save_atomic

    torch.manual_seed(0)
    enc = PointNetEncoder()
    turn, straight = StudentMLP(hidden=(16,)), StudentMLP(hidden=(16,))
    for m in (turn, straight):
        torch.nn.init.zeros_(m.net[-1].weight)
        torch.nn.init.zeros_(m.net[-1].bias)  # both students hold still: only the turn moves the palm
    clf = TurnClassifier()
    torch.nn.init.zeros_(clf.net[-1].weight)
    torch.nn.init.constant_(clf.net[-1].bias, bias)
    hand = dict(action_config={"enable_rotation": True})
    straight_ckpt = student_checkpoint(straight, "mlp", enc, "enc.pt")
    ckpt = student_checkpoint(turn, "mlp", enc, "enc.pt", dict(hand_env_kwargs=hand))
    torch_save_atomic(dict(ckpt, turn_router=router_entry(clf, 0.5, 1.0, turn_steps, straight_ckpt, {})), path)
    return str(path)


def test_the_policy_decides_once_per_episode_and_counts_its_steps(tmp_path):
    from dexsingrasp_ms.policies.student import StudentPolicy

    policy = StudentPolicy(_routed_checkpoint(tmp_path / "r.pt", bias=5.0, turn_steps=2))
    assert policy.routed and policy.env_kwargs["action_config"] == {"enable_rotation": True}
    obs = dict(student=torch.randn(3, STUDENT_DIM), pointcloud=dict(xyzw=torch.rand(3, 64, 4)))
    yaws = [policy(obs)[:, YAW_ACTION] for _ in range(3)]
    assert torch.all(yaws[0] == 1) and torch.all(yaws[1] == 1) and torch.all(yaws[2] == 0)
    assert policy.turned.tolist() == [True] * 3 and policy._step.tolist() == [3] * 3
    policy.model.classifier.net[-1].bias.data.fill_(-5.0)  # a decided route stays for the episode
    assert torch.all(policy(obs)[:, YAW_ACTION] == 0) and policy.turned.all()
    policy.reset(torch.tensor([1]))  # env 1 starts again: decided anew (now: straight), from step 0
    policy(obs)
    assert policy.turned.tolist() == [True, False, True] and policy._step.tolist() == [5, 1, 5]
    with pytest.raises(KeyError, match="pointcloud"):
        policy.reset()
        policy(dict(student=obs["student"]))
    with pytest.raises(TypeError, match="observation dict"):
        policy(obs["student"])


def test_a_bad_router_entry_names_the_file(tmp_path):
    from dexsingrasp_ms.io_utils import torch_save_atomic
    from dexsingrasp_ms.policies.student import StudentPolicy, load_student_checkpoint

    ckpt = load_student_checkpoint(_routed_checkpoint(tmp_path / "r.pt", bias=1.0))
    ckpt["turn_router"]["classifier_config"] = dict(cells=3)
    torch_save_atomic(ckpt, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="bad.pt: bad turn_router"):
        StudentPolicy(str(tmp_path / "bad.pt"))


@pytest.mark.parametrize("bias", [5.0, -5.0])
def test_a_routed_episode_turns_the_palm_a_quarter_turn_only_where_routed(tmp_path, bias):
    """End to end on R-4 (physx_cpu, point clouds, the rotation palm): a turned route ends its 32 turn steps with
    the palm's yaw near the teachers' (~1 rad then, still moving); a straight one keeps it at 0."""
    import gymnasium as gym

    import dexsingrasp_ms  # noqa: F401
    from dexsingrasp_ms.policies.student import StudentPolicy

    policy = StudentPolicy(_routed_checkpoint(tmp_path / "r.pt", bias=bias))
    env = gym.make("DexSinGrasp-R4", num_envs=1, **policy.env_kwargs)
    try:
        obs, _ = env.reset(seed=5)
        policy.reset()
        for _ in range(33):
            obs, *_ = env.step(policy(obs))
        yaw = float(obs["student"][0, 71])  # palm_euler z
    finally:
        env.close()
    assert policy.turned.tolist() == [bias > 0]
    if bias > 0:
        assert 0.8 < yaw < 1.7
    else:
        assert abs(yaw) < 0.02


def test_the_script_refuses_bad_arguments_before_reading_data(tmp_path):
    import importlib.util
    import os

    from dexsingrasp_ms.cloud_encoder import PointNetEncoder
    from dexsingrasp_ms.distill.bc import student_checkpoint
    from dexsingrasp_ms.io_utils import torch_save_atomic

    spec = importlib.util.spec_from_file_location(
        "train_turn_router", os.path.join(os.path.dirname(__file__), "..", "scripts", "train_turn_router.py")
    )
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    for name, seed in (("a", 0), ("b", 1)):
        torch.manual_seed(seed)
        torch_save_atomic(student_checkpoint(StudentMLP(hidden=(8,)), "mlp", PointNetEncoder(), "e"), tmp_path / name)
    base = dict(straight=str(tmp_path / "a"), data=(str(tmp_path / "none"),), out=str(tmp_path / "o.pt"))
    cases = [
        (dict(), "exactly one"),
        (dict(turn="x", turn_weight=2.0), "exactly one"),
        (dict(turn_weight=0.0), "must be > 0"),
        (dict(turn=str(tmp_path / "b")), "different encoders"),
    ]
    for kw, msg in cases:
        with pytest.raises(SystemExit, match=msg):
            script.main(script.Args(**base, **kw))
    with pytest.raises(SystemExit, match="name at least one"):
        script.main(script.Args(**dict(base, data=()), turn_weight=2.0))
    assert not (tmp_path / "o.pt").exists()


def test_the_shipped_routed_student_acts_from_its_checkpoint_alone():
    """checkpoints/student_R.pt: the turn student (on the R-n teachers' rotation palm), the straight student
    (checkpoints/student.pt's network) and the router, loaded without unpickling code; it routes and acts."""
    import os

    import gymnasium as gym

    import dexsingrasp_ms  # noqa: F401
    from dexsingrasp_ms.policies.specs import make_policy
    from dexsingrasp_ms.policies.student import load_student_checkpoint

    root = os.path.join(os.path.dirname(__file__), "..", "checkpoints")
    ckpt = load_student_checkpoint(os.path.join(root, "student_R.pt"))
    straight = load_student_checkpoint(os.path.join(root, "student.pt"))
    entry = ckpt["turn_router"]
    assert entry["turn_steps"] == 32 and entry["value"] == 1.0 and entry["report"]["turn_student"]["weight"] == 1.0
    # the threshold chosen on selection seeds; the classifier learnt from the 8 DAgger rounds, the turn student
    # from those and the round collected on the turned layouts
    assert entry["threshold"] == 0.2 and entry["report"]["best_f1_threshold"] == 0.5
    assert len(entry["report"]["router_data"]) == 8 and len(entry["report"]["data"]) == 9
    assert all(torch.equal(entry["straight"]["model"][k], v) for k, v in straight["model"].items())
    assert all(torch.equal(ckpt["encoder"][k], v) for k, v in straight["encoder"].items())
    policy = make_policy(f"student:{os.path.join(root, 'student_R.pt')}", 1)
    assert policy.routed and policy.env_kwargs["action_config"] == {"enable_rotation": True}
    env = gym.make("DexSinGrasp-R8", num_envs=1, sim_backend="physx_cpu", render_backend="cpu", **policy.env_kwargs)
    try:
        obs, _ = env.reset(seed=0)
        policy.reset()
        for _ in range(3):
            a = policy(obs)
            assert a.shape == (1, 22) and bool(torch.isfinite(a).all()) and float(a.abs().max()) <= 1.0
            obs, *_ = env.step(a)
        assert policy._step.tolist() == [3] and policy.turned.dtype == torch.bool
    finally:
        env.close()


def test_the_straight_route_on_the_rotation_palm_is_the_straight_student_on_its_own_palm():
    """The routed student's straight route (rotation actions at 0, its own previous rotation in its input) acts
    exactly as checkpoints/student.pt does on the palm without rotation: the same actions, bit for bit."""
    import os

    from dexsingrasp_ms.eval.runner import EvalConfig, make_env
    from dexsingrasp_ms.policies.student import StudentPolicy

    root = os.path.join(os.path.dirname(__file__), "..", "checkpoints")
    runs = []
    for name in ("student.pt", "student_R.pt"):
        policy = StudentPolicy(os.path.join(root, name))
        if policy.routed:
            policy.model.threshold = 1.0  # never turn: the straight route on every layout
        env = make_env("R6", EvalConfig(split="test"), policy_env_kwargs=policy.env_kwargs)
        try:
            obs, _ = env.reset(seed=1, options=dict(reconfigure=True))
            policy.reset()
            actions = []
            for _ in range(40):
                actions.append(policy(obs))
                obs, *_ = env.step(actions[-1])
        finally:
            env.close()
        runs.append(torch.cat(actions))
    plain, routed = runs
    keep = [i for i in range(ACT_DIM) if i not in (3, 4, 5)]
    assert torch.equal(plain[:, keep], routed[:, keep])
    assert torch.all(routed[:, ROTATION_ACTIONS] == 0) and plain[:, ROTATION_ACTIONS].abs().max() > 0


def _route_collection(tmp_path, bias: float, out: str) -> dict:
    """One R-4 attempt (seed 5) collected with a routed learner that always (bias > 0) or never turns, for the
    ``turned`` route, into ``tmp_path / out``."""
    from dexsingrasp_ms.distill.collect import CollectConfig, collect

    cfg = CollectConfig(out_dir=str(tmp_path / out), episodes=1, mix={"R4": 1}, keep_failures=True,
                        teachers={"R4": "scripted-random-turn"}, max_attempts_factor=2, seed_offset=5,
                        learner=_routed_checkpoint(tmp_path / f"{out}.pt", bias=bias), beta=0.0,
                        learner_route="turned", progress=False)  # fmt: skip
    return collect(cfg, log=None)["R4"]


@pytest.fixture(scope="module")
def turned_folder(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("turned")
    return tmp / "always", _route_collection(tmp, 5.0, "always")


def test_a_collection_for_one_route_runs_only_the_attempts_routed_that_way(tmp_path, turned_folder):
    """``learner_route``: the attempts a routed learner sends the other way end after its first call and are
    counted but kept nowhere; the ones it sends this way run and are labelled as usual. It needs a routed
    learner."""
    from dexsingrasp_ms.distill import trajectories as tj
    from dexsingrasp_ms.distill.collect import check_route
    from dexsingrasp_ms.policies.student import StudentPolicy

    never = _route_collection(tmp_path, -5.0, "never")
    assert never["kept"] == 0 and never["attempts"] == 2 and never["attempts_this_run"] == 0
    assert sum(len(tj.read_chunk_meta(p)["episodes"]) for p in tj.find_chunks(str(tmp_path / "never" / "R4"))) == 0
    folder, always = turned_folder
    assert always["kept"] == 1 and always["attempts"] == 1
    (path,) = tj.find_chunks(str(folder / "R4"))
    assert tj.read_chunk_meta(path)["dexsingrasp"]["learner_route"] == "turned"
    (ep,) = tj.read_chunk(path)
    assert ep.seed == 5 and ep.actions[0, YAW_ACTION] == 1.0  # the learner drove: its turn ran

    plain = StudentPolicy(_routed_checkpoint(tmp_path / "p.pt", bias=1.0))
    plain.routed = False
    with pytest.raises(ValueError, match="has no turn router"):
        check_route(plain, "turned")
    with pytest.raises(ValueError, match="needs a routed learner; no learner"):
        check_route(None, "straight")
    with pytest.raises(ValueError, match="'sideways'"):
        check_route(plain, "sideways")


def test_the_scripts_cache_encodes_only_new_or_changed_folders(tmp_path, turned_folder, monkeypatch):
    import importlib.util
    import shutil

    from dexsingrasp_ms.io_utils import load_torch_file, torch_save_atomic
    from dexsingrasp_ms.policies.student import load_student_checkpoint

    spec = importlib.util.spec_from_file_location("train_turn_router", "scripts/train_turn_router.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    built = []
    real = script.build_student_dataset
    monkeypatch.setattr(script, "build_student_dataset", lambda d, enc: built.append(d) or real(d, enc))
    a = str(tmp_path / "a")
    shutil.copytree(turned_folder[0], a)
    b = str(tmp_path / "b")
    shutil.copytree(turned_folder[0], b)
    ckpt = load_student_checkpoint(_routed_checkpoint(tmp_path / "s.pt", bias=1.0))
    cache = str(tmp_path / "cache.pt")

    def run(*data):
        built.clear()
        args = script.Args(straight="s.pt", data=data, out="o.pt", turn_weight=3.0, cache=cache)
        return script.encoded(args, ckpt)

    first = run(a)
    assert built == [a] and len(first) == 1 and len(first[0]) == 1
    both = run(a, b)
    assert built == [b]  # a came from the cache
    assert torch.equal(both[0].obs[0], first[0].obs[0]) and torch.equal(both[1].obs[0], first[0].obs[0])
    assert run(b, a) and built == []
    cached = load_torch_file(cache)
    cached["folders"][a]["chunks"][0][1] += 1  # as if a's chunk file had grown
    torch_save_atomic(cached, cache)
    assert run(a, b) and built == [a]
    other = dict(ckpt, encoder={k: v + 1 for k, v in ckpt["encoder"].items()})
    built.clear()
    script.encoded(script.Args(straight="s.pt", data=(a,), out="o.pt", turn_weight=3.0, cache=cache), other)
    assert built == [a]  # another encoder: encoded again


def test_the_script_fits_the_classifier_on_router_data_and_the_turn_student_on_data(tmp_path, monkeypatch):
    """``--router-data``: the classifier and the turn's length come from those folders' first steps; the turn
    student's episodes and their weights from ``--data`` (a DAgger round collected on routed layouts only)."""
    import importlib.util

    from dexsingrasp_ms.cloud_encoder import PointNetEncoder
    from dexsingrasp_ms.distill.bc import student_checkpoint
    from dexsingrasp_ms.io_utils import load_torch_file, torch_save_atomic

    spec = importlib.util.spec_from_file_location("train_turn_router", "scripts/train_turn_router.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)

    def episode(turn_steps: int, length: int = 40):
        a = torch.zeros(length, ACT_DIM)
        a[:turn_steps, YAW_ACTION] = 1.0
        return a

    folders = {  # folder -> episodes' turn lengths (label = executed)
        "teachers": [32, 0, 30, 0, 34],
        "routed": [20, 20, 3, 0],  # with these the median turn would be 20
    }

    def first_steps(data):
        eps = [n for d in data for n in folders[d]]
        acts = [episode(n) for n in eps]
        return torch.rand(len(eps), 64, 3), acts, acts, ["R4"] * len(eps), list(range(len(eps)))

    seen = {}

    def fit_classifier(clouds, first, cfg, log=print):
        seen["classifier_episodes"] = len(clouds)
        return TurnClassifier(cells=cfg.cells), 0.5, 1.0, {}

    def fit(datasets, encoder, encoder_path, cfg, extra, weights):
        seen["weights"] = weights
        return student_checkpoint(StudentMLP(hidden=(8,)), "mlp", encoder, encoder_path, extra), 0.0

    monkeypatch.setattr(script, "load_first_steps", first_steps)
    monkeypatch.setattr(script, "fit_turn_classifier", fit_classifier)
    monkeypatch.setattr(script, "encoded", lambda args, ckpt: [[None] * 5, [None] * 4])  # episodes per folder
    monkeypatch.setattr(script, "fit_student", fit)
    monkeypatch.setattr(script, "data_hand", lambda data: {})
    torch_save_atomic(student_checkpoint(StudentMLP(hidden=(8,)), "mlp", PointNetEncoder(), "e"), tmp_path / "s.pt")
    out = tmp_path / "o.pt"
    script.main(script.Args(straight=str(tmp_path / "s.pt"), data=("teachers", "routed"), router_data=("teachers",),
                            out=str(out), turn_weight=3.0))  # fmt: skip
    assert seen["classifier_episodes"] == 5  # the teachers' folder only
    entry = load_torch_file(out)["turn_router"]
    assert entry["turn_steps"] == 32  # the median of the teachers' 32, 30, 34
    assert entry["report"]["router_data"] == ["teachers"] and entry["report"]["data"] == ["teachers", "routed"]
    # the turn student's 9 episodes: those with at least half a turn (16 steps) drawn 3x
    assert seen["weights"] == [3.0, 1.0, 3.0, 1.0, 3.0, 3.0, 3.0, 1.0, 1.0]
