#!/usr/bin/env bash
# One configuration of HIRO's table (issue 21), its seeds one after another, in runs that may
# span sessions: a seed is started, continued with --resume when an earlier session stopped it
# before its budget, or skipped when its budget is spent; then the per-seed table of HIRO's
# statistic (scripts/hiro_table.py: the best evaluation within 10 M env steps).
#   scripts/hiro.sh NAME CONFIG METRIC FIGURE "SEEDS" [train flags...]
#   scripts/hiro.sh ant_maze_hiro configs/ant_maze_hiro.toml success_pct 0.99 "1 2 3 4 5"
#   scripts/hiro.sh ant_push_hiro configs/ant_maze_hiro.toml success_pct 0.92 "1 2 3 4 5" \
#       --set body.kind=\"ant_push\"
# Runs go to runs/hiro/NAME/seed-S; flags after SEEDS apply to fresh runs only (a resumed run
# keeps its resolved config.toml). Each run's config.toml, metrics.csv and eval.csv are then kept
# under docs/runs/ (scripts/keep_run.sh), which outlives the machine's run directories.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
usage="usage: scripts/hiro.sh NAME CONFIG METRIC FIGURE \"SEEDS\" [train flags...]"
name="${1:?$usage}" config="${2:?$usage}" metric="${3:?$usage}" figure="${4:?$usage}" seeds="${5:?$usage}"
shift 5
[ -f "$config" ] || { echo "hiro.sh: no config $config" >&2; exit 2; }
bin="${GOALRL:-./target/release/goalrl}"
[ -x "$bin" ] || { echo "hiro.sh: no $bin (cargo build --release --locked, or set GOALRL)" >&2; exit 2; }
dirs=()
for seed in $seeds; do
  dir="runs/hiro/$name/seed-$seed"
  dirs+=("$dir")
  if ls "$dir"/checkpoints/ckpt-*.bin > /dev/null 2>&1; then
    # The resolved budget against the env steps of the newest metrics row.
    budget=$(sed -n 's/^max_env_steps *= *//p' "$dir/config.toml" | tr -d '_')
    done_steps=$(tail -n 1 "$dir/metrics.csv" | cut -d, -f2)
    if [ -n "$budget" ] && [ "${done_steps%.*}" -ge "$budget" ]; then
      echo "hiro.sh: $dir has its $budget env steps; skipped"
      scripts/keep_run.sh "$dir"
      continue
    fi
    echo "hiro.sh: $dir stopped at $done_steps env steps; resuming"
    "$bin" train --resume "$dir" --actors 2
  else
    rm -rf "$dir"
    "$bin" train --config "$config" --actors 2 --seed "$seed" --run-dir "$dir" "$@"
  fi
  scripts/keep_run.sh "$dir"
done
python3 scripts/hiro_table.py "$metric" "$figure" "${dirs[@]}"
