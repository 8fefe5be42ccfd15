#!/usr/bin/env bash
# Sets up the fresh-machine dependencies, then checks formatting and lints (with and without
# the `remote` feature) and runs every test of the workspace.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash scripts/setup.sh
cargo fmt --all --check
cargo clippy --workspace --all-targets --locked -- -D warnings
cargo clippy -p goalrl --no-default-features --all-targets --locked -- -D warnings
# Say loudly what the network-namespace test (tests/remote.rs) will do here: it needs root and
# iproute2, and skips (passing) without them.
probe="goalrl-probe-$$"
if ip netns add "$probe" 2>/dev/null; then
  ip netns del "$probe"
  if [ "$(awk 'NR == 1 { print $2, $3 }' /proc/self/uid_map)" != "0 4294967295" ]; then
    echo "test.sh: NOTE: running in a user namespace; the network-namespace test runs unprivileged" >&2
  fi
else
  echo "test.sh: WARNING: cannot create a network namespace (needs root and iproute2):" \
    "a_group_in_its_own_network_namespace_trains_the_run will SKIP" >&2
fi
# deploy/k8s renders without a cluster where kubectl is installed (tests/deploy.rs reads it either way).
if command -v kubectl > /dev/null; then
  kubectl kustomize deploy/k8s > /dev/null
else
  echo "test.sh: NOTE: no kubectl here; deploy/k8s is checked by tests/deploy.rs alone" >&2
fi
cargo test --workspace --all-targets --locked "$@"
