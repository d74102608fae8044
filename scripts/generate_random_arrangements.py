#!/usr/bin/env python
"""Generate the shipped random arrangements R-4/6/8 (train and held-out test sets).

For every n in 4, 6, 8 candidates are drawn with ``dexsingrasp_ms.clutter.random_layout`` from two
independent seed streams (train: ``[seed, n, 0]``, test: ``[seed, n, 1]``), only those that pass the
SAPIEN settle check are kept, and candidates are drawn until each set is full. The output npz has
keys ``R{n}_train`` / ``R{n}_test`` of shape (count, 9, 4) float32 and ``meta`` (a JSON string) and
is written atomically.

    python scripts/generate_random_arrangements.py            # writes the shipped file
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from dexsingrasp_ms import scene_config  # noqa: E402
from dexsingrasp_ms.clutter.layout import to_array  # noqa: E402
from dexsingrasp_ms.clutter.random_layout import GENERATOR_VERSION, RandomLayoutParams, random_layout  # noqa: E402
from dexsingrasp_ms.clutter.settle import settle_drift  # noqa: E402
from dexsingrasp_ms.io_utils import atomic_output  # noqa: E402

NS = (4, 6, 8)
STREAMS = {"train": 0, "test": 1}


def build_set(n, count, seed_seq, params, steps, max_drift, chunk, desc):
    """Draw from the seed stream until ``count`` candidates passed the settle check."""
    rng = np.random.default_rng(seed_seq)
    stats: dict = {}
    kept, drifts = [], []
    candidates = settle_failed = 0
    t_gen = t_settle = 0.0
    with tqdm(total=count, desc=desc, unit="layout") as bar:
        while len(kept) < count:
            m = min(chunk, count - len(kept))
            t0 = time.perf_counter()
            cands = np.stack([to_array(random_layout(n, rng, params, stats)) for _ in range(m)])
            t1 = time.perf_counter()
            drift = settle_drift(cands, steps=steps)
            t_settle += time.perf_counter() - t1
            t_gen += t1 - t0
            ok = drift <= max_drift
            candidates += m
            settle_failed += int((~ok).sum())
            kept.extend(cands[ok])
            drifts.extend(drift[ok])
            bar.update(int(ok.sum()))
    info = {
        "seed": list(seed_seq),
        "candidates": candidates,
        "settle_failed": settle_failed,
        "settle_pass_rate": 1.0 - settle_failed / candidates,
        "generator_attempts": stats["attempts"],
        "generator_acceptance": stats["accepted"] / stats["attempts"],
        "generator_s_per_layout": t_gen / candidates,
        "settle_s_per_layout": t_settle / candidates,
        "max_settle_drift": float(np.max(drifts)),
    }
    return np.stack(kept[:count]).astype(np.float32), info


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--train-count", type=int, default=1000)
    ap.add_argument("--test-count", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("dexsingrasp_ms/clutter/data/random_arrangements.npz"))
    ap.add_argument("--steps", type=int, default=40, help="physics steps of the settle check (1/SIM_FREQ s each)")
    ap.add_argument("--max-drift", type=float, default=0.005, help="largest allowed 3D drift of any object (m)")
    ap.add_argument("--chunk", type=int, default=100, help="candidates per settle batch")
    ap.add_argument("--ns", type=int, nargs="+", default=list(NS))
    args = ap.parse_args(argv)

    params = RandomLayoutParams()
    counts = {"train": args.train_count, "test": args.test_count}
    arrays, infos = {}, {}
    t_start = time.time()
    for n in args.ns:
        for split, stream in STREAMS.items():
            key = f"R{n}_{split}"
            arrays[key], infos[key] = build_set(
                n, counts[split], [args.seed, n, stream], params, args.steps, args.max_drift, args.chunk, key
            )
        train = {a.tobytes() for a in arrays[f"R{n}_train"]}
        shared = sum(a.tobytes() in train for a in arrays[f"R{n}_test"])
        assert shared == 0, f"R{n}: {shared} arrangements appear in both train and test"

    import sapien

    meta = {
        "generator_version": GENERATOR_VERSION,
        "params": params.to_dict(),
        "seed": args.seed,
        "seed_streams": {split: f"[seed, n, {s}]" for split, s in STREAMS.items()},
        "counts": counts,
        "settle": {
            "steps": args.steps,
            "timestep": 1.0 / scene_config.SIM_FREQ,
            "max_drift": args.max_drift,
            "friction": scene_config.FRICTION,
            "target_density": scene_config.TARGET_DENSITY,
            "obstacle_density": scene_config.OBSTACLE_DENSITY,
            "sapien": sapien.__version__,
        },
        "layout_format": "rows [x, y, yaw, type], type -1 = padding; row 0 = target; types 0=1x1 1=1x2 2=1x3",
        "sets": infos,
        "wall_time_s": time.time() - t_start,
    }
    out = args.out if args.out.is_absolute() else Path.cwd() / args.out
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(out) as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, meta=np.array(json.dumps(meta)), **arrays)
    print(f"wrote {out} ({out.stat().st_size / 1024:.1f} KiB)")
    for key, info in infos.items():
        print(
            f"  {key}: {arrays[key].shape}, generator acceptance {info['generator_acceptance']:.3f}, "
            f"settle pass {info['settle_pass_rate']:.3f}, {info['generator_s_per_layout'] * 1e3:.1f} ms gen + "
            f"{info['settle_s_per_layout'] * 1e3:.2f} ms settle per layout"
        )


if __name__ == "__main__":
    main()
