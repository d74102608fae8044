"""Collect teacher data for distillation: roll teachers out in point-cloud mode and store chunks.

Each task's episodes go to ``<out>/<task>/<task>_<first>.h5/.json`` (:mod:`.trajectories`), in chunks
of ``chunk_size`` attempts. Attempt ``i`` of a task is reset with seed ``seed_offset + i``, so the
same settings always give the same data. A collection resumes where it stopped: every finished
chunk records its attempt range, so the next attempt index and the number of kept episodes are
read back from the chunk files and no episode is duplicated or lost (at most the chunk in
progress, ``chunk_size`` attempts, is redone). ``<out>/collection.json`` keeps the settings; a
resume with different data-shaping settings is refused.

The env is the task with ``obs_mode="pointcloud"``, ``student_obs`` (the cloud without the robot and
the 147-D student pieces) and ``privileged_state`` (the teacher's 168-D vector in ``obs["state"]``),
rebuilt at every reset (``reconfiguration_freq=1``) so that each episode starts from a fresh PhysX
scene and replays exactly from its seed.
"""

from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import torch

from dexsingrasp_ms import seeds
from dexsingrasp_ms.distill import trajectories as tj
from dexsingrasp_ms.io_utils import write_json_atomic
from dexsingrasp_ms.tasks import env_id, normalize_task, task_spec, uses_split

#: The paper's mix: D-4 and R-4 10% each, D-6, D-8, R-6, R-8 20% each.
PAPER_MIX = {"D4": 0.1, "D6": 0.2, "D8": 0.2, "R4": 0.1, "R6": 0.2, "R8": 0.2}
#: Settings that change the data; a resume must use the same ones.
DATA_SETTINGS = (
    "dense_teacher", "random_teacher", "teachers", "keep_failures", "seed_offset", "num_points", "sampler", "split",
    "action_noise", "beta", "learner_route", "pointcloud_source",
)  # fmt: skip
# (``learner`` is recorded in each chunk's meta but not compared: it is a path, and a run folder may move)


@dataclass
class CollectConfig:
    out_dir: str = os.path.join("outputs", "teacher_data")
    episodes: int = 1000
    """episodes to keep in total (successful ones unless ``keep_failures``), split by ``mix``."""
    mix: dict = field(default_factory=lambda: dict(PAPER_MIX))
    dense_teacher: str = "scripted"
    """policy spec (``scripted``, ``ckpt:teacher_D8.pt``, ...) for the D-n tasks."""
    random_teacher: str = "scripted"
    """policy spec for the R-n tasks (the paper: the R-8 teacher)."""
    teachers: dict = field(default_factory=dict)
    """per-task policy specs that override ``dense_teacher`` / ``random_teacher`` (e.g. ``{"D4":
    "ckpt:checkpoints/teacher_D4.pt"}``: a curriculum's last teacher may have forgotten the first tasks)."""
    keep_failures: bool = False
    seed_offset: int = seeds.STUDENT_COLLECTION
    chunk_size: int = 10
    max_attempts_factor: float = 5.0
    """give up on a task after ``ceil(factor * target)`` attempts (a weak teacher)."""
    num_points: int = 1024
    sampler: str = "voxel"
    pointcloud_source: str = "render"
    """the env's ``pointcloud_source``: ``render`` (the cameras rendered) or ``mesh`` (no rendering)"""
    split: str = "train"
    """arrangement split of the R-n tasks."""
    action_noise: float = 0.0
    """std of Gaussian noise added to the executed action (clipped to [-1, 1]; seeded by the episode
    seed); the label stays the teacher's mean action. Noise shows the student the teacher's
    corrections around its own path (as in DART), which plain BC otherwise never sees."""
    learner: str | None = None
    """a student checkpoint that drives the episodes (DAgger): at each step the teacher's action is
    executed with probability ``beta`` (a seeded coin per step), the learner's otherwise; every step
    is labelled with the teacher's mean action. The env then also computes ``obs["student"]``."""
    beta: float = 1.0
    learner_route: str | None = None
    """with a routed learner (:mod:`~dexsingrasp_ms.distill.turn_router`): run only the attempts it routes this way
    (``"turned"`` or ``"straight"``); the others end after its first call, are counted as attempts and kept
    nowhere. A DAgger round for one of its students, on the states that student meets."""
    progress: bool = True


ROUTES = ("turned", "straight")


