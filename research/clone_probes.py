"""Probes of why a cloned R-n teacher falls short of its demonstrator (docs/notes/teacher_training.md,
"R-4 candidates that test the diagnosis"). Each one reads a run's labelled steps and reports the
numbers the docs quote; none writes into a run directory.

    # held-out action error of a clone with and without the palm target's lead as input
    python research/clone_probes.py lead-fit runs/rnd_R4d/data/round_000.pt
    # the same clone with the lead as input, closed loop on the selection seeds
    python research/clone_probes.py lead-clone runs/rnd_R4d/data/round_000.pt --init checkpoints/teacher_D8.pt
    # one network cloned on several runs' steps (e.g. two tasks'), saved as a checkpoint and evaluated
    python research/clone_probes.py pool --init runs/rnd_R8/checkpoints/best.pt --out outputs/pool_R4R8.pt \\
        runs/rnd_R4d/data/round_000.pt runs/rnd_R8/data/round_000.pt
    # one network per minibatch seed on the same steps, acting as one (the mean of their actions)
    python research/clone_probes.py ensemble runs/rnd_R4d/data/round_000.pt --init checkpoints/teacher_D8.pt \\
        --seeds 0 1 2 3 4 --out outputs/ens_R4.pt
    # the uniform average of checkpoints that share an observation normaliser ("model soup")
    python research/clone_probes.py soup --out outputs/soup_R4.pt A.pt B.pt ...

The cloning is the trainer's round 0 with its defaults (``rl.teacher.bc_fit``, ``TeacherConfig()``:
8000 Adam steps, batch 512, cosine lr 1e-3, weight EMA 0.999, minibatch seed 500); the closed-loop
number is 60 train-split episodes from seed 900000 on ``--task`` (the trainer's selection;
``--eval-seed 960000 --eval-episodes 100``: the validation episodes).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import torch
from ensemble_actor import ensemble_checkpoint, policy_model_from_checkpoint  # research/, beside this file
from palm_target import PalmTargetTracker, episode_leads  # research/, beside this file

from dexsingrasp_ms.envs.observation import OBS_DIM
from dexsingrasp_ms.policies.checkpoint import atomic_save, load_checkpoint
from dexsingrasp_ms.policies.networks import ActorCritic
from dexsingrasp_ms.policies.state_policy import StatePolicy, model_from_checkpoint
from dexsingrasp_ms.rl import behaviour_cloning as bcl
from dexsingrasp_ms.rl.labelled_rollouts import LabelledSteps, load_steps
from dexsingrasp_ms.rl.teacher import TeacherConfig, bc_fit
from dexsingrasp_ms.rl.trainer import make_adam

LEAD_SCALE = 10.0  # leads in dm: the same order as the observation's other features


def _steps(paths: list[str]) -> LabelledSteps:
    return LabelledSteps.cat([load_steps(p)[0] for p in paths])


def _tracker(task: str) -> PalmTargetTracker:
    from dexsingrasp_ms.rl.labelled_rollouts import make_rollout_env

    env = make_rollout_env(task)
    try:
        return PalmTargetTracker.for_env(env)
    finally:
        env.close()


def _clone(model: ActorCritic, data: LabelledSteps, seed: int = 0) -> float:
    """The trainer's round 0 on ``data``: the normaliser fitted to its states, then ``bc_fit`` (its
    minibatches drawn from ``seed``, the trainer's ``--seed``)."""
    cfg = replace(TeacherConfig(), seed=seed)
    bcl.fit_normalizer(model.obs_rms, data.obs)
    opt = make_adam(model.actor.parameters(), cfg.bc_lr)
    return bc_fit(model, data, cfg.bc_steps, opt, cfg, torch.Generator().manual_seed(cfg.seed * 1000 + 500))


def _selection(args, policy) -> str:
    from dexsingrasp_ms.eval.runner import EvalConfig, evaluate_task

    n, seed = args.eval_episodes, args.eval_seed
    res = evaluate_task(args.task, policy, EvalConfig(episodes=n, seed_offset=seed, split="train", progress=False))
    return f"SR {res['sr']:.1f}% AS {res['as']:.1f} ({res['successes']}/{n}, train split, seeds {seed}+)"


