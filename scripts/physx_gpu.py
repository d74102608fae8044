"""Put SAPIEN's PhysX GPU library where SAPIEN looks for it, for GPU nodes without internet.

SAPIEN loads ``~/.sapien/physx/<version>/libPhysXGpu_64.so`` the first time ``physx_cuda`` is used
and, when the file is missing, downloads it from GitHub (``linux-so.zip`` of the
sapien-sim/physx-precompiled release named by ``sapien.physx.version()``). A node that reaches only
package registries (or nothing) fails there. This script:

    python scripts/physx_gpu.py --where                  # the version, the URL and the target folder
    python scripts/physx_gpu.py --zip linux-so.zip       # install a copy fetched elsewhere (offline)
    python scripts/physx_gpu.py --fetch                  # download it now (needs github.com)

Copy ``linux-so.zip`` once from a machine with internet (the URL from ``--where``), then run
``--zip`` on each node (or once in a shared home). ``scripts/setup.sh`` does the same with
``PHYSX_GPU=fetch`` or ``PHYSX_GPU=/path/to/linux-so.zip``.
"""

from __future__ import annotations

import argparse
import io
import os
import platform
import sys
import zipfile
from pathlib import Path

LIBRARY = "libPhysXGpu_64.so"
RELEASES = "https://github.com/sapien-sim/physx-precompiled/releases/download"


def physx_version() -> str:
    import sapien.physx

    return sapien.physx.version()


def target_dir(version: str | None = None, home: str | None = None) -> Path:
    return Path(home or Path.home()) / ".sapien" / "physx" / (version or physx_version())


def release_url(version: str | None = None) -> str:
    arch = "linux-aarch64-so.zip" if platform.machine() in ("aarch64", "arm64") else "linux-so.zip"
    return f"{RELEASES}/{version or physx_version()}/{arch}"


def install_zip(data: bytes, dest: Path, source: str) -> Path:
    """Extract the release zip into ``dest``; a zip without the library: ValueError naming ``source``."""
    try:
        z = zipfile.ZipFile(io.BytesIO(data))
    except zipfile.BadZipFile as e:
        raise ValueError(f"{source} is not a zip file: {e}") from e
    names = [n for n in z.namelist() if os.path.basename(n) == LIBRARY]
    if not names:
        raise ValueError(f"{source} holds no {LIBRARY} (it has {z.namelist()[:5]})")
    dest.mkdir(parents=True, exist_ok=True)
    out = dest / LIBRARY
    tmp = dest / f".{LIBRARY}.tmp{os.getpid()}"
    tmp.write_bytes(z.read(names[0]))
    os.replace(tmp, out)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--where", action="store_true", help="print the version, URL and target folder")
    g.add_argument("--zip", metavar="PATH", help="install from a downloaded linux-so.zip")
    g.add_argument("--fetch", action="store_true", help="download from GitHub and install")
    p.add_argument("--home", default=None, help="home folder to install under (default: ~)")
    p.add_argument("--force", action="store_true", help="reinstall even when the library is present")
    a = p.parse_args(argv)
    version = physx_version()
    dest = target_dir(version, a.home)
    if a.where:
        state = "present" if (dest / LIBRARY).is_file() else "missing"
        print(f"PhysX {version}\nurl    {release_url(version)}\ntarget {dest / LIBRARY} ({state})")
        return 0
    if (dest / LIBRARY).is_file() and not a.force:
        print(f"already present: {dest / LIBRARY}")
        return 0
    try:
        if a.zip:
            if not os.path.isfile(a.zip):
                raise ValueError(f"--zip {a.zip}: no such file")
            out = install_zip(Path(a.zip).read_bytes(), dest, a.zip)
        else:
            import urllib.request

            url = release_url(version)
            print(f"downloading {url} ...", file=sys.stderr)
            with urllib.request.urlopen(url, timeout=300) as r:
                out = install_zip(r.read(), dest, url)
    except (ValueError, OSError) as e:
        print(f"physx_gpu.py: {e}", file=sys.stderr)
        return 2
    print(f"installed {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
