"""Write each checkpoint's hand into the file itself (``hand_env_kwargs``, the palm lock always stated).

A policy file that did not state its palm was, until this rewrite, read as made on the compliant palm
(the palm before the lock became the default). After it every shipped file states its hand, so a file
that says nothing means the env's defaults. The weights are untouched; ``load_policy`` / the student
loader give the same network before and after. Usage::

    python research/state_hands.py checkpoints/*.pt
"""

import sys

import torch

from dexsingrasp_ms.hand_options import with_palm_lock
from dexsingrasp_ms.policies.checkpoint import atomic_save
from dexsingrasp_ms.policies.state_policy import hand_env_kwargs

for path in sys.argv[1:]:
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    hand = dict(ckpt["hand_env_kwargs"]) if "hand_env_kwargs" in ckpt else hand_env_kwargs(ckpt)
    stated = with_palm_lock(hand, False)  # unstated: the compliant palm these files were made on
    if ckpt.get("hand_env_kwargs") == stated:
        print(f"{path}: states {stated}")
        continue
    ckpt["hand_env_kwargs"] = stated
    atomic_save(ckpt, path)
    print(f"{path}: now states {stated}")
