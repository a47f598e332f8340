#!/usr/bin/env bash
# Copies each finished run's config.toml, metrics and best policy (not its checkpoints) from
# runs/experiments/<grid>/ into docs/results/<grid>/, where `soil report docs/results.md`, the
# figures and `soil render --policy <dir>` / `soil figure qualitative` read them.
#   deploy/collect-results.sh state-action state-only
set -euo pipefail
cd "$(dirname "$0")/.."
[ $# -gt 0 ] || { echo "usage: $0 GRID..." >&2; exit 2; }
for grid in "$@"; do
  src=runs/experiments/$grid
  [ -d "$src" ] || { echo "$src: no such grid directory" >&2; exit 1; }
  for run in "$src"/*/; do
    [ -f "$run/metrics.jsonl" ] || continue
    dst=docs/results/$grid/$(basename "$run")
    # Only finished runs: a run still going (or stopped) would put a partial curve into the
    # report's tables and figures.
    planned=$(sed -n 's/^iterations = \([0-9]*\)$/\1/p' "$run/config.toml" | head -n 1)
    done_rows=$(wc -l < "$run/metrics.jsonl")
    if [ -n "$planned" ] && [ "$done_rows" -lt "$planned" ]; then
      echo "${run%/}: partial ($done_rows of $planned iterations), not collected" >&2
      continue
    fi
    # A collected run with more rows than the local one is another, longer run of that name
    # (a re-run that started afresh, or another machine's): keep it.
    if [ -f "$dst/metrics.jsonl" ] && \
       [ "$(wc -l < "$dst/metrics.jsonl")" -gt "$(wc -l < "$run/metrics.jsonl")" ]; then
      echo "$dst: kept ($(wc -l < "$dst/metrics.jsonl") collected rows, $(wc -l < "$run/metrics.jsonl") here)" >&2
      continue
    fi
    mkdir -p "$dst"
    cp "$run/config.toml" "$run/metrics.csv" "$run/metrics.jsonl" "$dst/"
    [ -f "$run/best_policy.json" ] && cp "$run/best_policy.json" "$dst/"
    # `soil diagnose consistency`'s table (the saved labels themselves stay in runs/)
    [ -f "$run/consistency.csv" ] && cp "$run/consistency.csv" "$dst/"
    echo "$dst ($(wc -l < "$run/metrics.jsonl") iterations)"
  done
done