def check_route(learner, route: str | None) -> None:
    """``learner_route`` needs a routed learner: ValueError naming what is missing."""
    if route is None:
        return
    if route not in ROUTES:
        raise ValueError(f"learner_route must be one of {ROUTES} or None, got {route!r}")
    if learner is None or not getattr(learner, "routed", False):
        where = "no learner" if learner is None else f"the learner {learner.path} has no turn router"
        raise ValueError(f"learner_route={route!r} needs a routed learner; {where}")


def teacher_spec(cfg: CollectConfig, task: str) -> str:
    """The policy spec that labels (and, without a learner, drives) ``task``."""
    for k, v in cfg.teachers.items():
        if normalize_task(k) == task:
            return v
    return cfg.random_teacher if task_spec(task).layout == "random" else cfg.dense_teacher


def episode_targets(total: int, mix: dict) -> dict[str, int]:
    """Episodes per task: ``total`` split by the ``mix`` weights (largest-remainder rounding)."""
    if total < 1:
        raise ValueError(f"episodes must be >= 1, got {total}")
    if not mix:
        raise ValueError("the task mix is empty")
    mix = {normalize_task(k): float(v) for k, v in mix.items()}
    bad = {k: v for k, v in mix.items() if not v >= 0 or not math.isfinite(v)}
    if bad or sum(mix.values()) <= 0:
        raise ValueError(f"task mix weights must be >= 0 with a positive sum, got {mix}")
    s = sum(mix.values())
    exact = {k: total * v / s for k, v in mix.items()}
    out = {k: int(math.floor(x)) for k, x in exact.items()}
    for k in sorted(exact, key=lambda k: out[k] - exact[k])[: total - sum(out.values())]:
        out[k] += 1
    return {k: n for k, n in out.items() if n > 0}


def hand_kwargs_of(policy) -> dict:
    """The env options that choose a policy's hand and control (``robot_uids``, ``dexterity``, ``action_config``:
    e.g. the R-n teachers' rotation action), from its ``env_kwargs``, the palm lock stated (a policy without
    ``env_kwargs`` runs the default hand: :func:`~dexsingrasp_ms.hand_options.hand_to_record`)."""
    from dexsingrasp_ms.hand_options import hand_to_record

    return hand_to_record(getattr(policy, "env_kwargs", None) or {})


def check_learner_hand(learner, teacher_hand: dict, task: str) -> None:
    """A learner must drive the hand its teacher labels on: ValueError naming both where they differ."""
    if learner is not None and hand_kwargs_of(learner) != teacher_hand:
        raise ValueError(
            f"{task}: the learner {learner.path} was trained on the hand options {hand_kwargs_of(learner)}, "
            f"its teacher runs on {teacher_hand}"
        )


def make_collection_env(task: str, cfg: CollectConfig, hand_kwargs: dict | None = None):
    """The task's point-cloud env for collection (with ``student_encoder=cfg.learner`` when a learner drives),
    on the hand and control the teacher needs (``hand_kwargs``, :func:`hand_kwargs_of`)."""
    import gymnasium as gym
    from mani_skill.utils.gym_utils import find_max_episode_steps_value

    import dexsingrasp_ms.envs  # noqa: F401  (registers the tasks)

    kwargs = dict(
        obs_mode="pointcloud",
        student_obs=True,
        privileged_state=True,
        num_points=cfg.num_points,
        pointcloud_sampler=cfg.sampler,
        pointcloud_source=cfg.pointcloud_source,
        reconfiguration_freq=1,
        sim_backend="physx_cpu",
        control_mode="dexsingrasp",
        **(hand_kwargs or {}),
    )
    if cfg.pointcloud_source == "mesh":
        kwargs["render_backend"] = "none"  # nothing is rendered
    elif not torch.cuda.is_available():
        kwargs["render_backend"] = "cpu"
    if uses_split(task):
        kwargs["split"] = cfg.split
    if cfg.learner is not None:
        kwargs["student_encoder"] = str(cfg.learner)
    env = gym.make(env_id(task), **kwargs)
    env_info = dict(
        env_id=f"dexsingrasp_ms:DexSinGrasp-{task}",
        env_kwargs=kwargs,
        max_episode_steps=int(find_max_episode_steps_value(env)),
    )
    return env, env_info


def _np_tree(tree):
    if isinstance(tree, dict):
        return {k: _np_tree(v) for k, v in tree.items()}
    return torch.as_tensor(tree).detach().cpu().numpy()[0]


def _stack_trees(trees: list):
    if isinstance(trees[0], dict):
        return {k: _stack_trees([t[k] for t in trees]) for k in trees[0]}
    return np.stack(trees)


