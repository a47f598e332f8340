#!/usr/bin/env bash
# Builds the fuzz targets (libFuzzer through cargo-fuzz, on stable: no sanitizer), gathers their
# seed corpora and runs them; one summary line per target, appended as JSON to
# fuzz/stats.jsonl when --record is given.
#
#   fuzz/run.sh --smoke                 every target for 15 s (what CI runs)
#   fuzz/run.sh --runs 1000000 [T...]   each target (or the named ones) for 1 M executions
#   fuzz/run.sh --seconds 600 T         one target for 10 minutes
#
# Seeds: fuzz/examples/seeds.rs (real shared-memory samples rolled out in MuJoCo, demo files,
# policies, configs), a tiny generated soil run and chamfer run (checkpoint.bin and its parts),
# the repository's grid files, and hand_dapg's files from $SOIL_DATA or ../shared/data/dapg
# (read in place, never copied into the repository: the corpus is git-ignored). Crashes land
# in fuzz/artifacts/<target>/; the script then exits non-zero.
set -uo pipefail
cd "$(dirname "$0")"
root=$(cd .. && pwd)

mode=(-max_total_time=15) record=0 targets=()
while [ $# -gt 0 ]; do
  case "$1" in
    --smoke) mode=(-max_total_time=15); shift ;;
    --runs) mode=(-runs="$2"); shift 2 ;;
    --seconds) mode=(-max_total_time="$2"); shift 2 ;;
    --record) record=1; shift ;;
    -h|--help) sed -n 2,15p "$0"; exit 0 ;;
    *) targets+=("$1"); shift ;;
  esac
done
all=$(sed -n 's/^name = "\([a-z_]*\)"$/\1/p' Cargo.toml | grep -v '^soil-fuzz$')
[ ${#targets[@]} -eq 0 ] && read -r -a targets <<<"$(echo $all)"

if ! cargo fuzz --version >/dev/null 2>&1; then
  echo "fuzz: installing cargo-fuzz 0.13.2"
  cargo install --quiet --locked cargo-fuzz --version 0.13.2 || exit 1
fi
echo "fuzz: building the targets (cargo fuzz build -s none)"
cargo fuzz build -s none 2>&1 | grep -E '^(error|warning)' -A5
[ "${PIPESTATUS[0]}" -eq 0 ] || { echo "fuzz: build failed" >&2; exit 1; }

# --- seeds -------------------------------------------------------------------------------
if [ ! -f corpus/.seeded ]; then
  echo "fuzz: writing seeds into fuzz/corpus"
  rm -rf corpus && mkdir -p corpus
  # Shares the main build's target dir: most dependencies are already built there.
  CARGO_TARGET_DIR="$root/target" cargo run --quiet --release --example seeds -- corpus || exit 1
  (cd "$root" && cargo build --quiet --release --bin soil) || exit 1
  soil="$root/target/release/soil"
  runs=$(mktemp -d)
  trap 'rm -rf "$runs"' EXIT
  # Small networks and batches: the same code paths as a real run's checkpoint, in a few KB,
  # so that each execution is fast.
  common=(--serial --task pen --iterations 2 --trajectories 2 --eval-episodes 1 --threads 1 --quiet
          --set 'learner.policy_hidden=[8]' --set 'learner.baseline.hidden=[8, 8]' --set 'inverse.hidden_sizes=[8, 8]')
  "$soil" train "${common[@]}" --method soil --demos corpus/demo_file/pen.demos --out "$runs/soil" >/dev/null || exit 1
  "$soil" train "${common[@]}" --method chamfer --demos corpus/demo_file/pen.demos --out "$runs/chamfer" >/dev/null || exit 1
  for r in soil chamfer; do
    CARGO_TARGET_DIR="$root/target" cargo run --quiet --release --example seeds -- corpus --run "$runs/$r" || exit 1
    cp "$runs/$r/config.toml" "corpus/run_config/run-$r.toml"
    cp "$runs/$r/policy.json" "corpus/policy_json/run-$r.json"
  done
  mkdir -p corpus/grid_config
  cp "$root"/configs/experiments/*.toml corpus/grid_config/
  touch corpus/.seeded
fi
# hand_dapg's files are read where they are (-seed_inputs), never copied.
data="${SOIL_DATA:-$root/../shared/data/dapg}"
extra() {
  case "$1" in
    pickle_policy) ls "$data"/policies/*.pickle 2>/dev/null ;;
    policy_json) ls "$data"/policies/*.json 2>/dev/null ;;
    pickle_demos) ls "$data"/demonstrations/*.pickle 2>/dev/null ;;
  esac | paste -sd, -
}
[ -d "$data" ] || echo "fuzz: no hand_dapg data at $data: the pickle targets start from their structured seeds only"

# --- run ---------------------------------------------------------------------------------
status=0
for t in "${targets[@]}"; do
  mkdir -p "corpus/$t" "artifacts/$t"
  seeds=$(extra "$t")
  args=("${mode[@]}" -rss_limit_mb=2048 -timeout=10 -print_final_stats=1 -artifact_prefix="artifacts/$t/")
  # The door demos pickle (3.6 MB) enters as its first 64 KB: whole, it would slow every
  # execution 100-fold; MINI_DEMOS (pickle/tests/common/fixtures.rs) is a whole one.
  [ "$t" = pickle_demos ] && args+=(-max_len=65536)
  [ -n "$seeds" ] && args+=(-seed_inputs="$seeds")
  log="artifacts/$t/last.log"
  touch "artifacts/$t/.start"
  cargo fuzz run -s none "$t" "corpus/$t" -- "${args[@]}" >"$log" 2>&1
  rc=$?
  execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
  cov=$(grep -oE 'cov: [0-9]+ ft: [0-9]+' "$log" | tail -1)
  secs=$(sed -n 's/^Done [0-9]* runs in \([0-9]*\) second.*/\1/p' "$log" | tail -1)
  files=$(find "corpus/$t" -type f ! -name '.seeded' | wc -l)
  # Only this run's findings (earlier ones stay in artifacts/ until made regression tests).
  found=$(find "artifacts/$t" -type f -newer "artifacts/$t/.start" \( -name 'crash-*' -o -name 'timeout-*' -o -name 'oom-*' -o -name 'leak-*' \) | wc -l)
  printf 'fuzz: %-20s %10s execs in %4ss, %-18s corpus %5s, findings %s%s\n' \
    "$t" "${execs:-?}" "${secs:-?}" "${cov:-cov: ?}" "$files" "$found" "$([ $rc -ne 0 ] && echo " (exit $rc: $log)")"
  [ $rc -eq 0 ] && [ "$found" -eq 0 ] || status=1
  if [ $record -eq 1 ]; then
    c=${cov#cov: }; c=${c%% *}; f=${cov##* }
    printf '{"target":"%s","execs":%s,"seconds":%s,"cov":%s,"ft":%s,"corpus":%s,"findings":%s,"date":"%s"}\n' \
      "$t" "${execs:-0}" "${secs:-0}" "${c:-0}" "${f:-0}" "$files" "$found" "$(date -u +%F)" >>stats.jsonl
  fi
done
exit $status
