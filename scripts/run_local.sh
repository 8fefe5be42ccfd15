#!/usr/bin/env bash
# Trains with N actor processes on this machine, then draws the learning curve.
#   scripts/run_local.sh [N] [config] [extra goalrl train flags...]
# N defaults to the number of cores; the config to hierarchical point-mass gather (10 minutes).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
n="${1:-$(nproc)}"
config="${2:-configs/pointmass_gather_gated.toml}"
shift $(( $# > 2 ? 2 : $# ))
bash scripts/setup.sh
cargo build --release --locked -q
run_dir="runs/$(date +%Y%m%d-%H%M%S)-local"
# Ctrl-C stops training with a final checkpoint (exit 130); the curve is still worth drawing.
status=0
./target/release/goalrl train --config "$config" --actors "$n" --run-dir "$run_dir" "$@" || status=$?
if [[ -s "$run_dir/metrics.csv" ]]; then
  ./target/release/goalrl plot "$run_dir"
fi
echo "run directory: $run_dir"
exit "$status"
