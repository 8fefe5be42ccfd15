#!/usr/bin/env bash
# A soak test (not part of scripts/test.sh): trains for MINUTES with 2 actors while killing one
# actor (kill -9) every 2 minutes, then checks that
#   - the learner's RSS at the end is within 10% of its RSS after the first minute,
#   - no iceoryx2 file is left under /dev/shm beyond those that were there before,
#   - every checkpoint left in the run directory loads (and plays one evaluation episode).
#   scripts/soak.sh MINUTES [CONFIG]      (default configs/pointmass_gather_gated.toml)
# Prints one JSON line with the figures; exits non-zero when a check fails.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
minutes="${1:?usage: scripts/soak.sh MINUTES [CONFIG]}"
config="${2:-configs/pointmass_gather_gated.toml}"
bash scripts/setup.sh
cargo build --release --locked -q
bin=./target/release/goalrl
dir="runs/soak-$(date +%s)"
shm_files() { find /dev/shm -maxdepth 1 -name 'iox2_*' 2>/dev/null | sort; }
shm_before="$(shm_files)"
mkdir -p "$dir"
"$bin" train --config "$config" --actors 2 --max-minutes "$minutes" --run-dir "$dir" \
  --set run.checkpoint_every_s=30 > "$dir/train.out" 2>&1 &
train=$!
rss() { awk '/VmRSS/ {print $2}' "/proc/$1/status" 2>/dev/null || echo 0; }
start=$(date +%s)
rss_first=0 rss_last=0 kills=0 next_kill=$((start + 120))
while kill -0 "$train" 2>/dev/null; do
  sleep 5
  now=$(date +%s)
  pid="$(cat "$dir/learner.pid" 2>/dev/null || true)"
  if [[ -n "$pid" ]]; then
    r="$(rss "$pid")"
    [[ "$r" -gt 0 ]] && rss_last=$r
    if [[ "$rss_first" -eq 0 && $((now - start)) -ge 60 && "$r" -gt 0 ]]; then rss_first=$r; fi
  fi
  if [[ $now -ge $next_kill ]]; then
    victim="$(pgrep -f -- "actor --run-dir $dir " | head -n 1 || true)"
    if [[ -n "$victim" ]]; then kill -9 "$victim" && kills=$((kills + 1)); fi
    next_kill=$((now + 120))
  fi
done
wait "$train" && train_exit=0 || train_exit=$?
sleep 1
leftover="$(comm -13 <(echo "$shm_before") <(shm_files) | grep -c . || true)"
loadable=0 checkpoints=0
for ck in "$dir"/checkpoints/ckpt-*.bin; do
  checkpoints=$((checkpoints + 1))
  "$bin" eval --checkpoint "$ck" --episodes 1 --json > /dev/null 2>&1 && loadable=$((loadable + 1))
done
ratio=$(python3 -c "print(round($rss_last / max($rss_first, 1), 3))")
ok=true
[[ $train_exit -eq 0 ]] || ok=false
python3 -c "import sys; sys.exit(0 if abs($ratio - 1) <= 0.10 else 1)" || ok=false
[[ $leftover -eq 0 ]] || ok=false
[[ $checkpoints -gt 0 && $loadable -eq $checkpoints ]] || ok=false
echo "{\"run_dir\":\"$dir\",\"minutes\":$minutes,\"train_exit\":$train_exit,\"actor_kills\":$kills,\"learner_rss_kb_after_1min\":$rss_first,\"learner_rss_kb_end\":$rss_last,\"rss_ratio\":$ratio,\"iox2_files_left\":$leftover,\"checkpoints\":$checkpoints,\"loadable\":$loadable,\"ok\":$ok}"
$ok
