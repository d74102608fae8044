"""The evaluator's per-episode outcomes now against the paper-tables cache (outputs/paper_tables/cache, written by
earlier runs of scripts/paper_tables.py): a refactor that changes no behaviour reproduces them exactly.

    python research/evaluator_cache_check.py N SPEC@TASK [SPEC@TASK ...]   # the first N test episodes of each cell
    python research/evaluator_cache_check.py 100 ckpt:checkpoints/teacher_D4.pt@D4 scripted@D8
"""

import importlib.util
import json
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
os.chdir(ROOT)
import torch  # noqa: E402

torch.set_num_threads(1)
spec_ = importlib.util.spec_from_file_location("pt", "scripts/paper_tables.py")
pt = importlib.util.module_from_spec(spec_)
spec_.loader.exec_module(pt)
from dexsingrasp_ms.eval import EvalConfig, evaluate_task  # noqa: E402

cells = [tuple(c.split("@")) for c in sys.argv[2:]]
n = int(sys.argv[1])
out = {}
for spec, task in cells:
    key = pt.cell_key(spec, task, 100 if task != "Irregular" else 50)
    path = f"outputs/paper_tables/cache/{key}.json"
    if not os.path.exists(path):
        print("NO CACHE", spec, task, flush=True)
        continue
    cached = json.load(open(path))
    res = evaluate_task(task, spec, EvalConfig(episodes=n, progress=False))
    same_s = res["success"] == cached["success"][:n]
    same_f = res["first_success_step"] == cached["first_success_step"][:n]
    print(f"{spec} {task}: {n} episodes, SR now {res['sr']:.1f} (cached first {n}: "
          f"{100*sum(cached['success'][:n])/n:.1f}; cached 100: {cached['sr']}), success equal {same_s}, "
          f"first-success steps equal {same_f}", flush=True)
