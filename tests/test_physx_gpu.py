"""scripts/physx_gpu.py: the offline install of SAPIEN's PhysX GPU library lands where SAPIEN loads it."""

import io
import subprocess
import sys
import zipfile
from pathlib import Path

import sapien.physx

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = str(ROOT / "scripts" / "physx_gpu.py")


def _run(*args):
    return subprocess.run([sys.executable, SCRIPT, *args], capture_output=True, text=True, timeout=120)


def test_offline_zip_installs_into_sapiens_folder_and_bad_files_are_named(tmp_path):
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("libPhysXGpu_64.so", b"\x7fELF fake library")
    good = tmp_path / "linux-so.zip"
    good.write_bytes(buf.getvalue())
    home = tmp_path / "home"
    where = _run("--where", "--home", str(home))
    assert where.returncode == 0 and "missing" in where.stdout and sapien.physx.version() in where.stdout
    assert "physx-precompiled/releases/download/" in where.stdout
    out = _run("--zip", str(good), "--home", str(home))
    assert out.returncode == 0, out.stderr
    lib = home / ".sapien" / "physx" / sapien.physx.version() / "libPhysXGpu_64.so"
    assert lib.read_bytes() == b"\x7fELF fake library"
    again = _run("--zip", str(good), "--home", str(home))
    assert again.returncode == 0 and "already present" in again.stdout
    bad = tmp_path / "not.zip"
    bad.write_bytes(b"plain text")
    res = _run("--zip", str(bad), "--home", str(tmp_path / "h2"), "--force")
    assert res.returncode == 2 and str(bad) in res.stderr
