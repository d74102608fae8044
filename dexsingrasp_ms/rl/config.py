"""Configuration of a PPO run: the reference hyperparameters are the defaults.

Every field is a command-line flag of ``scripts/train_ppo.py`` (tyro), e.g. ``--num-envs 4096``,
``--actor-hidden 256 256``, ``--env-kwargs '{"reward_config": {"singulation": false}}'``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch

from dexsingrasp_ms import seeds
from dexsingrasp_ms.hand_options import parse_env_kwargs


@dataclass
class PPOConfig:
    """PPO on a DexSinGrasp task. Defaults: the reference (original code's) hyperparameters."""

    # ------------------------------------------------------------------ environment
    env_id: str = "DexSinGrasp-SO"
    """task id (``dexsingrasp_ms:`` prefix optional)"""
    env_kwargs: str = "{}"
    """JSON dict of extra ``gym.make`` kwargs, e.g. '{"reward_config": {"singulation": false}}'"""
    num_envs: int = 1
    """parallel envs (one ManiSkill env on physx_cuda; >1 on physx_cpu uses gymnasium's AsyncVectorEnv)"""
    sim_backend: str = "physx_cpu"
    """"physx_cpu" or "physx_cuda" """
    ignore_terminations: bool = True
    """reset on time-out only (the reference); False ends an episode at its first success"""
    device: str = "auto"
    """torch device of the networks: "auto" = cuda with physx_cuda, else cpu"""
    seed: int = 0
    dist_backend: str = "auto"
    """under torchrun: the torch.distributed backend ("auto": nccl on CUDA, else gloo)"""

    # ------------------------------------------------------------------ run
    iterations: int = 10_000
    """total PPO iterations (one iteration = horizon x num_envs env steps + the update)"""
    run_dir: str = "runs/ppo"
    """TensorBoard logs (tb/), checkpoints (checkpoints/latest.pt, best.pt) and config.json go here"""
    resume: bool = False
    """continue the run in run_dir from checkpoints/latest.pt (iteration, optimizer, lr, RNG, normaliser)"""
    init_from: str | None = None
    """warm start: load network weights and normaliser from this checkpoint (fresh optimizer, iteration 0)"""
    checkpoint_every: int = 100
    """write checkpoints/latest.pt (and a numbered copy) every N iterations, and at the end"""
    keep_checkpoints: int = 3
    """numbered checkpoints kept (0 keeps only latest.pt and best.pt)"""
    eval_every: int = 100
    """evaluate the deterministic policy every N iterations (and at the end); the best is kept as best.pt"""
    eval_episodes: int = 20
    """episodes per evaluation (0: no evaluation; best.pt is then the final checkpoint)"""
    eval_num_envs: int = 0
    """parallel eval envs (0: 1 on physx_cpu, min(eval_episodes, 256) on physx_cuda)"""
    eval_seed: int = seeds.PPO_EVAL
    """seed of the first evaluation episode (fixed seeds, so evaluations are comparable)"""
    eval_env_id: str | None = None
    """task to evaluate on (default: env_id)"""
    eval_success_key: str = "success"
    """info key whose first True marks an evaluation success ("singulation_success" for a singulation policy)"""
    progress: bool = True
    """show a tqdm progress bar"""
    torch_threads: int = 0
    """torch CPU threads (0: auto = 1 with physx_cpu, where more threads only contend with the simulator
    (10x slower iterations measured on a busy 2-core machine), torch's default with physx_cuda)"""

    # ------------------------------------------------------------------ PPO
    horizon: int = 16
    """env steps per env per iteration"""
    num_minibatches: int = 4
    update_epochs: int = 5
    gamma: float = 0.96
    gae_lambda: float = 0.95
    clip_coef: float = 0.2
    value_coef: float = 2.0
    entropy_coef: float = 0.0
    max_grad_norm: float = 1.0
    """global gradient-norm clip over actor, critic and log-std together"""
    value_clip: bool = False
    """PPO-style clipped value loss (clip range clip_coef)"""
    learning_rate: float = 3e-4
    lr_schedule: str = "adaptive"
    """"adaptive" (KL-driven) or "fixed" """
    target_kl: float = 0.016
    """adaptive schedule: lr / lr_factor when KL > 2 target_kl, lr * lr_factor when KL < target_kl / 2"""
    lr_factor: float = 1.5
    lr_min: float = 1e-5
    lr_max: float = 1e-2
    normalize_advantages: bool = True
    normalize_obs: bool = True
    """running mean/std observation normaliser (updated once per iteration after the update)"""
    obs_norm_clip: float = 5.0
    bootstrap_timeouts: bool = True
    """add gamma * V(final obs) to the reward of truncated (time-out) steps"""

    # ------------------------------------------------------------------ networks
    actor_hidden: tuple[int, ...] = (1024, 1024, 512, 512)
    critic_hidden: tuple[int, ...] = (1024, 1024, 512, 512)
    init_std: float = 0.8
    """initial action std of the state-independent learned log-std"""

    def env_kwargs_dict(self) -> dict:
        return parse_env_kwargs(self.env_kwargs)

    def _gpu_sim(self) -> bool:
        return self.sim_backend.split(":")[0] in ("physx_cuda", "gpu", "cuda")

    def torch_device(self, local_rank: int | None = None) -> torch.device:
        """The networks' device; under torchrun (``local_rank``) a CUDA device is the rank's own GPU."""
        if self.device == "auto":
            use_cuda = self._gpu_sim() and torch.cuda.is_available()
            dev = torch.device("cuda" if use_cuda else "cpu")
        else:
            dev = torch.device(self.device)
        if dev.type == "cuda" and local_rank is not None:
            return torch.device("cuda", local_rank)
        return dev

    def rank_sim_backend(self, local_rank: int | None = None) -> str:
        """The simulator backend of a rank: ``physx_cuda`` on the rank's own GPU (``physx_cuda:N``,
        ManiSkill's device syntax) under torchrun, else ``sim_backend`` as given."""
        if local_rank is not None and self._gpu_sim() and ":" not in self.sim_backend:
            return f"physx_cuda:{local_rank}"
        return self.sim_backend

    def to_dict(self) -> dict:
        d = asdict(self)
        d["actor_hidden"] = list(self.actor_hidden)
        d["critic_hidden"] = list(self.critic_hidden)
        return d

    def validate(self) -> None:
        if self.horizon < 1 or self.num_envs < 1 or self.iterations < 0:
            raise ValueError("horizon and num_envs must be >= 1 and iterations >= 0")
        batch = self.horizon * self.num_envs
        if not 1 <= self.num_minibatches <= batch:
            raise ValueError(
                f"num_minibatches must be in [1, horizon * num_envs = {batch}], got {self.num_minibatches}"
            )
        if self.lr_schedule not in ("adaptive", "fixed"):
            raise ValueError(f"lr_schedule must be 'adaptive' or 'fixed', got {self.lr_schedule!r}")
        self.env_kwargs_dict()
