#!/usr/bin/env bash
# Set up ocmg_o3d on a fresh Debian/Ubuntu machine: system libraries Open3D
# needs, the CPU build of torch (pinned), then the package with its test, las, dask and e57 extras,
# into the active interpreter (an activated venv, or the system's python3; PYTHON=... overrides).
# Idempotent: installs only what is missing.
set -euo pipefail
cd "$(dirname "$0")"

PY="${PYTHON:-python3}"
# PEP 668: a distribution's own python3 (Debian 12+, Ubuntu 23.04+) refuses pip outside a venv
if "$PY" -c "import sys, sysconfig, os; sys.exit(0 if sys.prefix == sys.base_prefix and os.path.isfile(os.path.join(sysconfig.get_path('stdlib'), 'EXTERNALLY-MANAGED')) else 1)"; then
  echo "setup: $("$PY" -c 'import sys; print(sys.executable)') is managed by the system (PEP 668) and refuses pip;" >&2
  echo "setup: create and activate a venv first:  python3 -m venv .venv && . .venv/bin/activate" >&2
  exit 2
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi

# libusb: needed to import open3d; vulkan + mesa: headless OffscreenRenderer (llvmpipe)
missing=()
for pkg in libusb-1.0-0 libgomp1 libgl1 libvulkan1 mesa-vulkan-drivers; do
  dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
done
if [ "${#missing[@]}" -gt 0 ] && command -v apt-get >/dev/null 2>&1; then
  echo "setup: installing system packages: ${missing[*]}"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >/dev/null
fi

# torch: pin the CPU build. A bare 'torch' requirement pulls a multi-GB CUDA build.
# Elsewhere, set OCMG_TORCH_INDEX=https://download.pytorch.org/whl/cpu to get the CPU wheel.
if ! "$PY" -c "import torch, sys; sys.exit(0 if torch.__version__.startswith('2.13.0') else 1)" 2>/dev/null; then
  echo "setup: installing torch==2.13.0 (CPU)"
  if [ -n "${OCMG_TORCH_INDEX:-}" ]; then
    "$PY" -m pip install -q --root-user-action=ignore "torch==2.13.0" --index-url "$OCMG_TORCH_INDEX"
  else
    "$PY" -m pip install -q --root-user-action=ignore "torch==2.13.0"
  fi
fi

"$PY" -m pip install -q --disable-pip-version-check --root-user-action=ignore -e ".[test,las,dask,e57]"
"$PY" -c "import ocmg_o3d, open3d, torch; print('setup: ok, open3d', open3d.__version__, 'torch', torch.__version__)"
