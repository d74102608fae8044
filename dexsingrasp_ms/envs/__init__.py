"""DexSinGrasp task environments (registered with ManiSkill and gymnasium on import)."""

from dexsingrasp_ms.envs.dexsingrasp_env import TASKS, DexSinGraspEnv  # noqa: F401
from dexsingrasp_ms.envs.irregular_env import DexSinGraspIrregularEnv  # noqa: F401
from dexsingrasp_ms.envs.observation import OBS_DIM, OBS_GROUPS, OBS_PIECES, OBS_SLICES  # noqa: F401
from dexsingrasp_ms.envs.reward import RewardConfig  # noqa: F401
