#!/usr/bin/env bash
# Issue 18's measurements in one sitting (stop other runs first): `soil bench cluster` on door
# with 2 actors for NPG and for SOIL at the spec's 256 x 256 ReLU and the fidelity setting's
# 64 x 64 tanh hand-joint model, each in f64 and with the fast settings
# (inverse.precision = f32, learner.npg.fvp_shards = 2), and those with the streamed schedule
# (inverse.schedule = streaming), and with the NPG step's Fisher products in f32; then the
# single-thread kernel benches.
#   ONLY="npg soil-64-f32" deploy/bench-inverse-share.sh   runs some of the settings
#   deploy/bench-inverse-share.sh [OUT]        (default runs/bench/inverse-share-<time>)
#   SOIL_BIN=/path/to/other/soil ONLY=npg ...   measures another build in the same sitting
set -euo pipefail
cd "$(dirname "$0")/.."
B=${SOIL_BIN:-target/release/soil}   # SOIL_BIN: another build, e.g. a before/after pair
OUT=${1:-runs/bench/inverse-share-$(date +%s)}
ITER=${ITER:-4}
mkdir -p "$OUT"
fast=(--set inverse.precision=f32 --set learner.npg.fvp_shards=2)
small=(--set 'inverse.hidden_sizes=[64, 64]' --set inverse.activation=tanh
       --set inverse.state_dims=hand --set inverse.input=history_delta)
run() { # name method args...
  local name=$1 method=$2; shift 2
  if [ -n "${ONLY:-}" ] && [[ " $ONLY " != *" $name "* ]]; then return; fi
  echo "== $name"
  $B bench cluster --task door --method "$method" --actors 2 --iterations "$ITER" \
     --demos runs/door-human.demos --out "$OUT/$name" "$@" > "$OUT/$name.md"
}
run npg npg
run npg-fvp2 npg --set learner.npg.fvp_shards=2
# The NPG step's Fisher products in f32 (learner.npg.fisher_precision), on two shards.
f32fisher=(--set learner.npg.fvp_shards=2 --set learner.npg.fisher_precision=f32)
run npg-fisher32 npg "${f32fisher[@]}"
run soil-256-f64 soil
run soil-256-f32 soil "${fast[@]}"
run soil-64-f64 soil "${small[@]}"
run soil-64-f32 soil "${small[@]}" "${fast[@]}"
run soil-64-f32-fisher32 soil "${small[@]}" "${fast[@]}" "${f32fisher[@]}"
stream=(--set inverse.schedule=streaming)
run soil-256-f32-stream soil "${fast[@]}" "${stream[@]}"
run soil-64-f32-stream soil "${small[@]}" "${fast[@]}" "${stream[@]}"
# Everything at once: f32 inverse model, streamed, f32 Fisher products on two shards.
run soil-256-all soil "${fast[@]}" "${stream[@]}" "${f32fisher[@]}"
run soil-64-all soil "${small[@]}" "${fast[@]}" "${stream[@]}" "${f32fisher[@]}"
[ -n "${ONLY:-}" ] && { echo "reports in $OUT"; exit 0; }
cargo run --release -q -p soil-inverse --example bench_inverse -- --no-1m --iters 2 > "$OUT/bench_inverse.txt"
cargo run --release -q -p soil-learner --example bench_update -- 3 --fvp-shards --fisher-f32 > "$OUT/bench_update.txt"
cargo run --release -q -p soil-nn --example bench_mse32 > "$OUT/bench_mse32.txt"
echo "reports in $OUT"
