"""Robot agents (registered with ManiSkill on import)."""

from dexsingrasp_ms.agents.leap_hand import (  # noqa: F401
    AGENT_UIDS,
    FINGERTIP_LINKS,
    HAND_JOINTS,
    HAND_LINKS,
    PALM_LINK,
    REWARD_POINT_NAMES,
    ROOT_JOINTS,
    ActionConfig,
    FloatingLeapHand,
    XArm6LeapHand,
    coupling_matrix,
)
