#!/usr/bin/env bash
# The main job: SOIL on door from the 25 human demonstrations used as state-only demos
# (hand_dapg's door-v0_demos.pickle, read from ../shared/data/dapg or $SOIL_DATA).
# Re-running continues the same run from its last checkpoint. Extra arguments go to
# `soil train`, e.g. ./deploy/run.sh --iterations 20 --trajectories 50
set -euo pipefail
cd "$(dirname "$0")/.."
bash deploy/setup.sh
cargo build --release --quiet --bin soil
demos=runs/door-human.demos
[ -f "$demos" ] || target/release/soil demos import --task door --out "$demos"
exec target/release/soil train --serial --task door --method soil --demos "$demos" --seed 123 --resume "$@"
