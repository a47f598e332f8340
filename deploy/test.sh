#!/usr/bin/env bash
# The test suite: every crate's unit and integration tests (real MuJoCo, real files, real
# processes), on the kernel path this CPU picks; then the numeric crates' tests again on every
# other path the CPU has (SOIL_KERNEL=portable, avx2), so that no path users' CPUs may pick
# goes untested. --no-fail-fast: a failure shows the whole picture. Ends with one summary line.
set -uo pipefail
cd "$(dirname "$0")/.."
bash deploy/setup.sh || exit 1
log=$(mktemp)
trap 'rm -f "$log"' EXIT
status=0

cargo build --release --quiet --bin soil || exit 1
picked=$(target/release/soil kernels --picked) || exit 1
echo "test: the whole suite on the kernel path the CPU picks (${SOIL_KERNEL:-auto}: $picked)"
cargo test --workspace --release --no-fail-fast 2>&1 | tee -a "$log"
[ "${PIPESTATUS[0]}" -eq 0 ] || status=1

if [ -z "${SOIL_KERNEL:-}" ]; then
  for k in $(target/release/soil kernels --available); do
    [ "$k" = "$picked" ] && continue
    echo "test: the numeric crates on SOIL_KERNEL=$k"
    SOIL_KERNEL=$k cargo test --release --no-fail-fast -p soil-nn -p soil-learner -p soil-inverse 2>&1 | tee -a "$log"
    [ "${PIPESTATUS[0]}" -eq 0 ] || status=1
  done
fi

# One line for the whole run, from cargo's per-binary "test result:" lines.
grep -h '^test result:' "$log" | awk '
  { for (i = 1; i <= NF; i++) { if ($(i+1) ~ /^passed/) p += $i; if ($(i+1) ~ /^failed/) f += $i; if ($(i+1) ~ /^ignored/) s += $i } }
  END { printf "summary: %d passed, %d failed, %d skipped\n", p, f, s }'
exit $status
