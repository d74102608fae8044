"""A bare ManiSkill scene holding only a hand agent, for the agent tests."""

import sapien
import torch
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs.types import SimConfig

import dexsingrasp_ms  # noqa: F401  (registers the agents)


@register_env("DexSinGraspTestHandOnly-v0", max_episode_steps=10_000)
class HandOnlyEnv(BaseEnv):
    SUPPORTED_REWARD_MODES = ["none"]

    def __init__(self, *args, robot_uids="floating_leap_hand", **kwargs):
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

    @property
    def _default_sim_config(self):
        return SimConfig(sim_freq=120, control_freq=60)

    def _load_agent(self, options: dict):
        cls = self.robot_uids if isinstance(self.robot_uids, type) else None
        if cls is None:
            from mani_skill.agents.registration import REGISTERED_AGENTS

            cls = REGISTERED_AGENTS[self.robot_uids].agent_cls
        pose = cls.keyframes["rest"].pose
        super()._load_agent(options, sapien.Pose(p=pose.p, q=pose.q))

    def _load_scene(self, options: dict):
        pass

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        kf = self.agent.keyframes["rest"]
        self.agent.robot.set_pose(kf.pose)
        self.agent.reset(torch.as_tensor(kf.qpos, dtype=torch.float32))

    def evaluate(self):
        return {}

    def _get_obs_extra(self, info):
        return {}
