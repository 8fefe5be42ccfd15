#!/usr/bin/env bash
# Issue 24's learning comparison: the same run with 2 local actors, or with a remote group of 2
# over Zenoh — on loopback (plain TCP, or TLS), or from a network namespace of its own across a
# veth pair (needs root and iproute2) — then each final checkpoint on 200 mean-policy episodes,
# and one row per run: evaluation return, trained env steps/s, mean policy lag, bytes per env
# step, and the CPU per env step of the two relaying processes (the learner host's gateway and
# the group's), where the link's encryption is paid.
#   scripts/remote_vs_local.sh MODE "SEEDS" [goalrl actors flags...]
#   scripts/remote_vs_local.sh local "1 2 3"
#   scripts/remote_vs_local.sh loopback "1 2 3" --snapshot-encoding bf16
#   scripts/remote_vs_local.sh tls "1 2 3"
#   scripts/remote_vs_local.sh netns "1 2 3"
# Runs go to runs/i24/MODE[-TAG]-sS (TAG: GOALRL_TAG), 5 minutes each (GOALRL_MINUTES),
# configs/pointmass_gather_gated.toml (GOALRL_CONFIG).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
usage="usage: scripts/remote_vs_local.sh local|loopback|tls|netns \"SEEDS\" [goalrl actors flags...]"
mode="${1:?$usage}" seeds="${2:?$usage}"
shift 2
bin="${GOALRL:-./target/release/goalrl}"
config="${GOALRL_CONFIG:-configs/pointmass_gather_gated.toml}"
minutes="${GOALRL_MINUTES:-5}"
name="$mode${GOALRL_TAG:+-$GOALRL_TAG}"
[ -x "$bin" ] || { echo "remote_vs_local.sh: no $bin (cargo build --release --locked)" >&2; exit 2; }
case "$mode" in local | loopback | tls | netns) ;; *) echo "$usage" >&2; exit 2 ;; esac
scheme=tcp
[ "$mode" = tls ] && scheme=tls

ns="goalrl-rvl-$$" host=127.0.0.1
if [ "$mode" = netns ]; then
  # The group's own namespace, joined to this one by a veth pair on a /30 of its own.
  ip netns add "$ns"
  trap 'ip netns del "$ns" 2> /dev/null || true' EXIT
  ip link add "rvla$$" type veth peer name "rvlb$$" netns "$ns"
  ip addr add 10.232.7.1/30 dev "rvla$$"
  ip link set "rvla$$" up
  ip -n "$ns" addr add 10.232.7.2/30 dev "rvlb$$"
  ip -n "$ns" link set "rvlb$$" up
  ip -n "$ns" link set lo up
  host=10.232.7.1
fi

mkdir -p runs/i24
dirs=()
for s in $seeds; do
  dir="runs/i24/$name-s$s"
  dirs+=("$dir")
  rm -rf "$dir" "$dir.group"
  if [ "$mode" = local ]; then
    "$bin" train --config "$config" --actors 2 --max-minutes "$minutes" --seed "$s" --run-dir "$dir" 2> "$dir.log"
  else
    port=$((7600 + s))
    "$bin" train --config "$config" --actors 0 --listen "$scheme/$host:$port" --max-minutes "$minutes" \
      --seed "$s" --run-dir "$dir" 2> "$dir.log" &
    learner=$!
    join=(--secret-file "$dir/secret") ready="$dir/secret"
    [ "$scheme" = tls ] && join=(--credentials "$dir/tls/actor-host") ready="$dir/tls/actor-host/actor.key"
    while [ ! -f "$ready" ]; do sleep 0.2; done
    wrap=()
    [ "$mode" = netns ] && wrap=(ip netns exec "$ns")
    "${wrap[@]}" "$bin" actors --connect "$scheme/$host:$port" --count 2 "${join[@]}" \
      --run-dir "$dir.group" "$@" 2> "$dir.group.log"
    wait "$learner"
  fi
done

echo "| run | evaluation return (200 ep.) | trained env steps/s | mean policy lag | bytes / env step | gateway CPU µs / env step | group relay CPU µs / env step |"
echo "|---|---|---|---|---|---|---|"
for dir in "${dirs[@]}"; do
  ck=$(ls "$dir"/checkpoints/ckpt-*.bin | sort | tail -n 1)
  ret=$("$bin" eval --checkpoint "$ck" --episodes 200 --json 2> /dev/null |
    python3 -c 'import json, sys; print("%.3f" % json.load(sys.stdin)["return_mean"])')
  python3 - "$dir" "$ret" <<'PY'
import csv, json, os, sys
d, ret = sys.argv[1], sys.argv[2]
rows = list(csv.DictReader(open(f"{d}/metrics.csv")))
last = rows[-1]
rate = float(last["env_steps"]) / float(last["wall_s"])
lags = [float(r["lag_mean"]) for r in rows if r["lag_mean"] not in ("", "nan")]
lag = sum(lags) / len(lags) if lags else float("nan")
def cpu_us(path):
    if not os.path.exists(path):
        return "—"
    t = json.load(open(path))
    return f'{t["cpu_s"] * 1e6 / t["env_steps"]:.2f}' if t.get("env_steps") else "—"
traffic = f"{d}.group/traffic.json"
per = f'{json.load(open(traffic))["bytes_per_env_step"]:.1f}' if os.path.exists(traffic) else "—"
print(f"| {d} | {ret} | {rate / 1000:.1f} k | {lag:.2f} | {per} | {cpu_us(f'{d}/gateway.json')} | {cpu_us(traffic)} |")
PY
done