def run_episode(
    env, policy, seed: int, episode_id: int, teacher: str, action_noise: float = 0.0, learner=None, beta: float = 1.0,
    route: str | None = None,
) -> tj.Episode | None:
    """One episode from ``reset(seed=seed)`` until success or the time limit, every step labelled
    with the teacher ``policy``'s mean action on the privileged state. The executed action is that
    mean (plus seeded Gaussian ``action_noise``), or, with a ``learner`` (a policy on the env's
    observation dict), the learner's action at each step where a coin seeded by ``seed`` falls above
    ``beta``. With a ``route`` (a routed learner's ``"turned"`` / ``"straight"``), None where the learner's
    first call routes the episode the other way."""
    base = env.unwrapped
    obs, _ = env.reset(seed=seed)
    policy.reset()
    clouds, pieces, states, envs = [], [], [], []

    def record(o):
        clouds.append(o["pointcloud"]["xyzw"][0, :, :3].cpu().numpy().astype(np.float16))
        pieces.append(o["student_state"][0].cpu().numpy())
        states.append(o["state"][0].cpu().numpy())
        envs.append(_np_tree(base.get_state_dict()))

    record(obs)
    actions, means, rewards, term, trunc, succ, fail = [], [], [], [], [], [], []
    info = {}
    noise_rng = torch.Generator().manual_seed(int(seed))
    coin_rng = torch.Generator().manual_seed(int(seed) + 1)
    if learner is not None:
        learner.reset()
    while True:
        with torch.no_grad():
            mean = torch.as_tensor(policy(obs["state"])).reshape(1, -1).float().cpu()
        a = mean
        if action_noise > 0:
            a = (mean + action_noise * torch.randn(mean.shape, generator=noise_rng)).clamp(-1.0, 1.0)
        if learner is not None:
            # the learner sees every step (a routed student counts its steps), its action runs where the coin says
            with torch.no_grad():
                own = torch.as_tensor(learner(obs)).reshape(1, -1).float().cpu().clamp(-1.0, 1.0)
            if route is not None and not actions and bool(learner.turned[0]) != (route == "turned"):
                return None
            if float(torch.rand((), generator=coin_rng)) >= beta:
                a = own
        if (action_noise > 0 or learner is not None) and hasattr(policy, "executed"):
            policy.executed(a)  # a policy that integrates its own commands follows the real ones
        obs, r, te, tr, info = env.step(a)
        actions.append(a[0].numpy())
        means.append(mean[0].numpy())
        rewards.append(float(torch.as_tensor(r).reshape(-1)[0]))
        term.append(bool(torch.as_tensor(te).reshape(-1)[0]))
        trunc.append(bool(torch.as_tensor(tr).reshape(-1)[0]))
        succ.append(bool(torch.as_tensor(info["success"]).reshape(-1)[0]))
        fail.append(bool(torch.as_tensor(info["fail"]).reshape(-1)[0]))
        record(obs)
        if term[-1] or trunc[-1]:
            break
    acts = np.stack(actions).astype(np.float32)
    mean_acts = np.stack(means).astype(np.float32)
    first = int(torch.as_tensor(info["first_success_step"]).reshape(-1)[0])
    return tj.Episode(
        episode_id=episode_id,
        seed=seed,
        actions=acts,
        teacher_mean_action=mean_acts,
        rewards=np.asarray(rewards, np.float32),
        terminated=np.asarray(term),
        truncated=np.asarray(trunc),
        success=np.asarray(succ),
        fail=np.asarray(fail),
        obs=dict(pointcloud=np.stack(clouds), student_state=np.stack(pieces), state=np.stack(states)),
        env_states=_stack_trees(envs),
        info=dict(success=bool(succ[-1]), first_success_step=first, elapsed_steps=len(acts), teacher=teacher),
    )


def task_progress(task_dir: str, task: str) -> tuple[int, int, list[dict]]:
    """(next attempt index, episodes kept, chunk metas) of the finished chunks of one task."""
    metas = [tj.read_chunk_meta(p) for p in tj.find_chunks(task_dir)] if os.path.isdir(task_dir) else []
    metas = [m for m in metas if m["dexsingrasp"].get("task") == task]
    next_attempt = max([m["dexsingrasp"]["attempts"][1] for m in metas], default=0)
    kept = sum(len(m["episodes"]) for m in metas)
    return next_attempt, kept, metas


def _check_settings(cfg: CollectConfig) -> None:
    path = os.path.join(cfg.out_dir, "collection.json")
    mine = {k: getattr(cfg, k) for k in DATA_SETTINGS}
    if os.path.isfile(path):
        old = tj.read_json(path)
        defaults = CollectConfig()
        was = {k: old.get("settings", {}).get(k, getattr(defaults, k)) for k in mine}  # older files lack new keys
        diff = {k: (was[k], v) for k, v in mine.items() if was[k] != v}
        if diff:
            raise ValueError(
                f"{path}: this folder was collected with other settings {diff} (old, new); "
                "use another --out or the same settings to resume"
            )
    write_json_atomic(path, dict(settings=mine, config=asdict(cfg)))


