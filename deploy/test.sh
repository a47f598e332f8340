#!/usr/bin/env bash
# The test suite: every crate's unit and integration tests (real MuJoCo, real files, real
# processes), on the kernel path this CPU picks; then the numeric crates' tests again on every
# other path the CPU has (SOIL_KERNEL=portable, avx2), and soil-nn's on every matrixmultiply
# micro-kernel it has, so that no path users' CPUs may pick goes untested. --no-fail-fast: a
# failure shows the whole picture. Ends with one summary line.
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

  # matrixmultiply (every f32 product, and the large f64 ones on the avx2 and portable paths)
  # picks its own micro-kernel from the CPU, outside SOIL_KERNEL. Its MMTEST_FEATURE, read at
  # compile time, allows only the features it lists, so soil-nn's tests run once more for
  # each micro-kernel this CPU has but does not pick (each build in its own target dir; on
  # SOIL_KERNEL=portable, where every large product goes through matrixmultiply).
  flags=$(grep -m1 '^flags' /proc/cpuinfo 2>/dev/null)
  has() { [[ " $flags " == *" $1 "* ]]; }
  mm=()
  has avx512f && mm+=(avx512f)
  has avx2 && has fma && mm+=(fma,avx2)
  has avx && mm+=(avx)
  mm+=(sse2)  # allows none of matrixmultiply's x86 kernels: its portable fallback
  for f in "${mm[@]:1}"; do
    echo "test: soil-nn with matrixmultiply's ${f/sse2/fallback} micro-kernel (MMTEST_FEATURE=$f)"
    MMTEST_FEATURE=$f SOIL_KERNEL=portable CARGO_TARGET_DIR="target/mm-${f/,/-}" \
      cargo test --release --no-fail-fast -p soil-nn 2>&1 | tee -a "$log"
    [ "${PIPESTATUS[0]}" -eq 0 ] || status=1
  done
fi

# One line for the whole run, from cargo's per-binary "test result:" lines.
grep -h '^test result:' "$log" | awk '
  { for (i = 1; i <= NF; i++) { if ($(i+1) ~ /^passed/) p += $i; if ($(i+1) ~ /^failed/) f += $i; if ($(i+1) ~ /^ignored/) s += $i } }
  END { printf "summary: %d passed, %d failed, %d skipped\n", p, f, s }'
exit $status
