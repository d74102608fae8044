"""The wall clock of a student DAgger round run as before (rendered clouds, one env in this process, one torch
thread), against a run's own timed round (``history.json``'s ``round_s``), on the same episodes.

The faster configuration (``--pointcloud-source mesh --ray local``, the fit on every core) is run end to end by
``scripts/train_dagger.py``; this script times the earlier configuration on the same round without running all of
it: the first ``--episodes`` attempts of the round's collection (the same seeds, learner, beta and teachers as
the run's round, rendered clouds, in this process), scaled to the round's attempts (each attempt is one seeded
episode, run one after another), then the encoding of the round's clouds and the fit at one thread on exactly
the run's data (all rounds so far), as the round's own fit saw it.

    python research/dagger_round_speed.py --run runs/dagger_speed_mesh --round 1 --episodes 12
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import time

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from dexsingrasp_ms.cloud_encoder import load_encoder  # noqa: E402
from dexsingrasp_ms.distill.collect import collect, task_progress  # noqa: E402
from dexsingrasp_ms.distill.dagger import DaggerConfig, fit_student  # noqa: E402
from dexsingrasp_ms.distill.dataset import build_student_dataset  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", required=True, help="a finished scripts/train_dagger.py run folder")
    p.add_argument("--round", type=int, default=1)
    p.add_argument("--episodes", type=int, default=12, help="attempts of the round collected with rendered clouds")
    a = p.parse_args()
    torch.set_num_threads(1)
    with open(os.path.join(a.run, "history.json")) as f:
        hist = json.load(f)
    fields = {f.name for f in dataclasses.fields(DaggerConfig)}
    cfg = DaggerConfig(**{k: v for k, v in hist["config"].items() if k in fields})
    cfg.mix = dict(cfg.mix)
    row = next(h for h in hist["rounds"] if h["round"] == a.round)
    ccfg = cfg.collect_config(a.round)
    attempts = {t: task_progress(os.path.join(ccfg.out_dir, t), t)[0] for t in ccfg.mix}
    total_attempts = sum(attempts.values())

    # the collection, rendered, in this process: the first attempts of each task in the round's proportions
    share = {t: max(1, round(a.episodes * n / total_attempts)) for t, n in attempts.items()}
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        ran = 0
        for task, n in share.items():
            sub = dataclasses.replace(ccfg, out_dir=os.path.join(tmp, task), episodes=n, mix={task: 1.0},
                                      pointcloud_source="render", progress=False)  # fmt: skip
            collect(sub, log=None)
            ran += task_progress(os.path.join(sub.out_dir, task), task)[0]
        per_attempt = (time.perf_counter() - t0) / ran
    collect_s = per_attempt * total_attempts

    # the encoding and the fit, one thread, on the run's own data
    t1 = time.perf_counter()
    encoder = load_encoder(os.path.join(a.run, "encoder.pt"))
    datasets = [build_student_dataset(cfg.round_dir(r), encoder, progress=False) for r in range(a.round + 1)]
    encode_s = time.perf_counter() - t1
    t2 = time.perf_counter()
    fit_student(datasets, encoder, os.path.join(a.run, "encoder.pt"), cfg, {})
    fit_s = time.perf_counter() - t2
    before = collect_s + encode_s + fit_s
    out = dict(
        round=a.round, attempts=total_attempts, rendered_attempts_timed=ran,
        rendered_s_per_attempt=round(per_attempt, 2),
        before=dict(collect_s=round(collect_s), encode_s=round(encode_s), fit_s=round(fit_s), round_s=round(before)),
        run=dict(collect_s=row["collect_s"], train_s=row["train_s"], round_s=row["round_s"]),
        speedup=round(before / row["round_s"], 2),
    )  # fmt: skip
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
