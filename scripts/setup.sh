#!/usr/bin/env bash
# Create .venv at the repo root with ArtiStream and its dev tools. Idempotent: a second run only
# checks that everything is in place (a few seconds).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
VENV=.venv

# open3d imports only with the system library libusb-1.0.
if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "setup: installing libusb-1.0-0 (needed by open3d)"
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q libusb-1.0-0 >/dev/null \
      || { apt-get update -q >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -q libusb-1.0-0 >/dev/null; }
  else
    echo "setup: open3d needs the system library libusb-1.0; install it, e.g.: sudo apt-get install libusb-1.0-0" >&2
    exit 2
  fi
fi

[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
stamp="$VENV/.artistream-installed"
if [ -f "$stamp" ] && [ "$stamp" -nt pyproject.toml ]; then
  exit 0
fi
"$VENV/bin/python" -m pip install -q --upgrade pip
# The CPU build of torch first: a bare `torch` requirement may pull a CUDA build of several GB.
TORCH=${TORCH_VERSION:-2.13.0}
"$VENV/bin/python" -m pip install -q "torch==$TORCH"
# MobileSAM's torchvision pinned to torch's release (torch 2.N pairs with torchvision 0.(N+15)): unpinned,
# pip would replace torch by the CUDA build the newest torchvision asks for.
"$VENV/bin/python" -m pip install -q -e ".[dev,ray,mobilesam]" "torchvision==0.$(($(cut -d. -f2 <<< "$TORCH") + 15)).*"
"$VENV/bin/rerun" analytics disable >/dev/null 2>&1 || true
touch "$stamp"
echo "setup: .venv ready ($("$VENV/bin/python" --version))"
