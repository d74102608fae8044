#!/usr/bin/env bash
# Set up dexsingrasp_ms on Debian 12 (bookworm) or 13+ (trixie, ...), run as root.
#
# Safe to run again: a step whose result is already in place is skipped, so a
# second run changes nothing, needs no network and takes a few seconds.
#
#   1. Vulkan driver: without an NVIDIA GPU, SAPIEN renders on the CPU with Mesa
#      lavapipe, which must be Mesa >= 24.3 (Debian 12: from bookworm-backports).
#   2. Virtual environment ($VENV, default .venv) made with $PYTHON (default python3).
#   3. torch: the CPU wheel torch==2.13.0 without an NVIDIA GPU (installed before
#      the package so pip never pulls the multi-GB CUDA build), else the default torch.
#   4. pip install -e '.[test]', redone only when pyproject.toml changes.
#   5. Check that SAPIEN finds a render device and can render a small frame.
#
# Environment knobs:
#   SKIP_APT=1           do not check or install system (apt) packages
#   VENV=path            virtual environment (default: .venv in the repository root)
#   PYTHON=python3       interpreter that creates the virtual environment
#   RENDER_CHECK=frame   frame (render a 32x32 picture) | device (only open a render
#                        device) | 0 (skip the check)
#   TORCH_CPU_INDEX=url  extra pip index holding the CPU torch wheel; by default pip's
#                        own indexes are used when they hold it, else the PyTorch CPU index
#   APT_DRY_RUN=1        print what apt would do (apt-get -s), change nothing
#   MESA_MIN_VERSION     lowest acceptable mesa-vulkan-drivers version (default 24.3)
#   VERBOSE=1            show pip's full output
#   PHYSX_GPU=fetch|ZIP  also install SAPIEN's PhysX GPU library (physx_cuda): download it now, or
#                        from a linux-so.zip copied from a machine with internet (offline GPU nodes);
#                        see scripts/physx_gpu.py --where
set -euo pipefail

REPO_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$REPO_ROOT"

