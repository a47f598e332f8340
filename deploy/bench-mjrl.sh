#!/usr/bin/env bash
# soil's NPG iteration against mjrl's (hand_dapg's NPG: torch, mjrl at 3871d93 unmodified, its own
# train_agent, dapg.txt's settings without demos, num_cpu 2) in one sitting on door, issue 18's
# "soil NPG <= 0.65 x mjrl". Order soil, mjrl, soil, so that a drifting machine shows as a gap
# between the two soil runs. Stop training runs first.
#   deploy/bench-mjrl.sh [OUT]     (default runs/bench/mjrl-<time>; ITER=4 iterations each)
#   MJRL_REPO=<git url or path>    (default https://github.com/aravindr93/mjrl)
# The venv (torch, mujoco 4.0.1, gymnasium-robotics 1.4.2) and mjrl's checkout live under runs/.
set -euo pipefail
cd "$(dirname "$0")/.."
B=${SOIL_BIN:-target/release/soil}
OUT=${1:-runs/bench/mjrl-$(date +%s)}
ITER=${ITER:-4}
VENV=${MJRL_VENV:-runs/mjrl-venv}
SRC=runs/mjrl-src
mkdir -p "$OUT"
if [ ! -x "$VENV/bin/python" ]; then
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install --progress-bar off torch "mujoco==4.0.1" "gymnasium>=1.2" \
    "gymnasium-robotics==1.4.2" scipy matplotlib tabulate
fi
if [ ! -d "$SRC/.git" ]; then
  git clone -q "${MJRL_REPO:-https://github.com/aravindr93/mjrl}" "$SRC"
fi
git -C "$SRC" checkout -q 3871d93
[ -f runs/door-human.demos ] || $B demos import --task door --out runs/door-human.demos
soil() { # name
  echo "== soil NPG ($1)"
  $B bench cluster --task door --method npg --actors 2 --iterations "$ITER" \
     --demos runs/door-human.demos --out "$OUT/$1" > "$OUT/$1.md"
}
soil soil-before
echo "== mjrl NPG"
PYTHONPATH="deploy/mjrl:$SRC" "$VENV/bin/python" deploy/mjrl/npg_job.py --env door-v0 \
  --iterations "$ITER" --num-cpu 2 --out "$OUT/mjrl" > "$OUT/mjrl.log" 2>&1
soil soil-after
# The two MuJoCo versions' bare speed on door (soil's is the first row of its reports).
"$VENV/bin/python" deploy/mjrl/mj_step_rate.py assets/adroit_hand/adroit_door.xml > "$OUT/mj4-step-rate.txt"
"$VENV/bin/python" - "$OUT" <<'PY'
import json, statistics, sys
out = sys.argv[1]
def soil(name):
    return json.load(open(f"{out}/{name}/report.json"))["clusters"][0]["iteration_s"]
rows = [json.loads(l) for l in open(f"{out}/mjrl/iterations.jsonl")]
mjrl = statistics.mean(r["wall_s"] for r in rows[1:])  # iteration 0 left out, as bench cluster does
before, after = soil("soil-before"), soil("soil-after")
mj4 = float(open(f"{out}/mj4-step-rate.txt").read().split()[2])
mj22 = json.load(open(f"{out}/soil-before/report.json"))["raw_mj_step_steps_per_s"]
s = {"soil_npg_iteration_s": [before, after], "mjrl_npg_iteration_s": mjrl,
     "mjrl_per_iteration": [r["wall_s"] for r in rows],
     "ratio": [before / mjrl, after / mjrl],
     "door_env_steps_per_s": {"mujoco 2.2.2 (soil)": mj22, "mujoco 4.0.1 (mjrl's venv)": mj4}}
json.dump(s, open(f"{out}/summary.json", "w"), indent=1)
print(f"soil NPG {before:.2f} / {after:.2f} s, mjrl NPG {mjrl:.2f} s per iteration (iterations >= 1): "
      f"{before / mjrl:.3f} / {after / mjrl:.3f} x mjrl; bare door simulation: MuJoCo 2.2.2 "
      f"{mj22:.0f}, MuJoCo 4.0.1 {mj4:.0f} env steps/s ({mj4 / mj22:.2f} x)")
PY
echo "reports in $OUT"