class LeadPolicy:
    """A network on the 168-D observation plus the palm target's lead (integrated from the same observations)."""

    def __init__(self, model: ActorCritic, tracker: PalmTargetTracker):
        self.model, self.tracker = model.eval(), tracker

    def reset(self, env_idx=None) -> None:
        self.tracker.reset()

    @torch.no_grad()
    def __call__(self, obs):
        obs = torch.as_tensor(obs, dtype=torch.float32).reshape(-1, OBS_DIM)
        return self.model.mean_action(torch.cat([obs, LEAD_SCALE * self.tracker(obs)], 1)).clamp(-1.0, 1.0)


def lead_fit(args) -> None:
    """Held-out MSE (palm dims 0-2, finger dims 6-21) of a 256-256 clone, 168-D in vs 168 + lead."""
    torch.manual_seed(0)
    s = _steps(args.steps)
    lead = LEAD_SCALE * episode_leads(s.obs, s.episode, _tracker(args.task))
    print(f"{len(s)} steps; mean |lead| x, y, z: {[round(v, 3) for v in (lead.abs().mean(0) / LEAD_SCALE).tolist()]} m")
    eps = torch.unique(s.episode)
    test = torch.isin(s.episode, eps[torch.randperm(len(eps))][: len(eps) // 5])
    for name, x in (("168-D state", s.obs), ("state + palm-target lead", torch.cat([s.obs, lead], 1))):
        mu, sd = x[~test].mean(0), x[~test].std(0).clamp_min(1e-3)
        xn = ((x - mu) / sd).clamp(-5, 5)
        net = torch.nn.Sequential(torch.nn.Linear(x.shape[1], 256), torch.nn.ELU(), torch.nn.Linear(256, 256),
                                  torch.nn.ELU(), torch.nn.Linear(256, 22))  # fmt: skip
        opt = torch.optim.Adam(net.parameters(), 1e-3)
        xt, yt = xn[~test], s.label[~test]
        for _ in range(4000):
            i = torch.randint(0, len(xt), (512,))
            loss = (net(xt[i]) - yt[i]).pow(2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        with torch.no_grad():
            err = (net(xn[test]) - s.label[test]).pow(2)
        print(f"{name}: held-out MSE all {err.mean():.5f}, palm {err[:, :3].mean():.5f}, "
              f"fingers {err[:, 6:].mean():.5f}")


def lead_clone(args) -> None:
    s = _steps(args.steps)
    tracker = _tracker(args.task)
    data = replace(s, obs=torch.cat([s.obs, LEAD_SCALE * episode_leads(s.obs, s.episode, tracker)], 1))
    warm = load_checkpoint(args.init)
    state = dict(warm["model"])
    for k in ("actor.0.weight", "critic.0.weight"):  # the warm start's first layers, zero weights on the lead
        state[k] = torch.cat([state[k], torch.zeros(state[k].shape[0], 3)], 1)
    for k in ("obs_rms.mean", "obs_rms.var"):  # (refitted by _clone)
        state[k] = torch.cat([state[k], torch.zeros(3, dtype=state[k].dtype)])
    model = model_from_checkpoint(dict(warm, obs_dim=data.obs.shape[1], model=state), args.init)
    t0 = time.perf_counter()
    loss = _clone(model, data)
    print(f"cloned {len(s)} steps with the lead as input: loss {loss:.5f}, {time.perf_counter() - t0:.0f} s")
    print(_selection(args, LeadPolicy(model, tracker)))


def pool(args) -> None:
    s = _steps(args.steps)
    warm = load_checkpoint(args.init)
    model = model_from_checkpoint(warm, args.init)
    t0 = time.perf_counter()
    loss = _clone(model, s)
    print(f"cloned {len(s)} steps of {len(args.steps)} files: loss {loss:.5f}, {time.perf_counter() - t0:.0f} s")
    atomic_save(dict(warm, model=model.state_dict(), init_from=args.init, pooled_from=list(args.steps)), args.out)
    print(f"wrote {args.out}")
    print(_selection(args, StatePolicy(model)))


def soup(args) -> None:
    cks = [load_checkpoint(p) for p in args.checkpoints]
    first = cks[0]["model"]
    for p, c in zip(args.checkpoints, cks, strict=True):
        if any(not torch.equal(c["model"][k], first[k]) for k in first if k.startswith("obs_rms")):
            raise ValueError(f"{p}: its observation normaliser differs from {args.checkpoints[0]}'s; a soup needs one")
    avg = {k: torch.stack([c["model"][k].double() for c in cks]).mean(0).to(v.dtype) if v.is_floating_point() else v
           for k, v in first.items()}  # fmt: skip
    souped = dict(cks[0], model=avg, souped_from=list(args.checkpoints))
    atomic_save(souped, args.out)
    print(f"wrote {args.out}: the mean of {len(cks)} networks")
    if args.evaluate:
        print(_selection(args, StatePolicy(model_from_checkpoint(souped, args.out))))


def ensemble(args) -> None:
    """Members cloned on the same steps from the same warm start, one per minibatch seed (each saved
    beside ``--out`` as it finishes, so a killed run resumes), joined into one ensemble checkpoint."""
    s = _steps(args.steps)
    warm = load_checkpoint(args.init)
    out = Path(args.out)
    paths = []
    for seed in args.seeds:
        path = out.with_name(f"{out.stem}_member{seed}.pt")
        if not path.exists():
            model = model_from_checkpoint(warm, args.init)
            t0 = time.perf_counter()
            loss = _clone(model, s, seed)
            atomic_save(dict(warm, model=model.state_dict(), init_from=args.init, cloned_from=list(args.steps)), path)
            print(f"member seed {seed}: loss {loss:.5f}, {time.perf_counter() - t0:.0f} s -> {path}", flush=True)
        paths.append(path)
    ens = ensemble_checkpoint([load_checkpoint(p) for p in paths], paths)
    ens.update(init_from=args.init, cloned_from=list(args.steps), member_seeds=list(args.seeds))
    atomic_save(ens, out)
    print(f"wrote {out}: {len(paths)} members")
    print(_selection(args, StatePolicy(policy_model_from_checkpoint(ens, out))))


def _eval_args(q: argparse.ArgumentParser) -> None:
    q.add_argument("--eval-seed", type=int, default=900_000, help="900000: selection seeds; 960000: validation")
    q.add_argument("--eval-episodes", type=int, default=60)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="probe", required=True)
    for name, fn in (("lead-fit", lead_fit), ("lead-clone", lead_clone), ("pool", pool)):
        q = sub.add_parser(name)
        q.add_argument("steps", nargs="+", help="labelled-steps files (a run's data/round_NNN.pt)")
        q.add_argument("--task", default="R4")
        _eval_args(q)
        if name != "lead-fit":
            q.add_argument("--init", required=True, help="warm-start checkpoint")
        if name == "pool":
            q.add_argument("--out", required=True)
        q.set_defaults(fn=fn)
    q = sub.add_parser("ensemble")
    q.add_argument("steps", nargs="+", help="labelled-steps files (a run's data/round_NNN.pt)")
    q.add_argument("--init", required=True, help="warm-start checkpoint of every member")
    q.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4], help="one member per minibatch seed")
    q.add_argument("--out", required=True)
    q.add_argument("--task", default="R4")
    _eval_args(q)
    q.set_defaults(fn=ensemble)
    q = sub.add_parser("soup")
    q.add_argument("checkpoints", nargs="+")
    q.add_argument("--out", required=True)
    q.add_argument("--task", default="R4")
    q.add_argument("--evaluate", action="store_true", help="and its SR on the evaluation seeds")
    _eval_args(q)
    q.set_defaults(fn=soup)
    args = p.parse_args()
    torch.set_num_threads(2)
    args.fn(args)


if __name__ == "__main__":
    main()
