"""torchrun data-parallel PPO on the CPU: 2 ranks (gloo), 1 physx_cpu env each.

The ranks are started the way torchrun starts them (RANK / WORLD_SIZE / MASTER_* in the
environment, one process each) with ``torch.multiprocessing`` and spawn."""

from __future__ import annotations

import os
import socket
from dataclasses import replace

import torch

from dexsingrasp_ms.policies.checkpoint import load_checkpoint
from dexsingrasp_ms.policies.networks import ActorCritic
from dexsingrasp_ms.rl import PPOConfig, train
from dexsingrasp_ms.rl.distributed import SINGLE, Dist
from dexsingrasp_ms.rl.trainer import make_adam, ppo_update

# SO resets deterministically and its episodes last exactly one horizon, so a resume at an
# iteration boundary can continue exactly; one minibatch makes the union of the ranks' minibatches
# the whole concatenated batch (any order).
CFG = PPOConfig(
    env_id="DexSinGrasp-SO", actor_hidden=(32, 32), critic_hidden=(32, 32), horizon=4, num_minibatches=1,
    update_epochs=2, progress=False, eval_episodes=0, checkpoint_every=1, env_kwargs='{"max_episode_steps": 4}',
)  # fmt: skip


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rank_main(rank: int, world: int, port: int, cfg: PPOConfig, out: str) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE=str(world),
                      LOCAL_RANK=str(rank))  # fmt: skip

    def hook(phase, iteration, model, batch):
        rec = dict(params={k: v.detach().clone() for k, v in model.state_dict().items()})
        if phase == "before":
            rec["batch"] = {k: v.detach().clone() for k, v in batch.items()}
        torch.save(rec, os.path.join(out, f"r{rank}_it{iteration}_{phase}.pt"))

    train(cfg, update_hook=hook)


def _launch(cfg: PPOConfig, out, world: int = 2) -> None:
    out.mkdir(parents=True, exist_ok=True)
    torch.multiprocessing.start_processes(
        _rank_main, args=(world, _free_port(), cfg, str(out)), nprocs=world, start_method="spawn"
    )


def _rec(out, rank, it, phase):
    return torch.load(out / f"r{rank}_it{it}_{phase}.pt", weights_only=True)


def _assert_same(a: dict, b: dict, atol: float = 0.0):
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=atol, msg=k)


def test_two_ranks_stay_identical_equal_one_process_on_the_concatenated_batch_and_resume_exactly(tmp_path):
    straight, hooks = tmp_path / "straight", tmp_path / "hooks"
    _launch(replace(CFG, iterations=3, run_dir=str(straight)), hooks)

    # after every update the two ranks hold bitwise the same weights (and normaliser)
    for it in (1, 2, 3):
        _assert_same(_rec(hooks, 0, it, "after")["params"], _rec(hooks, 1, it, "after")["params"])
    b0, b1 = _rec(hooks, 0, 1, "before"), _rec(hooks, 1, 1, "before")
    _assert_same(b0["params"], b1["params"])  # the same start
    assert not torch.equal(b0["batch"]["actions"], b1["batch"]["actions"])  # each rank its own samples

    # the first update equals one process's update on the concatenated batch, from the same start
    model = ActorCritic(168, 22, CFG.actor_hidden, CFG.critic_hidden, CFG.init_std)
    model.load_state_dict(b0["params"])
    batch = {k: torch.cat([b0["batch"][k], b1["batch"][k]]) for k in b0["batch"]}
    ppo_update(model, make_adam(model.parameters(), CFG.learning_rate), batch, CFG, CFG.learning_rate, SINGLE)
    _assert_same(model.state_dict(), _rec(hooks, 0, 1, "after")["params"], atol=1e-6)

    # rank 0 alone wrote the checkpoints; they hold every rank's RNG and count every rank's steps
    ckpt = load_checkpoint(straight / "checkpoints" / "latest.pt")
    assert ckpt["iteration"] == 3 and ckpt["global_step"] == 3 * 4 * 2
    assert ckpt["world_size"] == 2 and len(ckpt["rank_rngs"]) == 2
    assert not torch.equal(ckpt["rank_rngs"][0]["torch"], ckpt["rank_rngs"][1]["torch"])

    # 2 iterations + resume to 3 equal 3 uninterrupted iterations (each rank's RNG restored)
    split = tmp_path / "split"
    _launch(replace(CFG, iterations=2, run_dir=str(split)), tmp_path / "hooks_b")
    _launch(replace(CFG, iterations=3, run_dir=str(split), resume=True), tmp_path / "hooks_c")
    resumed = load_checkpoint(split / "checkpoints" / "latest.pt")
    assert resumed["iteration"] == 3 and resumed["global_step"] == ckpt["global_step"]
    _assert_same(ckpt["model"], resumed["model"], atol=1e-6)


def test_one_process_dist_is_the_identity():
    x = torch.tensor([1.0, 2.0, 4.0])
    assert not SINGLE.enabled and SINGLE.is_main and SINGLE.mean(0.5) == 0.5
    torch.testing.assert_close(SINGLE.normalize(x), (x - x.mean()) / (x.std() + 1e-8))
    assert SINGLE.gather_cat(x) is x and SINGLE.gather_objects("a") == ["a"]
    assert Dist(rank=1, world_size=2).enabled and not Dist(rank=1, world_size=2).is_main