def collect(cfg: CollectConfig, log=print) -> dict:
    """Collect (or resume collecting) teacher data; returns per-task counts and success rates."""
    from dexsingrasp_ms.policies.specs import make_policy

    targets = episode_targets(cfg.episodes, cfg.mix)
    if cfg.chunk_size < 1:
        raise ValueError(f"chunk_size must be >= 1, got {cfg.chunk_size}")
    # fail on bad teacher specs before anything is written
    teachers = {t: make_policy(teacher_spec(cfg, t), 1) for t in targets}
    learner = None
    if cfg.learner is not None:
        if not 0.0 <= cfg.beta <= 1.0:
            raise ValueError(f"beta must be in [0, 1], got {cfg.beta}")
        from dexsingrasp_ms.policies.student import StudentPolicy

        learner = StudentPolicy(cfg.learner)
    check_route(learner, cfg.learner_route)
    os.makedirs(cfg.out_dir, exist_ok=True)
    _check_settings(cfg)
    bar = None
    if cfg.progress:
        from tqdm import tqdm

        bar = tqdm(total=sum(targets.values()), desc="teacher data", unit="ep", file=sys.stderr, dynamic_ncols=True)
    summary = {}
    t0 = time.time()
    try:
        for task, target in targets.items():
            task_dir = os.path.join(cfg.out_dir, task)
            attempt, kept, _ = task_progress(task_dir, task)
            if bar is not None:
                bar.update(min(kept, target))
            max_attempts = math.ceil(cfg.max_attempts_factor * target)
            spec = teacher_spec(cfg, task)
            hand = hand_kwargs_of(teachers[task])
            check_learner_hand(learner, hand, task)
            env = None
            successes = attempts_run = 0
            while kept < target and attempt < max_attempts:
                if env is None:
                    env, env_info = make_collection_env(task, cfg, hand)
                first, episodes = attempt, []
                while attempt < first + cfg.chunk_size and kept + len(episodes) < target and attempt < max_attempts:
                    seed = cfg.seed_offset + attempt
                    ep = run_episode(env, teachers[task], seed, attempt, spec, cfg.action_noise, learner, cfg.beta,
                                     cfg.learner_route)  # fmt: skip
                    attempt += 1
                    if ep is None:  # routed the other way
                        continue
                    attempts_run += 1
                    successes += int(ep.info["success"])
                    if is_kept(ep, cfg):
                        episodes.append(ep)
                        if bar is not None:
                            bar.update(1)
                    if bar is not None:
                        bar.set_postfix(task=task, teacher_sr=f"{100.0 * successes / attempts_run:.0f}%")
                write_task_chunk(task_dir, task, spec, first, attempt, episodes, env_info, cfg)
                kept += len(episodes)
            if env is not None:
                env.close()
            summary[task] = task_summary(task, target, kept, attempt, attempts_run, successes, log)
    finally:
        if bar is not None:
            bar.close()
    summary["_wall_time_s"] = round(time.time() - t0, 1)
    return summary


def is_kept(ep: tj.Episode, cfg: CollectConfig) -> bool:
    """Whether an episode goes into the data (successful ones, or all with ``keep_failures``)."""
    return bool(ep.info["success"]) or cfg.keep_failures


def write_task_chunk(task_dir, task, spec, first, end, episodes, env_info, cfg: CollectConfig) -> None:
    """The chunk file of attempts ``[first, end)`` of ``task`` holding the kept ``episodes``."""
    meta = dict(task=task, teacher=spec, attempts=[first, end], seed_offset=cfg.seed_offset)
    meta.update(keep_failures=cfg.keep_failures, num_points=cfg.num_points, sampler=cfg.sampler)
    meta.update(action_noise=cfg.action_noise, learner=cfg.learner, beta=cfg.beta, learner_route=cfg.learner_route)
    tj.write_chunk(task_dir, tj.chunk_name(task, first), episodes, env_info, meta)


def task_summary(task, target, kept, attempts, attempts_run, successes, log=print) -> dict:
    if kept < target and log:
        log(f"[collect] {task}: gave up after {attempts} attempts with {kept}/{target} episodes kept")
    return dict(target=target, kept=kept, attempts=attempts, attempts_this_run=attempts_run,
                teacher_success_this_run=successes)  # fmt: skip


