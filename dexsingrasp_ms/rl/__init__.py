"""Reinforcement learning for the DexSinGrasp tasks: our own PPO (:func:`train`), checkpoints,
policies behind the project's policy interface, the curriculum runner and the Multi-Stage
baseline's switching policy. Every SR / AS number (training-time selection included) comes from
the one evaluator, :mod:`dexsingrasp_ms.eval`.

``load_policy(path, device="cpu", deterministic=True)`` returns a policy with ``reset(env_idx=None)``,
``__call__(obs (B, 168)) -> action (B, 22)`` and ``obs_dim`` / ``act_dim``.
"""

from dexsingrasp_ms.rl.config import PPOConfig  # noqa: F401
from dexsingrasp_ms.rl.multi_stage import MultiStagePolicy  # noqa: F401
from dexsingrasp_ms.rl.policy import PPOPolicy, load_policy  # noqa: F401
from dexsingrasp_ms.rl.trainer import TrainResult, train  # noqa: F401
