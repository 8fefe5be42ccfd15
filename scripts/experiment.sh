#!/usr/bin/env bash
# Runs one experiment for several seeds, one after another, then plots them together and
# evaluates each (200 episodes, the first recorded as trace.json and drawn).
#   scripts/experiment.sh NAME [SEEDS] [extra goalrl train flags...]
# NAME is a config in configs/ (without .toml); SEEDS defaults to "1 2 3".
# Example: scripts/experiment.sh pointmass_gather_gated "1 2 3" --actors 2 --max-minutes 5
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
name="${1:?usage: scripts/experiment.sh NAME [SEEDS] [train flags...]}"
seeds="${2:-1 2 3}"
shift $(( $# > 2 ? 2 : $# ))
config="configs/$name.toml"
[ -f "$config" ] || { echo "experiment.sh: no config $config" >&2; exit 2; }
bash scripts/setup.sh
cargo build --release --locked -q
dirs=()
for seed in $seeds; do
  dir="runs/$name/seed-$seed"
  rm -rf "$dir"
  ./target/release/goalrl train --config "$config" --seed "$seed" --run-dir "$dir" "$@"
  dirs+=("$dir")
done
list=$(IFS=,; echo "${dirs[*]}")
./target/release/goalrl plot --group "$name=$list" --out "runs/$name"
for d in "${dirs[@]}"; do
  ./target/release/goalrl eval --checkpoint "$(ls "$d"/checkpoints/ckpt-*.bin | tail -n 1)" --episodes 200 --json \
    --trace "$d/trace.json"
done
# The first seed's first evaluation episode: its path, goals and objects (and attention weights).
./target/release/goalrl plot --trace "${dirs[0]}/trace.json" --out "runs/$name"

