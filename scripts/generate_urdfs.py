"""Generate our LEAP hand / floating LEAP hand / xArm6 + LEAP hand URDFs from the parameter table.

Usage: python scripts/generate_urdfs.py [--out assets/leap_xarm]
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _load_robot_description():
    """Import dexsingrasp_ms.robot_description without importing the rest of the package."""
    path = os.path.join(REPO_ROOT, "dexsingrasp_ms", "robot_description.py")
    spec = importlib.util.spec_from_file_location("_dexsingrasp_robot_description", path)
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(module)
    return module


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--out",
        default=os.path.join("assets", "leap_xarm"),
        help="output folder (default: assets/leap_xarm, relative to the repository root when relative)",
    )
    args = parser.parse_args(argv)
    out = args.out if os.path.isabs(args.out) else os.path.join(REPO_ROOT, args.out)
    rd = _load_robot_description()
    for path in rd.write_all(out):
        print(f"wrote {os.path.relpath(path)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
