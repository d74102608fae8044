"""Everything that acts on a DexSinGrasp env, behind one interface (``reset(env_idx=None)``,
``__call__(obs) -> action (B, 22)``, batched torch):

* :mod:`.singulate`, :mod:`.scripted`: the hand-written controllers (singulate-and-grasp, top-down grasp, zero);
* :mod:`.dexterity`: 22-D policies on the lower-dexterity hands;
* :mod:`.state_policy`: a trained state network (a teacher) from its file, :func:`load_policy`;
  its networks (:mod:`.networks`) and file format (:mod:`.checkpoint`);
* :mod:`.student`: a distilled point-cloud student (:class:`StudentPolicy`), its networks
  (:mod:`.student_networks`) and the routed student's router (:mod:`.turn_routing`);
* :mod:`.multi_stage`: the Multi-Stage baseline's switch between two policies;
* :mod:`.specs`: the policy-spec registry (``scripted``, ``ckpt:PATH``, ``student:PATH``, ...) that the
  evaluator, the trainers and the scripts build policies from.

The trainers (:mod:`dexsingrasp_ms.rl`, :mod:`dexsingrasp_ms.distill`) sit above this package and import
from it, never the other way round.
"""

from dexsingrasp_ms.policies.scripted import TopDownGraspPolicy, ZeroPolicy  # noqa: F401
from dexsingrasp_ms.policies.singulate import SingulateGraspParams, SingulateGraspPolicy  # noqa: F401
