"""Reinforcement learning and behaviour cloning of the state-based teachers: our PPO (:func:`train`),
the CPU teacher trainer (:mod:`.teacher`), the curriculum runner (:mod:`.curriculum`) and the baselines'
training (:mod:`.baselines`). Every SR / AS number (training-time selection included) comes from the
one evaluator, :mod:`dexsingrasp_ms.eval`.

The trained networks run as :class:`~dexsingrasp_ms.policies.state_policy.StatePolicy`;
``load_policy(path, device="cpu", deterministic=True, env=None)`` (re-exported here from
:mod:`dexsingrasp_ms.policies.state_policy`) returns one, with ``reset(env_idx=None)``,
``__call__(obs (B, 168)) -> action (B, 22)`` and ``obs_dim`` / ``act_dim``.
"""

from dexsingrasp_ms.policies.multi_stage import MultiStagePolicy  # noqa: F401
from dexsingrasp_ms.policies.state_policy import StatePolicy, load_policy  # noqa: F401
from dexsingrasp_ms.rl.config import PPOConfig  # noqa: F401
from dexsingrasp_ms.rl.trainer import TrainResult, train  # noqa: F401
