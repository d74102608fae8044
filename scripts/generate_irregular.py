"""Pre-generate the irregular clutter instances of a split into the cache (with a progress bar).

Usage: python scripts/generate_irregular.py [--split train|test|all] [--count N] [--start I]
       [--cache-dir DIR] [--params JSON] [--kerf M] [--coacd-threshold T] [--coacd-max-hulls K]

Instances already in the cache are read, not generated again. The cache folder is ``--cache-dir``,
else ``$DEXSINGRASP_CACHE/irregular``, else ``~/.cache/dexsingrasp_ms/irregular``. Generator
options other than the defaults give other instances (other cache entries): pass the env the same
``generator_params`` to use them.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
import time
import types

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _load_irregular():
    """Import dexsingrasp_ms.clutter.irregular without importing the simulator parts of the package
    (``dexsingrasp_ms/__init__.py`` registers the envs): the module and the sibling it imports
    (``clutter/geometry.py``, numpy only) load under a bare parent package of their own."""
    name = "dexsingrasp_ms.clutter.irregular"
    if name in sys.modules:
        return sys.modules[name]
    package = "_dexsingrasp_clutter"
    if package not in sys.modules:
        parent = types.ModuleType(package)
        parent.__path__ = [os.path.join(REPO_ROOT, "dexsingrasp_ms", "clutter")]
        sys.modules[package] = parent
    path = os.path.join(REPO_ROOT, "dexsingrasp_ms", "clutter", "irregular.py")
    spec = importlib.util.spec_from_file_location(f"{package}.irregular", path)
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def main(argv: list[str] | None = None) -> int:
    ir = _load_irregular()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--split", choices=["train", "test", "all"], default="all")
    parser.add_argument("--count", type=int, default=None, help="instances per split (default: 200 train, 50 test)")
    parser.add_argument("--start", type=int, default=0, help="first instance index")
    parser.add_argument("--cache-dir", default=None, help=f"cache folder (default: {ir.default_cache_dir()})")
    parser.add_argument(
        "--params", default=None, help="generator parameters (IrregularParams fields) as JSON text or a JSON file"
    )
    parser.add_argument("--kerf", type=float, default=None, help="gap between neighbouring pieces (m)")
    parser.add_argument("--coacd-threshold", type=float, default=None, help="CoACD concavity threshold")
    parser.add_argument("--coacd-max-hulls", type=int, default=None, help="CoACD max_convex_hull")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)

    params: dict = {}
    if args.params:
        text = args.params
        if os.path.isfile(text):
            with open(text) as fh:
                text = fh.read()
        params = json.loads(text)
    if args.kerf is not None:
        params["kerf"] = args.kerf
    coacd = dict(params.get("coacd") or {})
    if args.coacd_threshold is not None:
        coacd["threshold"] = args.coacd_threshold
    if args.coacd_max_hulls is not None:
        coacd["max_convex_hull"] = args.coacd_max_hulls
    if coacd:
        params["coacd"] = coacd
    p = ir.IrregularParams.from_dict(params)
    splits = ["train", "test"] if args.split == "all" else [args.split]
    cache = args.cache_dir or ir.default_cache_dir()
    for split in splits:
        t0 = time.perf_counter()
        dirs = ir.generate_split(split, args.count, p, cache, progress=not args.quiet, start=args.start)
        dt = time.perf_counter() - t0
        hulls = []
        for d in dirs:
            with open(os.path.join(d, "meta.json")) as fh:
                hulls.append([m["num_hulls"] for m in json.load(fh)["pieces"]])
        total = [sum(h) for h in hulls]
        summary = f"{split}: {len(dirs)} instances in {cache} ({dt:.1f} s"
        if dirs:
            summary += f", {dt / len(dirs):.2f} s each incl. cache hits; hulls per instance {min(total)}-{max(total)}"
        print(summary + ")")
    return 0


if __name__ == "__main__":
    sys.exit(main())
