"""DexSinGrasp as ManiSkill3 tasks.

``import dexsingrasp_ms`` registers the LEAP hand agents (``floating_leap_hand``,
``xarm6_leap_hand`` and their ``_mid`` / ``_low`` dexterity variants) and the environments
``DexSinGrasp-SO``, ``-D4``, ``-D6``, ``-D8``, ``-R4``, ``-R6``, ``-R8`` and ``-Irregular`` with ManiSkill
and gymnasium.
``gym.make("dexsingrasp_ms:DexSinGrasp-D8")`` imports the package itself.

A policy made on another hand than the defaults (``policy.env_kwargs``) runs on the env
``make_env_for(policy, task)`` makes; ``check_env(policy, env)`` refuses any other.
"""

import os

os.environ.setdefault("MS_SKIP_ASSET_DOWNLOAD_PROMPT", "1")

from dexsingrasp_ms import (
    agents,  # noqa: E402,F401
    envs,  # noqa: E402,F401
)
from dexsingrasp_ms.envs import OBS_DIM, OBS_GROUPS, OBS_SLICES, TASKS, RewardConfig  # noqa: E402,F401
from dexsingrasp_ms.hand_options import check_env, make_env_for  # noqa: E402,F401
from dexsingrasp_ms.tasks import TASK_SPECS  # noqa: E402

ENV_IDS = [t.env_id for t in TASK_SPECS.values()]
__version__ = "0.1.0"
