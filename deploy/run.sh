#!/usr/bin/env bash
# The main job. Until the trainer lands: evaluate the door expert on our door task.
set -euo pipefail
cd "$(dirname "$0")/.."
bash deploy/setup.sh
cargo build --release --quiet --bin soil
exec target/release/soil eval --task door --episodes 100 "$@"
