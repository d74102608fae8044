"""How far a 10 N fingertip load tilts the floating palm (the largest |roll|, |pitch|, |yaw| in 1.5 s,
8 loads: +-z, +-x on the index tip and the thumb tip), for the palm options the one-palm choice compared:
the lock (the default), the rotation drives alone, and the drives with the original's hand-body damping.
Usage::

    python research/palm_hold.py
"""

import os
import sys

import gymnasium as gym

import dexsingrasp_ms  # noqa: F401

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
from test_agents import _max_palm_rotation  # noqa: E402  (the load the palm test applies)

FORCES = ([0, 0, 10], [0, 0, -10], [10, 0, 0], [-10, 0, 0])
OPTIONS = {
    "locked (default)": {},
    "drives only": {"lock_rotation": False},
    "drives + body damping 100": {"lock_rotation": False, "body_damping": 100.0},
}
for name, cfg in OPTIONS.items():
    env = gym.make("DexSinGrasp-SO", obs_mode="state", render_backend="none", action_config=cfg)
    tilts = [_max_palm_rotation(env, tip, f) for tip in ("fingertip", "thumb_fingertip") for f in FORCES]
    env.close()
    print(f"{name:<28} largest tilt {max(tilts):.3f} rad; per load {[round(t, 3) for t in tilts]}")
