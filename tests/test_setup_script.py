"""Checks of scripts/setup.sh and the CI entry point.

The idempotency test runs the real setup script (apt checks included), so it only
runs where the machine is already set up (Debian, root, stamp file present, as after
`make setup`); there a run must be a fast no-op.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SETUP = REPO / "scripts" / "setup.sh"
APT_SOURCE_DIRS = (Path("/etc/apt/sources.list"), Path("/etc/apt/sources.list.d"))


def _venv() -> Path:
    venv = Path(os.environ.get("VENV", ".venv"))
    return venv if venv.is_absolute() else REPO / venv


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _is_debian() -> bool:
    try:
        fields = dict(
            line.split("=", 1) for line in Path("/etc/os-release").read_text().splitlines() if "=" in line
        )
    except OSError:
        return False
    return fields.get("ID", "").strip('"') == "debian" and shutil.which("dpkg-query") is not None


def _dpkg_version(package: str) -> str:
    out = subprocess.run(
        ["dpkg-query", "-W", "-f=${db:Status-Abbrev}|${Version}\n", package],
        capture_output=True,
        text=True,
        check=False,
    )
    return out.stdout.strip()


def _state(venv: Path) -> dict:
    """What a setup run could change: the venv's packages, the stamp, apt sources and packages."""
    sources = {}
    for entry in APT_SOURCE_DIRS:
        files = sorted(entry.iterdir()) if entry.is_dir() else [entry] if entry.exists() else []
        sources.update({str(f): _sha256(f) for f in files if f.is_file()})
    freeze = subprocess.run(
        [str(venv / "bin" / "python"), "-m", "pip", "freeze", "--all"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    return {
        "stamp": _sha256(venv / ".dexsingrasp_stamp"),
        "freeze": freeze,
        "apt_sources": sources,
        "mesa-vulkan-drivers": _dpkg_version("mesa-vulkan-drivers"),
        "libvulkan1": _dpkg_version("libvulkan1"),
        "dpkg_status_mtime": Path("/var/lib/dpkg/status").stat().st_mtime_ns,
    }


def _run_setup(venv: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("SKIP_APT", "APT_DRY_RUN", "RENDER_CHECK")}
    env["VENV"] = str(venv)
    return subprocess.run(
        ["bash", str(SETUP)], cwd=REPO, env=env, capture_output=True, text=True, timeout=120, check=False
    )


def test_setup_script_syntax():
    subprocess.run(["bash", "-n", str(SETUP)], check=True)


def test_ci_run_calls_make_test():
    ci = REPO / ".ci" / "run"
    commands = [
        line.strip() for line in ci.read_text().splitlines() if line.strip() and not line.startswith("#")
    ]
    assert "make test" in commands
    assert "set -euo pipefail" in commands
    assert os.access(ci, os.X_OK), ".ci/run should be executable"


def test_setup_is_idempotent():
    if not sys.platform.startswith("linux") or not _is_debian():
        pytest.skip("setup.sh targets Debian")
    if os.geteuid() != 0:
        pytest.skip("setup.sh manages system packages and needs root")
    venv = _venv()
    if not (venv / ".dexsingrasp_stamp").is_file():
        pytest.skip(f"{venv} is not set up yet (run `make setup` first)")

    first = _run_setup(venv)
    assert first.returncode == 0, first.stdout + first.stderr
    before = _state(venv)

    second = _run_setup(venv)
    assert second.returncode == 0, second.stdout + second.stderr
    after = _state(venv)

    assert after == before
    out = second.stdout
    assert "everything is already in place" in out, out
    assert "apt-get" not in out + second.stderr, out
    assert "installing" not in out, out
    assert "render device:" in out, out
