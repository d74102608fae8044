"""The seed protocol: which episode seeds each job uses, so that no number is chosen on the seeds that report it.

An episode's layout, noise and physics draws all flow from its reset seed (``env.reset(seed=s)``). Each job
takes its seeds from its own range, ``START + i`` for its ``i``-th episode:

==========================  ===========  ===========================================================
range                       start        used by
==========================  ===========  ===========================================================
``TEST``                    0            ``scripts/evaluate.py`` and every reported SR / AS (the R-n and
                                         irregular tasks on their ``split="test"`` arrangements)
``TUNING``                  7_000        hand-tuning the scripted controllers (train split)
``PPO_EVAL``                10_000       the PPO trainer's periodic evaluation
``STUDENT_COLLECTION``      100_000      teacher data for the students (``distill.collect``)
``DAGGER``                  200_000      the students' DAgger rounds (``ROUND_STRIDE`` apart)
``DAGGER_RANDOM``           300_000      the R-n students' DAgger rounds (``--preset random``)
``SELECTION``               900_000      best-checkpoint selection of the teacher trainer and of RL on a clone
``ROUTER_SELECTION``        950_000      choosing among student / router candidates
``VALIDATION``              960_000      validating a teacher candidate against the shipped one
``TEACHER_DEMOS``           1_000_000    the teacher trainer's demonstrations: round ``r`` from
                                         ``TEACHER_DEMOS + ROUND_STRIDE * r``
``FINETUNE``                2_000_000    the RL fine-tuning of a cloned teacher (``rl.finetune``), one
                                         seed an episode
==========================  ===========  ===========================================================

The irregular task's instances have their own generator seeds: training instance ``k`` is seed ``k``, test
instance ``k`` is ``dexsingrasp_ms.clutter.irregular.TEST_SEED_OFFSET + k`` (1_000_000 + k; it lives there
because ``scripts/generate_irregular.py`` loads that module without the package). A multi-process PPO run
offsets rank ``r``'s env seeds by ``r * RANK_STRIDE``.
"""

TEST = 0
TUNING = 7_000
PPO_EVAL = 10_000
STUDENT_COLLECTION = 100_000
DAGGER = 200_000
DAGGER_RANDOM = 300_000
SELECTION = 900_000
ROUTER_SELECTION = 950_000
VALIDATION = 960_000
TEACHER_DEMOS = 1_000_000
FINETUNE = 2_000_000

#: seeds between consecutive rounds of one job (teacher rounds, DAgger rounds): at most this many episodes a round
ROUND_STRIDE = 10_000
#: a distributed PPO run's per-rank offset of env seeds
RANK_STRIDE = 1_000_000
