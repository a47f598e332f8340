#!/usr/bin/env bash
# The test suite: every crate's unit and integration tests (real MuJoCo, real files).
set -euo pipefail
cd "$(dirname "$0")/.."
bash deploy/setup.sh
cargo test --workspace --release
