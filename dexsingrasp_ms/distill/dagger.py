"""DAgger for the point-cloud student: roll the student out, label every state with the teacher.

Behaviour cloning of teacher episodes alone leaves the student on states the teacher never visits
within a few dozen steps, where it was never labelled. DAgger (Ross et al., 2011) fixes that by
aggregation: round 0 is the teacher's own episodes (with DART action noise, Laskey et al., 2017);
round ``r >= 1`` is driven by the student of round ``r - 1``, the teacher's action executed instead
at each step with probability ``beta_r`` (:func:`~dexsingrasp_ms.rl.behaviour_cloning.dagger_beta`), and every
step of every episode, failed ones included, is labelled with the teacher's mean action on the
privileged 168-D state the env returns beside the student's observation. After each round a
fresh student is fitted on all rounds so far.

Each task has its own teacher (``teachers``): a curriculum's last teacher can forget the first
tasks (docs/notes/student_dagger.md).

Run layout (``out_dir``)::

    rounds/round_NNN/      one collection folder per round (scripts/collect_teacher_data.py's
                           format: <task>/<task>_<first>.h5/.json chunks, collection.json)
    encoder.pt             the point-cloud encoder, then frozen: pre-trained on round 0's clouds, or
                           a copy of ``encoder`` taken when the first fit needs it (a resume keeps it)
    students/round_NNN.pt  the student fitted on rounds 0..NNN (student checkpoint format)
    student.pt             the last round's student
    history.json           per round: beta, episodes, labelled steps, rollout SR, wall clock (collection,
                           fit, and the whole round: collection, encoding and fit)

Every piece resumes: a round's collection continues from its finished chunks (no episode
duplicated or dropped), an existing encoder or round student is reused, and a round folder
written with other settings is refused. Round ``r`` resets attempt ``i`` with seed
``seed_offset + r * round_seed_stride + i``; all of them are far from the evaluation seeds.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import asdict, dataclass, field

import torch

from dexsingrasp_ms import seeds
from dexsingrasp_ms.cloud_encoder import load_encoder
from dexsingrasp_ms.distill import trajectories as tj
from dexsingrasp_ms.distill.bc import student_checkpoint
from dexsingrasp_ms.distill.collect import (
    CollectConfig,
    collect,
    collect_on_ray,
    episode_targets,
    hand_kwargs_of,
    task_progress,
    teacher_spec,
)
from dexsingrasp_ms.distill.dataset import StudentDataset, build_student_dataset, load_clouds
from dexsingrasp_ms.distill.pretrain import PretrainConfig, pretrain_autoencoder
from dexsingrasp_ms.envs.observation import STUDENT_DIM
from dexsingrasp_ms.io_utils import copy_atomic, torch_save_atomic, write_json_atomic
from dexsingrasp_ms.policies.student_networks import build_student
from dexsingrasp_ms.rl import behaviour_cloning as bcl
from dexsingrasp_ms.tasks import RANDOM_TASKS


@dataclass
class DaggerConfig:
    out_dir: str = os.path.join("runs", "student")
    mix: dict = field(default_factory=lambda: {"D4": 1.0, "D6": 2.0, "D8": 2.0})
    """tasks and their share of each round's episodes (the paper's dense shares: D-4 10%, D-6 and D-8 20% each)."""
    teachers: dict = field(default_factory=lambda: {t: f"ckpt:checkpoints/teacher_{t}.pt" for t in ("D4", "D6", "D8")})
    """policy spec per task (tasks not named use ``dense_teacher`` / ``random_teacher``)."""
    dense_teacher: str = "scripted"
    random_teacher: str = "scripted"
    rounds: int = 3
    """DAgger rounds after round 0."""
    round0_episodes: int = 160
    round_episodes: int = 120
    round0_noise: float = 0.1
    """std of the action noise of round 0 (the teacher's own episodes, labelled with its mean)."""
    beta0: float = 0.5
    beta_decay: float = 0.0
    """round r >= 1 executes the teacher with probability beta0 * beta_decay^(r-1)."""
    seed_offset: int = seeds.DAGGER
    round_seed_stride: int = seeds.ROUND_STRIDE
    chunk_size: int = 10
    encoder: str | None = None
    """a pre-trained encoder checkpoint; None: pre-train one on round 0's clouds."""
    pointcloud_source: str = "render"
    """the collection envs' point clouds: ``render`` (the cameras rendered) or ``mesh`` (computed from the bodies'
    shapes, no rendering: dexsingrasp_ms.envs.mesh_cloud)"""
    encoder_epochs: int = 6
    encoder_max_clouds: int = 3000
    """autoencoder pre-training budget: ~1.3 s per batch of 64 clouds on one core, so these
    defaults take ~6 minutes."""
    encoder_stride: int = 2
    hidden: tuple[int, ...] = (512, 512, 256)
    bc_steps: int = 8000
    bc_batch: int = 512
    bc_lr: float = 1e-3
    bc_ema: float = 0.999
    seed: int = 0
    ray: str | None = None
    """run each round's chunks of attempts as Ray tasks (:func:`~dexsingrasp_ms.distill.collect.collect_on_ray`, the
    same chunk files), one env per core: ``"local"`` starts a local Ray instance on this machine's cores, or a
    cluster's address; None: one env in this process. Needs the ``distributed`` extra."""
    fit_threads: int = 0
    """torch threads while the clouds are encoded and the student is fitted (nothing else runs then); 0: every
    core. The collection keeps the process's own setting."""
    progress: bool = True

    def validate(self) -> None:
        if self.fit_threads < 0:
            raise ValueError(f"fit_threads must be >= 0 (0: every core), got {self.fit_threads}")
        if self.rounds < 0:
            raise ValueError(f"rounds must be >= 0, got {self.rounds}")
        if self.round0_episodes < 1 or (self.rounds > 0 and self.round_episodes < 1):
            raise ValueError(
                f"round0_episodes and round_episodes must be >= 1, got {self.round0_episodes}, {self.round_episodes}"
            )
        if not (0.0 <= self.beta0 <= 1.0 and 0.0 <= self.beta_decay <= 1.0):
            raise ValueError(f"beta0 and beta_decay must be in [0, 1], got {self.beta0}, {self.beta_decay}")
        if self.bc_steps < 0 or self.bc_batch < 1 or not self.bc_lr > 0:
            raise ValueError(f"bad BC settings: steps {self.bc_steps}, batch {self.bc_batch}, lr {self.bc_lr}")
        if self.round_seed_stride < self.max_attempts():
            raise ValueError(
                f"round_seed_stride {self.round_seed_stride} is below the attempts a round may use "
                f"({self.max_attempts()}): rounds would share seeds"
            )
        episode_targets(max(self.round0_episodes, self.round_episodes), self.mix)  # checks the mix
        kept = os.path.isfile(os.path.join(self.out_dir, "encoder.pt"))  # (a resumed run keeps its copy)
        if self.encoder is not None and not kept and not os.path.isfile(self.encoder):  # (fail now, not after round 0)
            raise FileNotFoundError(f"encoder checkpoint {self.encoder!r} does not exist")

    def max_attempts(self) -> int:
        """The most attempts a round's collection may use (the collector's give-up factor)."""
        return math.ceil(CollectConfig.max_attempts_factor * max(self.round0_episodes, self.round_episodes))

    def beta(self, r: int) -> float:
        return bcl.dagger_beta(r, self.beta0, self.beta_decay)

    def round_dir(self, r: int) -> str:
        return os.path.join(self.out_dir, "rounds", f"round_{r:03d}")

    def student_path(self, r: int) -> str:
        return os.path.join(self.out_dir, "students", f"round_{r:03d}.pt")

    def collect_config(self, r: int) -> CollectConfig:
        """Round ``r``'s collection: the teachers drive round 0; the round ``r - 1`` student the others."""
        return CollectConfig(
            out_dir=self.round_dir(r),
            episodes=self.round0_episodes if r == 0 else self.round_episodes,
            mix=dict(self.mix),
            dense_teacher=self.dense_teacher,
            random_teacher=self.random_teacher,
            teachers=dict(self.teachers),
            keep_failures=True,
            seed_offset=self.seed_offset + r * self.round_seed_stride,
            chunk_size=self.chunk_size,
            action_noise=self.round0_noise if r == 0 else 0.0,
            learner=None if r == 0 else self.student_path(r - 1),
            beta=self.beta(r),
            pointcloud_source=self.pointcloud_source,
            progress=self.progress,
        )


#: ``scripts/train_dagger.py --preset NAME``: the D-n student (the default, ``checkpoints/student.pt``) and an
#: R-n student (not shipped: docs/notes/student_dagger.md): R-4 / R-6 / R-8 in the paper's shares (1 : 2 : 2), each
#: labelled by its shipped teacher (``teacher_R*.pt``, the default palm; the rotation palm's R-n students were
#: labelled by ``teacher_rotation_R*.pt``); it starts from the D-n student's encoder (end-to-end fine-tuned on D-n
#: clouds) instead of pre-training one.
PRESETS = {
    "dense": DaggerConfig(),
    "random": DaggerConfig(
        out_dir=os.path.join("runs", "student_R"),
        mix={"R4": 1.0, "R6": 2.0, "R8": 2.0},
        teachers={t: f"ckpt:checkpoints/teacher_{t}.pt" for t in RANDOM_TASKS},
        round0_episodes=150,
        round_episodes=120,
        seed_offset=seeds.DAGGER_RANDOM,
        encoder=os.path.join("checkpoints", "student.pt"),
    ),
}


def mix_hand_kwargs(cfg: DaggerConfig) -> dict:
    """The hand options (:func:`~dexsingrasp_ms.distill.collect.hand_kwargs_of`) the mix's teachers share: the
    student is collected, recorded and evaluated on them. ValueError where two tasks' teachers need different
    ones (the D-n teachers' palm without rotation, the R-n teachers' with it): distil those into two students."""
    from dexsingrasp_ms.policies.specs import make_policy
    from dexsingrasp_ms.tasks import normalize_task

    ccfg = cfg.collect_config(0)
    hands = {t: hand_kwargs_of(make_policy(teacher_spec(ccfg, normalize_task(t)), 1)) for t in cfg.mix}
    first = next(iter(hands.values()))
    if any(h != first for h in hands.values()):
        raise ValueError(f"the mix's teachers run on different hand options {hands}: one student needs one hand")
    return first


def round_outcome(round_dir: str) -> dict:
    """Episodes, labelled steps and rollout success (overall and per task) of a collected round."""
    out = dict(episodes=0, steps=0, successes=0, per_task={})
    for task in sorted(os.listdir(round_dir)) if os.path.isdir(round_dir) else []:
        if not os.path.isdir(os.path.join(round_dir, task)):
            continue
        _, _, metas = task_progress(os.path.join(round_dir, task), task)
        eps = [e for m in metas for e in m["episodes"]]
        ok = sum(bool(e["info"]["success"]) for e in eps)
        steps = sum(int(e["elapsed_steps"]) for e in eps)
        out["per_task"][task] = dict(episodes=len(eps), successes=ok, sr=ok / max(1, len(eps)))
        out["episodes"] += len(eps)
        out["steps"] += steps
        out["successes"] += ok
    out["sr"] = out["successes"] / max(1, out["episodes"])
    return out


def fit_student(
    datasets, encoder, encoder_path: str, cfg: DaggerConfig, extra: dict, episode_weights=None
) -> tuple[dict, float]:
    """A fresh student fitted on the steps of ``datasets`` (StudentDatasets): its checkpoint and last loss.
    ``episode_weights`` (one per episode, in the datasets' order; None: uniform) sets how often each
    episode's steps are drawn into the minibatches."""
    merged = StudentDataset(
        *(sum((getattr(ds, k) for ds in datasets), []) for k in ("obs", "actions", "tasks", "seeds"))
    )
    obs, label = torch.cat(merged.obs), torch.cat(merged.actions)
    sample = None
    if episode_weights is not None:
        w = torch.as_tensor(episode_weights, dtype=torch.float64)
        if w.shape != (len(merged),) or not bool(torch.isfinite(w).all()) or bool((w < 0).any()) or not w.sum() > 0:
            raise ValueError(f"episode_weights must be {len(merged)} finite weights >= 0, not all 0; got {w.shape}")
        step_w = torch.repeat_interleave(w, torch.tensor([len(o) for o in merged.obs]))

        def sample(n: int, gen: torch.Generator):
            idx = torch.multinomial(step_w, n, replacement=True, generator=gen)
            return obs[idx], label[idx]

    with torch.random.fork_rng():
        torch.manual_seed(cfg.seed)
        model = build_student("mlp", obs_dim=STUDENT_DIM, hidden=cfg.hidden)
    model.set_normalizer(*merged.normalizer())
    opt = torch.optim.Adam(model.parameters(), lr=cfg.bc_lr)
    gen = torch.Generator().manual_seed(cfg.seed)
    model.train()
    loss = bcl.fit_bc(model, model, obs, label, cfg.bc_steps, opt, cfg.bc_batch, cfg.bc_lr, cfg.bc_ema, gen, sample)
    model.eval()
    ckpt = student_checkpoint(model, "mlp", encoder, encoder_path, dict(extra, bc_loss=loss, steps=int(len(obs))))
    return ckpt, loss


def _history(path: str) -> list[dict]:
    return list(tj.read_json(path)["rounds"]) if os.path.isfile(path) else []


def _encoder(cfg: DaggerConfig, encoder_path: str, log):
    """The frozen encoder, kept in the run as ``encoder_path``: a copy of ``cfg.encoder`` (taken the first time,
    so a resumed run encodes every round with the same weights even if that file changed since), or the run's
    own, pre-trained on round 0's clouds."""
    if not os.path.isfile(encoder_path):
        if cfg.encoder is not None:
            if not os.path.isfile(cfg.encoder):
                raise FileNotFoundError(f"encoder checkpoint {cfg.encoder} does not exist")
            encoder = load_encoder(cfg.encoder)  # refuses a file without a valid encoder before anything is copied
            keep = dict(encoder=encoder.state_dict(), encoder_config=encoder.config, source=str(cfg.encoder))
            torch_save_atomic(keep, encoder_path)
            log(f"[dagger] encoder: a copy of {cfg.encoder} -> {encoder_path}")
            return encoder
        else:
            clouds = load_clouds(cfg.round_dir(0), cfg.encoder_max_clouds, cfg.encoder_stride, cfg.seed)
            log(f"[dagger] pre-training the encoder on {len(clouds)} round-0 clouds")
            pretrain_autoencoder(
                clouds, encoder_path, PretrainConfig(epochs=cfg.encoder_epochs, seed=cfg.seed), progress=cfg.progress
            )
    elif cfg.encoder is not None:
        log(f"[dagger] encoder: the run's copy {encoder_path} (of {cfg.encoder})")
    return load_encoder(encoder_path)


def train_dagger(cfg: DaggerConfig, log=print) -> dict:
    """Run (or resume) round 0 .. ``cfg.rounds``; returns the history and the final student's path."""
    cfg.validate()
    hand = mix_hand_kwargs(cfg)
    os.makedirs(os.path.join(cfg.out_dir, "students"), exist_ok=True)
    hist_path = os.path.join(cfg.out_dir, "history.json")
    history = {h["round"]: h for h in _history(hist_path)}
    encoder_path = os.path.join(cfg.out_dir, "encoder.pt")
    datasets: list = []
    encoder = None
    for r in range(cfg.rounds + 1):
        t0 = time.time()
        ccfg = cfg.collect_config(r)
        log(f"[dagger] round {r}: beta {ccfg.beta:g}, {ccfg.episodes} episodes -> {ccfg.out_dir}")
        if cfg.ray is not None:
            collect_on_ray(ccfg, address=cfg.ray, log=log)
        else:
            collect(ccfg, log=log)
        t_collect = time.time() - t0
        path = cfg.student_path(r)
        if os.path.isfile(path) and r in history:
            log(f"[dagger] round {r}: student exists ({path})")
            continue
        threads = torch.get_num_threads()
        torch.set_num_threads(cfg.fit_threads or os.cpu_count() or 1)
        try:
            if encoder is None:
                encoder = _encoder(cfg, encoder_path, log)
            # rounds are encoded only when a fit needs them (a finished run resumes without encoding)
            for i in range(len(datasets), r + 1):
                datasets.append(build_student_dataset(cfg.round_dir(i), encoder, progress=cfg.progress))
            t1 = time.time()
            outcome = round_outcome(cfg.round_dir(r))
            extra = dict(dagger=dict(round=r, config=asdict(cfg), rounds=[cfg.round_dir(i) for i in range(r + 1)]))
            if hand:
                extra["hand_env_kwargs"] = hand
            if cfg.pointcloud_source != "render":  # the evaluator and make_env_for run it on the source it learned on
                extra["pointcloud_source"] = cfg.pointcloud_source
            ckpt, loss = fit_student(datasets, encoder, encoder_path, cfg, extra)
        finally:
            torch.set_num_threads(threads)
        torch_save_atomic(ckpt, path)
        history[r] = dict(
            round=r, beta=ccfg.beta, driver="teacher" if r == 0 else f"student round {r - 1}",
            episodes=outcome["episodes"], labelled_steps=outcome["steps"], rollout_sr=outcome["sr"],
            rollout_per_task=outcome["per_task"], total_steps=sum(ds.num_steps for ds in datasets),
            bc_loss=loss, collect_s=round(t_collect, 1), train_s=round(time.time() - t1, 1),
            round_s=round(time.time() - t0, 1),
        )  # fmt: skip
        write_json_atomic(hist_path, dict(config=asdict(cfg), rounds=[history[k] for k in sorted(history)]))
        log(
            f"[dagger] round {r}: {outcome['episodes']} episodes, {outcome['steps']} steps labelled, "
            f"rollout SR {100 * outcome['sr']:.0f}%, BC loss {loss:.4f} -> {path} ({time.time() - t0:.0f} s)"
        )
    final = os.path.join(cfg.out_dir, "student.pt")
    copy_atomic(cfg.student_path(cfg.rounds), final)
    return dict(history=[history[k] for k in sorted(history)], student=final)