def _collect_attempts(job: tuple[str, list[int]], cfg: CollectConfig, cwd: str):
    """Run the attempts ``job = (task, attempts)`` here (what each Ray task of :func:`collect_on_ray`
    runs): ``(env_info, [(attempt, success, Episode if kept else None), ...])``."""
    task, attempts = job
    from dexsingrasp_ms.policies.specs import make_policy
    from dexsingrasp_ms.ray_jobs import enter_driver_cwd

    enter_driver_cwd(cwd)
    spec = teacher_spec(cfg, task)
    teacher = make_policy(spec, 1)
    learner = None
    if cfg.learner is not None:
        from dexsingrasp_ms.policies.student import StudentPolicy

        learner = StudentPolicy(cfg.learner)
    check_route(learner, cfg.learner_route)
    hand = hand_kwargs_of(teacher)
    check_learner_hand(learner, hand, task)
    env, env_info = make_collection_env(task, cfg, hand)
    out = []
    try:
        for a in attempts:
            ep = run_episode(env, teacher, cfg.seed_offset + a, a, spec, cfg.action_noise, learner, cfg.beta,
                             cfg.learner_route)  # fmt: skip
            if ep is None:  # routed the other way
                out.append((a, None, None))
            else:
                out.append((a, bool(ep.info["success"]), ep if is_kept(ep, cfg) else None))
    finally:
        env.close()
    return env_info, out


def collect_on_ray(cfg: CollectConfig, address: str | None = None, max_retries: int = 3, log=print) -> dict:
    """:func:`collect` with the chunks of attempts run as Ray tasks (one per chunk, several in
    flight). Chunks are taken in attempt order and the one that reaches a task's target is cut at
    that attempt, so the files are the ones :func:`collect` writes; the collection resumes from the
    same chunk files either way. A chunk whose worker dies is re-run by Ray."""
    from dexsingrasp_ms.policies.specs import make_policy
    from dexsingrasp_ms.ray_jobs import init_ray

    targets = episode_targets(cfg.episodes, cfg.mix)
    if cfg.chunk_size < 1:
        raise ValueError(f"chunk_size must be >= 1, got {cfg.chunk_size}")
    for t in targets:  # bad specs fail before anything is written or sent
        make_policy(teacher_spec(cfg, t), 1)
    if cfg.learner is not None and not 0.0 <= cfg.beta <= 1.0:
        raise ValueError(f"beta must be in [0, 1], got {cfg.beta}")
    if cfg.learner_route is not None:
        from dexsingrasp_ms.policies.student import StudentPolicy

        check_route(StudentPolicy(cfg.learner) if cfg.learner is not None else None, cfg.learner_route)
    os.makedirs(cfg.out_dir, exist_ok=True)
    _check_settings(cfg)
    ray = init_ray(address)
    remote = ray.remote(num_cpus=1, max_retries=max_retries)(_collect_attempts)
    summary, t0 = {}, time.time()
    for task, target in targets.items():
        summary[task] = _collect_task_on_ray(remote, task, target, cfg, t0, log)
    summary["_wall_time_s"] = round(time.time() - t0, 1)
    return summary


def _collect_task_on_ray(remote, task: str, target: int, cfg: CollectConfig, t0: float, log) -> dict:
    from dexsingrasp_ms.ray_jobs import run_jobs

    task_dir = os.path.join(cfg.out_dir, task)
    attempt, kept, _ = task_progress(task_dir, task)
    max_attempts = math.ceil(cfg.max_attempts_factor * target)
    jobs = [list(range(a, min(a + cfg.chunk_size, max_attempts))) for a in range(attempt, max_attempts, cfg.chunk_size)]
    spec = teacher_spec(cfg, task)
    run = successes = 0
    if kept < target:
        results = run_jobs(remote, [(task, j) for j in jobs], (cfg, os.getcwd()), cancel=lambda: kept >= target)
        for i, (env_info, chunk) in results:
            first, episodes = jobs[i][0], []
            for a, success, ep in chunk:
                # success None: an attempt its routed learner sent the other way (not run)
                attempt, run, successes = a + 1, run + int(success is not None), successes + int(bool(success))
                if ep is not None:
                    episodes.append(ep)
                if kept + len(episodes) >= target:
                    break
            write_task_chunk(task_dir, task, spec, first, attempt, episodes, env_info, cfg)
            kept += len(episodes)
            if log:
                log(f"[collect] {task}: {kept}/{target} kept after {attempt} attempts ({time.time() - t0:.0f} s)")
    return task_summary(task, target, kept, attempt, run, successes, log)
