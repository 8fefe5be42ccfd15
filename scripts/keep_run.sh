#!/usr/bin/env bash
# Keeps what a finished run's figures are read from — its resolved config.toml, metrics.csv and
# eval.csv — under docs/runs/, in git, because run directories do not outlive a session's machine.
# hiro_table.py, success_by_steps.py and `goalrl plot --group` read the kept copy as they read
# the run.
#   scripts/keep_run.sh runs/hiro/ant_maze_td3_paced_pp001/seed-1 ...
#   → docs/runs/hiro/ant_maze_td3_paced_pp001/seed-1/{config.toml,metrics.csv,eval.csv}
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
[ $# -gt 0 ] || { echo "usage: scripts/keep_run.sh RUN_DIR..." >&2; exit 2; }
for dir in "$@"; do
  dir="${dir%/}"
  case "$dir" in
    runs/*) ;;
    *) echo "keep_run.sh: $dir is not under runs/ (give the path from the checkout's root)" >&2; exit 2 ;;
  esac
  for f in config.toml metrics.csv eval.csv; do
    [ -f "$root/$dir/$f" ] || { echo "keep_run.sh: $dir has no $f" >&2; exit 2; }
  done
  out="$root/docs/$dir"
  mkdir -p "$out"
  cp "$root/$dir/config.toml" "$root/$dir/metrics.csv" "$root/$dir/eval.csv" "$out/"
  echo "keep_run.sh: $dir → docs/$dir"
done
