"""Hand-written policies that act on the 168-D state observation (no access to task internals)."""

from dexsingrasp_ms.policies.scripted import TopDownGraspPolicy  # noqa: F401
from dexsingrasp_ms.policies.singulate import SingulateGraspParams, SingulateGraspPolicy  # noqa: F401
