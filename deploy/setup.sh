#!/usr/bin/env bash
# Installs what soil needs on Debian 12 and fetches the ADROIT assets. Idempotent and quiet
# when everything is already there.
set -euo pipefail
cd "$(dirname "$0")/.."

need=()
dpkg -s libmujoco-dev >/dev/null 2>&1 || need+=(libmujoco-dev)
# iceoryx2's POSIX layer runs bindgen at build time, which needs libclang.
dpkg -s libclang-dev >/dev/null 2>&1 || need+=(libclang-dev)
# `soil plot` renders text with this font file (read at run time; see deploy/src/plot.rs).
dpkg -s fonts-dejavu-core >/dev/null 2>&1 || need+=(fonts-dejavu-core)
# `soil render`: MuJoCo's renderer in an offscreen OSMesa context (loaded at run time).
dpkg -s libosmesa6-dev >/dev/null 2>&1 || need+=(libosmesa6-dev)
python3 -m pip --version >/dev/null 2>&1 || need+=(python3-pip)
if [ ${#need[@]} -gt 0 ]; then
  echo "setup: installing ${need[*]}"
  sudo_=""; [ "$(id -u)" -eq 0 ] || sudo_="sudo"
  $sudo_ apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo_ apt-get install -y -qq "${need[@]}" >/dev/null
fi
command -v cargo >/dev/null 2>&1 || {
  echo "setup: error: cargo not found; install Rust from your distribution or rustup" >&2
  exit 1
}
bash assets/fetch.sh
# Optional: iceoryx2's own CLI (`iox2 service list`, `iox2 node list`, ...), see the README.
if [ "${1:-}" = "--with-iox2" ] && ! command -v iox2 >/dev/null 2>&1; then
  echo "setup: installing iceoryx2-cli 0.10.0 (cargo install, ~1.5 min)"
  cargo install iceoryx2-cli --version 0.10.0 --locked
fi
