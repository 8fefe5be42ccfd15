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
cargo test --workspace --all-targets --locked "$@"
