#!/usr/bin/env python
"""Generate the shipped random arrangements R-4/6/8 (train and held-out test sets).

``--variant loose`` (the tasks' default): R-4 and R-6 from ``dexsingrasp_ms.clutter.loose_layout``
(neighbours at random around the target, gaps 1-5 cm), R-8 from the tight generator
``dexsingrasp_ms.clutter.random_layout`` (certified singulation-necessary). ``--variant tight``: every
n from the tight generator. For every n, candidates are drawn from two independent seed streams
(train: ``[seed, n, 0]``, test: ``[seed, n, 1]``; ``[seed, n, 2]`` is left to generator-tuning
probes), only those that pass the SAPIEN settle check are kept, and candidates are drawn until each
set is full. The output npz has keys ``R{n}_train`` / ``R{n}_test`` of shape (count, 9, 4) float32
and ``meta`` (a JSON string: each n's generator, version and parameters) and is written atomically.

    python scripts/generate_random_arrangements.py                  # the shipped loose file
    python scripts/generate_random_arrangements.py --variant tight  # the shipped tight file
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from dexsingrasp_ms import scene_config, tasks  # noqa: E402
from dexsingrasp_ms.clutter.layout import to_array  # noqa: E402
from dexsingrasp_ms.clutter.settle import settle_drift  # noqa: E402
from dexsingrasp_ms.io_utils import atomic_output  # noqa: E402

# the modules themselves (the package's clutter namespace exports functions under their names)
loose = importlib.import_module("dexsingrasp_ms.clutter.loose_layout")
tight = importlib.import_module("dexsingrasp_ms.clutter.random_layout")

NS = (4, 6, 8)
STREAMS = {"train": 0, "test": 1}
#: the seed stream of generator-tuning probes, disjoint from train and test
SELECTION_STREAM = 2


def generator_for(variant: str, n: int):
    """(draw function ``f(n, rng, params, stats)``, its params, version) of R-n in ``variant``."""
    if variant == "loose" and n < tight.RandomLayoutParams().snc_from_n:
        return loose.loose_layout, loose.LooseLayoutParams(), loose.GENERATOR_VERSION
    if variant in ("loose", "tight"):
        return tight.random_layout, tight.RandomLayoutParams(), tight.GENERATOR_VERSION
    raise ValueError(f"variant must be 'loose' or 'tight', got {variant!r}")


def build_set(n, count, seed_seq, draw, params, steps, max_drift, chunk, desc):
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
            cands = np.stack([to_array(draw(n, rng, params, stats)) for _ in range(m)])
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


def recorded_generator(meta: dict, n: int) -> dict:
    """``{"generator_version", "params"}`` that made R-n of an arrangement file's ``meta`` (files that
    name one generator for every n keep it at the top level)."""
    if "generators" in meta:
        return meta["generators"][f"R{n}"]
    return {"generator_version": meta["generator_version"], "params": meta["params"]}


def reuse_set(old, key, n, count, seed_seq, draw, params, version, steps, max_drift, check):
    """The set ``key`` of the file ``old`` if the same generator, parameters, seed stream and count
    made it, its first ``check`` layouts draw again the same, and every layout passes this settle check
    (whose physics may have changed); else None. Saves redrawing a slow set (R-8: ~1 s a layout)."""
    with np.load(old) as z:
        meta = json.loads(str(z["meta"]))
        arr = np.array(z[key], dtype=np.float32)
    rec = recorded_generator(meta, n)
    same = (
        rec["generator_version"] == version and rec["params"] == params.to_dict()
        and meta["sets"][key]["seed"] == list(seed_seq) and len(arr) == count
    )
    if not same:
        return None
    rng = np.random.default_rng(seed_seq)
    redrawn = np.stack([to_array(draw(n, rng, params)) for _ in range(check)]).astype(np.float32)
    if meta["sets"][key]["settle_failed"] != 0 or not np.array_equal(redrawn, arr[:check]):
        return None
    drift = settle_drift(arr, steps=steps)
    if (drift > max_drift).any():
        return None
    info = dict(meta["sets"][key], max_settle_drift=float(drift.max()), reused_from=Path(old).name)
    return arr, info


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--train-count", type=int, default=1000)
    ap.add_argument("--test-count", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--variant", choices=("loose", "tight"), default="loose")
    ap.add_argument("--out", type=Path, default=None, help="default: the shipped file of --variant")
    ap.add_argument("--steps", type=int, default=40, help="physics steps of the settle check (1/SIM_FREQ s each)")
    ap.add_argument("--max-drift", type=float, default=0.005, help="largest allowed 3D drift of any object (m)")
    ap.add_argument("--chunk", type=int, default=100, help="candidates per settle batch")
    ap.add_argument("--ns", type=int, nargs="+", default=list(NS))
    ap.add_argument("--reuse", type=Path, nargs="*", default=[],
                    help="arrangement files whose sets of the same generator, parameters, seed and count are taken "
                         "over (checked: their first --reuse-check layouts redrawn, every layout re-settled)")
    ap.add_argument("--reuse-check", type=int, default=3)
    args = ap.parse_args(argv)

    counts = {"train": args.train_count, "test": args.test_count}
    arrays, infos, generators = {}, {}, {}
    t_start = time.time()
    for n in args.ns:
        draw, params, version = generator_for(args.variant, n)
        generators[f"R{n}"] = {"generator_version": version, "params": params.to_dict()}
        for split, stream in STREAMS.items():
            key = f"R{n}_{split}"
            seed_seq = [args.seed, n, stream]
            for old in args.reuse:
                got = reuse_set(old, key, n, counts[split], seed_seq, draw, params, version, args.steps,
                                args.max_drift, args.reuse_check)
                if got is not None:
                    arrays[key], infos[key] = got
                    print(f"{key}: taken over from {old} (same generator and seed; redrawn and re-settled)")
                    break
            else:
                arrays[key], infos[key] = build_set(
                    n, counts[split], seed_seq, draw, params, args.steps, args.max_drift, args.chunk, key
                )
        train = {a.tobytes() for a in arrays[f"R{n}_train"]}
        shared = sum(a.tobytes() in train for a in arrays[f"R{n}_test"])
        assert shared == 0, f"R{n}: {shared} arrangements appear in both train and test"

    import sapien

    meta = {
        "variant": args.variant,
        "generators": generators,
        "seed": args.seed,
        "seed_streams": {split: f"[seed, n, {s}]" for split, s in STREAMS.items()},
        "counts": counts,
        "settle": {
            "steps": args.steps,
            "timestep": 1.0 / scene_config.SIM_FREQ,
            "max_drift": args.max_drift,
            "friction": scene_config.FRICTION,
            "piece_density": list(scene_config.PIECE_DENSITY),
            "sapien": sapien.__version__,
        },
        "layout_format": "rows [x, y, yaw, type], type -1 = padding; row 0 = target; types 0=1x1 1=1x2 2=1x3",
        "sets": infos,
        "wall_time_s": time.time() - t_start,
    }
    out = args.out or tasks.ARRANGEMENT_SETS[args.variant]
    out = out if out.is_absolute() else Path.cwd() / out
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
