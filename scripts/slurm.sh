#!/usr/bin/env bash
# One goalrl run on a Slurm allocation: the learner on the allocation's first node, and on each
# other node an actor group (`goalrl actors --connect`) that reaches it over Zenoh, each started
# with srun. The learner's exit status is the job's.
#   sbatch --nodes 5 --ntasks-per-node 1 --exclusive scripts/slurm.sh CONFIG RUN_DIR [train flags...]
#   salloc --nodes 3 --exclusive scripts/slurm.sh configs/ant_gather_gated.toml runs/ant --max-minutes 60
# RUN_DIR must be on a file system every node sees: the learner writes the run's credentials
# there (RUN_DIR/tls/actor-host, or for tcp the secret) and the groups read them; group G keeps
# its config, logs and traffic.json in RUN_DIR/groups/G.
# A RUN_DIR that holds a run already is resumed (`train --resume`, so a requeued job goes on;
# the train flags then apply only as a resumed run takes them).
#
# Environment (defaults in brackets):
#   GOALRL                  the binary, the same build on every node [target/release/goalrl]
#   GOALRL_TRANSPORT        tls (mutual authentication) or tcp (clear text, the secret) [tls]
#   GOALRL_PORT             the learner's TCP port [7447]
#   GOALRL_LISTEN_HOST      the address it listens on [0.0.0.0]
#   GOALRL_ACTORS_PER_NODE  actor processes per group [SLURM_CPUS_ON_NODE, else nproc]
#   GOALRL_LOCAL_ACTORS     actor processes beside the learner on its node [0]
#   GOALRL_DRY_RUN=1        print the commands instead of running them
# The run's `run.remote_actors` is raised to what the groups bring (fresh runs only). See "More
# than one machine" in the README.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
usage="usage: scripts/slurm.sh CONFIG RUN_DIR [train flags...] (inside a Slurm allocation)"
config="${1:?$usage}" run_dir="${2:?$usage}"
shift 2
fail() { echo "slurm.sh: $*" >&2; exit 2; }
[ -n "${SLURM_JOB_NODELIST:-}" ] || fail "no SLURM_JOB_NODELIST: run it inside an allocation (sbatch, salloc)"
command -v scontrol > /dev/null || fail "scontrol is not on PATH: is this a Slurm node?"
dry="${GOALRL_DRY_RUN:-0}"
bin="${GOALRL:-$root/target/release/goalrl}"
[ "$dry" = 1 ] || [ -x "$bin" ] || fail "no $bin (cargo build --release --locked, or set GOALRL)"
transport="${GOALRL_TRANSPORT:-tls}"
case "$transport" in tls | tcp) ;; *) fail "GOALRL_TRANSPORT must be tls or tcp, not $transport" ;; esac
port="${GOALRL_PORT:-7447}"
listen_host="${GOALRL_LISTEN_HOST:-0.0.0.0}"
per_node="${GOALRL_ACTORS_PER_NODE:-${SLURM_CPUS_ON_NODE:-$(nproc)}}"
local_actors="${GOALRL_LOCAL_ACTORS:-0}"
mapfile -t nodes < <(scontrol show hostnames "$SLURM_JOB_NODELIST")
[ "${#nodes[@]}" -ge 1 ] || fail "scontrol found no node in $SLURM_JOB_NODELIST"
learner="${nodes[0]}"
groups=("${nodes[@]:1}")
[ "${#groups[@]}" -ge 1 ] || [ "$local_actors" -ge 1 ] ||
  fail "one node and GOALRL_LOCAL_ACTORS=0: nothing would step the environments"

# One srun step on one node, in the background (its pid in step_pid); in a dry run, the command
# line.
step_pid=""
step() {
  local node="$1"
  shift
  local cmd=(srun --nodes=1 --ntasks=1 --nodelist="$node" --kill-on-bad-exit=0 "$@")
  if [ "$dry" = 1 ]; then
    printf '%q ' "${cmd[@]}"
    echo
  else
    "${cmd[@]}" &
    step_pid=$!
  fi
}

listen="$transport/$listen_host:$port"
# What a group needs to join, and the file that is written last.
join=(--secret-file "$run_dir/secret") ready="$run_dir/secret"
[ "$transport" = tls ] && join=(--credentials "$run_dir/tls/actor-host") ready="$run_dir/tls/actor-host/actor.key"
if [ -f "$run_dir/config.toml" ]; then
  echo "slurm.sh: $run_dir holds a run; resuming it" >&2
  step "$learner" "$bin" train --resume "$run_dir" --actors "$local_actors" --listen "$listen" "$@"
else
  remote=$(( ${#groups[@]} * per_node ))
  step "$learner" "$bin" train --config "$config" --run-dir "$run_dir" --actors "$local_actors" \
    --listen "$listen" --set "run.remote_actors=$(( remote > 0 ? remote : 1 ))" "$@"
fi
learner_pid="$step_pid"

if [ "$dry" != 1 ]; then
  # The learner writes the credentials as it starts; a group needs them to join.
  for _ in $(seq 600); do
    [ -f "$ready" ] && break
    kill -0 "$learner_pid" 2> /dev/null || { wait "$learner_pid"; exit $?; }
    sleep 0.2
  done
  [ -f "$ready" ] || fail "the learner on $learner wrote no $ready within 120 s"
fi
for node in "${groups[@]}"; do
  step "$node" "$bin" actors --connect "$transport/$learner:$port" --count "$per_node" \
    "${join[@]}" --group "$node" --run-dir "$run_dir/groups/$node"
done
[ "$dry" = 1 ] && exit 0

# The groups end when the learner does (it tells them); a group that fails leaves the others.
status=0
wait "$learner_pid" || status=$?
wait || true
exit "$status"