PYTHON="${PYTHON:-python3}"
VENV="${VENV:-.venv}"
case "$VENV" in /*) ;; *) VENV="$REPO_ROOT/$VENV" ;; esac
SKIP_APT="${SKIP_APT:-0}"
APT_DRY_RUN="${APT_DRY_RUN:-0}"
APT_ETC="${APT_ETC:-/etc/apt}"
RENDER_CHECK="${RENDER_CHECK:-frame}"
MESA_MIN_VERSION="${MESA_MIN_VERSION:-24.3}"
TORCH_CPU_VERSION="2.13.0"
TORCH_RANGE="torch>=2.1,<2.15" # the range pyproject.toml declares
PYTORCH_CPU_INDEX="https://download.pytorch.org/whl/cpu"
TORCH_CPU_INDEX="${TORCH_CPU_INDEX:-}"
STAMP="$VENV/.dexsingrasp_stamp"
case "$RENDER_CHECK" in frame | device | 0) ;; *)
    echo "setup: ERROR: RENDER_CHECK must be frame, device or 0 (got '$RENDER_CHECK')" >&2
    exit 1
    ;;
esac
VPY="$VENV/bin/python"

changed=0
log() { printf 'setup: %s\n' "$*"; }
die() {
    printf 'setup: ERROR: %s\n' "$*" >&2
    exit 1
}
is_root() { [[ "$(id -u)" == 0 ]]; }

pip_quiet=(-q)
[[ "${VERBOSE:-0}" == 1 ]] && pip_quiet=()
vpip() { "$VPY" -m pip "$@"; }

# --------------------------------------------------------------------------- GPU
has_gpu=0
if { command -v nvidia-smi >/dev/null 2>&1 && timeout 30 nvidia-smi -L >/dev/null 2>&1; } ||
    [[ -e /dev/nvidia0 ]]; then
    has_gpu=1
    log "NVIDIA GPU detected"
else
    log "no NVIDIA GPU: rendering on the CPU with Mesa lavapipe"
fi

# ----------------------------------------------------------------- apt helpers
# Version of an installed ("ii") Debian package, empty when not installed.
deb_version() {
    dpkg-query -W -f='${db:Status-Abbrev}|${Version}\n' "$1" 2>/dev/null |
        awk -F'|' '$1 ~ /^ii/ { print $2; exit }' || true
}

mesa_ok() { [[ -n "$1" ]] && dpkg --compare-versions "$1" ge "${MESA_MIN_VERSION}~"; }

apt_get() {
    if [[ "$APT_DRY_RUN" == 1 ]]; then
        if [[ "$1" == update ]]; then
            log "(dry run) would run: apt-get update"
        else
            log "(dry run) apt-get -s $*"
            apt-get -s "$@"
        fi
        return
    fi
    log "+ apt-get $*"
    DEBIAN_FRONTEND=noninteractive apt-get "$@"
}

apt_update() {
    # A failing third-party source should not stop us: apt-get install reports
    # the real problem if the Debian lists we need are missing.
    apt_get update || log "warning: apt-get update reported errors; continuing"
}

need_root_for() {
    is_root || [[ "$APT_DRY_RUN" == 1 ]] ||
        die "$1 needs root (apt-get). Rerun as root (e.g. sudo bash scripts/setup.sh), or install it yourself and rerun with SKIP_APT=1."
}

# shellcheck disable=SC1091
os_field() { (. /etc/os-release 2>/dev/null || true; printf '%s' "${!1:-}"); }

backports_present() {
    local f
    for f in "$APT_ETC/sources.list" "$APT_ETC"/sources.list.d/*.list "$APT_ETC"/sources.list.d/*.sources; do
        [[ -f "$f" ]] || continue
        grep -Eq '^[^#]*\bbookworm-backports\b' "$f" && return 0
    done
    return 1
}

add_backports_source() {
    if backports_present; then
        log "ok: bookworm-backports is already an apt source"
        return
    fi
    local f="$APT_ETC/sources.list.d/bookworm-backports.sources"
    local text
    text="Types: deb
URIs: http://deb.debian.org/debian
Suites: bookworm-backports
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg"
    if [[ "$APT_DRY_RUN" == 1 ]]; then
        log "(dry run) would write $f:"
        printf '%s\n' "$text" | sed 's/^/    /'
        return
    fi
    log "adding apt source $f"
    printf '%s\n' "$text" >"$f"
    chmod 0644 "$f"
}

# ------------------------------------------------------- 1. Vulkan driver (apt)
ensure_vulkan_driver() {
    if ((has_gpu)); then
        log "ok: NVIDIA GPU, Mesa lavapipe not needed (SAPIEN uses the NVIDIA Vulkan driver)"
        return
    fi
    if [[ "$SKIP_APT" == 1 ]]; then
        log "SKIP_APT=1: not checking the Vulkan driver packages"
        return
    fi
    if ! command -v dpkg-query >/dev/null 2>&1; then
        log "warning: not a Debian system (no dpkg-query); make sure Mesa >= $MESA_MIN_VERSION lavapipe is installed"
        return
    fi
    local mesa loader
    mesa="$(deb_version mesa-vulkan-drivers)"
    loader="$(deb_version libvulkan1)"
    if mesa_ok "$mesa" && [[ -n "$loader" ]]; then
        log "ok: mesa-vulkan-drivers $mesa (>= $MESA_MIN_VERSION) and libvulkan1 $loader already installed"
        return
    fi
    log "need mesa-vulkan-drivers >= $MESA_MIN_VERSION (installed: ${mesa:-none}) and libvulkan1 (installed: ${loader:-none})"
    need_root_for "installing mesa-vulkan-drivers >= $MESA_MIN_VERSION"

    local id ver codename
    id="$(os_field ID)"
    ver="$(os_field VERSION_ID)"
    codename="$(os_field VERSION_CODENAME)"
    if [[ "$id" == debian && ("$ver" == 12 || "$codename" == bookworm) ]]; then
        add_backports_source
        apt_update
        apt_get install -y -t bookworm-backports mesa-vulkan-drivers libvulkan1
    elif [[ "$id" == debian && "$ver" =~ ^[0-9]+$ ]] && ((ver < 12)); then
        die "Debian $ver is too old: Mesa >= $MESA_MIN_VERSION needs Debian 12 (bookworm-backports) or 13+"
    else
        [[ "$id" == debian ]] || log "warning: ${id:-unknown} is not Debian; trying its default mesa-vulkan-drivers"
        apt_update
        apt_get install -y mesa-vulkan-drivers libvulkan1
    fi
    [[ "$APT_DRY_RUN" == 1 ]] && return
    changed=1
    mesa="$(deb_version mesa-vulkan-drivers)"
    mesa_ok "$mesa" ||
        die "mesa-vulkan-drivers ${mesa:-none} is still older than $MESA_MIN_VERSION; SAPIEN's CPU renderer (lavapipe) needs Mesa >= 24.3 (on Debian 12 from bookworm-backports)"
    log "installed mesa-vulkan-drivers $mesa"
}

# ----------------------------------------------------------------- 2. venv
ensure_venv() {
    if [[ -e "$VPY" ]]; then
        "$VPY" -c 'import sys; sys.exit(sys.version_info < (3, 10))' 2>/dev/null ||
            die "$VPY does not run or is older than Python 3.10; remove $VENV (or set VENV=...) and rerun"
        log "ok: virtual environment $VENV already exists ($("$VPY" -V 2>&1))"
        return
    fi
    if ! command -v "$PYTHON" >/dev/null 2>&1 || ! "$PYTHON" -c 'import venv, ensurepip' 2>/dev/null; then
        # Debian's python3 ships venv/ensurepip separately (python3-venv).
        if [[ "$SKIP_APT" != 1 && "$APT_DRY_RUN" != 1 ]] && command -v apt-get >/dev/null 2>&1 &&
            [[ "$PYTHON" == python3 || "$PYTHON" == /usr/bin/python3* ]]; then
            need_root_for "installing python3 and python3-venv"
            apt_update
            apt_get install -y python3 python3-venv
        else
            die "$PYTHON cannot create a virtual environment (missing, or no venv/ensurepip module; on Debian: apt-get install python3-venv)"
        fi
    fi
    "$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 10))' ||
        die "$PYTHON is older than Python 3.10 (pyproject.toml requires >= 3.10); set PYTHON=..."
    log "creating virtual environment $VENV with $("$PYTHON" -V 2>&1)"
    "$PYTHON" -m venv "$VENV"
    changed=1
}

# ----------------------------------------------------------------- 3. torch
# Exit 0 and print "VERSION cpu|cuda" when the venv's torch is acceptable.
TORCH_CHECK_PY='
import sys
want_cuda = sys.argv[1] == "1"
try:
    import torch
except Exception as e:
    print(f"not importable ({type(e).__name__}: {e})")
    sys.exit(1)
major, minor = (int(x) for x in torch.__version__.split("+")[0].split(".")[:2])
if not (2, 1) <= (major, minor) < (2, 15):
    print(f"{torch.__version__} is outside >=2.1,<2.15")
    sys.exit(1)
if want_cuda and torch.version.cuda is None:
    print(f"{torch.__version__} is a CPU-only build but there is an NVIDIA GPU")
    sys.exit(1)
print(torch.__version__, f"(CUDA {torch.version.cuda})" if torch.version.cuda else "(CPU build)")
'

install_torch_cpu() {
    local spec="torch==$TORCH_CPU_VERSION" index="$TORCH_CPU_INDEX" resolved
    if [[ -z "$index" ]]; then
        # Which build would pip's own indexes give? (metadata only, nothing installed)
        resolved="$(vpip install --dry-run --no-deps --ignore-installed --quiet --report - "$spec" 2>/dev/null |
            "$VPY" -c 'import json, sys; print(json.load(sys.stdin)["install"][0]["metadata"]["version"])' \
                2>/dev/null || true)"
        if [[ "$resolved" != *+cpu ]]; then
            index="$PYTORCH_CPU_INDEX"
            log "pip's indexes offer no CPU build of $spec (got '${resolved:-nothing}'); using $index"
        fi
    fi
    local args=()
    [[ -n "$index" ]] && args=(--extra-index-url "$index")
    log "installing $spec (CPU build) ..."
    vpip install "${pip_quiet[@]}" "${args[@]}" "$spec"
}

ensure_torch() {
    local msg rc=0
    msg="$("$VPY" -I -c "$TORCH_CHECK_PY" "$has_gpu" 2>&1)" || rc=$?
    msg="${msg##*$'\n'}" # last line: the verdict (warnings may come first)
    if ((rc == 0)); then
        log "ok: torch $msg already installed"
        return
    fi
    log "torch: $msg"
    if ((has_gpu)); then
        log "installing $TORCH_RANGE (default build, with CUDA) ..."
        vpip install "${pip_quiet[@]}" --upgrade "$TORCH_RANGE"
    else
        install_torch_cpu
    fi
    changed=1
    msg="$("$VPY" -I -c "$TORCH_CHECK_PY" "$has_gpu" 2>&1)" || die "torch still not usable after install: ${msg##*$'\n'}"
    msg="${msg##*$'\n'}"
    log "installed torch $msg"
}

# ------------------------------------------------------ 4. the package itself
# Exit 0 when dexsingrasp_ms is installed in the venv, editable from this checkout.
# (Run with -I: otherwise the build's dexsingrasp_ms.egg-info in the cwd would be found.)
PKG_CHECK_PY='
import json, os, sys, importlib.metadata as md
from urllib.parse import unquote, urlparse
try:
    dist = md.distribution("dexsingrasp_ms")
except md.PackageNotFoundError:
    sys.exit(1)
url = json.loads(dist.read_text("direct_url.json") or "{}")
path = unquote(urlparse(url.get("url", "")).path)
editable = url.get("dir_info", {}).get("editable", False)
sys.exit(0 if editable and os.path.realpath(path) == os.path.realpath(sys.argv[1]) else 1)
'

ensure_package() {
    local hash
    hash="$(sha256sum pyproject.toml | cut -d' ' -f1)"
    if [[ -f "$STAMP" && "$(cat "$STAMP")" == "$hash" ]] && "$VPY" -I -c "$PKG_CHECK_PY" "$REPO_ROOT" 2>/dev/null; then
        log "ok: dexsingrasp_ms already installed (editable, pyproject.toml unchanged)"
        return
    fi
    log "installing dexsingrasp_ms: pip install -e '.[test]' (can take several minutes) ..."
    vpip install "${pip_quiet[@]}" -e '.[test]'
    printf '%s\n' "$hash" >"$STAMP"
    changed=1
}

# ------------------------------------------------------- 5. render-device check
RENDER_CHECK_PY='
import sys
mode = sys.argv[1]
import numpy as np
import sapien
import sapien.render as sr

try:
    summary = sr.get_device_summary()
    system = sr.RenderSystem()
except Exception as e:
    print(f"no render device: {type(e).__name__}: {e}")
    sys.exit(2)
dev = system.device
cuda = ", CUDA" if dev.is_cuda() else ""
print(f"render device: {dev.name} ({dev}{cuda})")
if mode == "frame":
    scene = sapien.Scene([sapien.physx.PhysxCpuSystem(), system])
    scene.set_ambient_light([0.6, 0.6, 0.6])
    builder = scene.create_actor_builder()
    builder.add_box_visual(half_size=[0.1, 0.1, 0.1])
    builder.build_kinematic()
    cam = scene.add_camera("check", 32, 32, 1.0, 0.01, 10.0)
    cam.set_local_pose(sapien.Pose([-1.0, 0.0, 0.0]))
    scene.update_render()
    cam.take_picture()
    rgb = np.asarray(cam.get_picture("Color"))[..., :3]
    if rgb.shape != (32, 32, 3) or not np.isfinite(rgb).all() or rgb.max() <= 0:
        print(f"rendered picture is wrong: shape {rgb.shape}, max {rgb.max()}")
        sys.exit(3)
    print("rendered a 32x32 test frame")
'

check_render() {
    if [[ "$RENDER_CHECK" == 0 ]]; then
        log "RENDER_CHECK=0: skipping the render-device check"
        return
    fi
    local out rc=0
    out="$("$VPY" -I -c "$RENDER_CHECK_PY" "$RENDER_CHECK" 2>&1)" || rc=$?
    if ((rc == 0)); then
        printf '%s\n' "$out" | grep -E '^(render device|rendered)' | sed 's/^/setup: ok: /'
        return
    fi
    printf '%s\n' "$out" | tail -n 20 | sed 's/^/    /' >&2
    local hint="Without an NVIDIA GPU SAPIEN renders with Mesa lavapipe, which must be Mesa >= 24.3: on Debian 12 install mesa-vulkan-drivers and libvulkan1 with 'apt-get install -t bookworm-backports' (this script does that unless SKIP_APT=1); Debian 13 ships it."
    ((has_gpu)) && hint="With an NVIDIA GPU SAPIEN needs the NVIDIA Vulkan driver (nvidia_icd.json; in containers NVIDIA_DRIVER_CAPABILITIES must include graphics). $hint"
    die "SAPIEN found no working render device (exit code $rc). $hint"
}

# ------------------------------------------------------ 6. PhysX GPU library
ensure_physx_gpu() {
    local want="${PHYSX_GPU:-}"
    [[ -z "$want" ]] && return
    if [[ "$want" == fetch ]]; then
        "$VPY" scripts/physx_gpu.py --fetch | sed 's/^/setup: /' || die "could not download the PhysX GPU library"
    else
        "$VPY" scripts/physx_gpu.py --zip "$want" | sed 's/^/setup: /' ||
            die "could not install the PhysX GPU library from PHYSX_GPU=$want"
    fi
}

# ------------------------------------------------------------------- main
ensure_vulkan_driver
ensure_venv
ensure_torch
ensure_package
check_render
ensure_physx_gpu

if ((changed)); then
    log "done in ${SECONDS}s"
else
    log "everything is already in place (nothing changed, ${SECONDS}s)"
fi
