#!/usr/bin/env bash
# The whole test suite, from a fresh machine: installs what it needs, then
# checks formatting and lints, builds the no_std runtime for the Cortex-M4
# target, and runs every test of the workspace.
#
# Usage: scripts/test.sh          (CI runs exactly this, via .ci/run)
set -euo pipefail
cd "$(dirname "$0")/.."

step() { printf '\n==> %s\n' "$*"; }

step "toolchain components"
if command -v rustup >/dev/null 2>&1; then
  for c in rustfmt clippy; do
    rustup component list --installed 2>/dev/null | grep -q "^$c" || rustup component add "$c"
  done
  rustup target list --installed | grep -qx thumbv7em-none-eabihf \
    || rustup target add thumbv7em-none-eabihf
else
  echo "rustup not found: the thumbv7em-none-eabihf target must already be installed" >&2
fi

step "cargo fmt --check"
cargo fmt --all -- --check

step "cargo clippy (workspace, all targets, -D warnings)"
cargo clippy --workspace --all-targets -- -D warnings

step "runtime builds no_std for thumbv7em-none-eabihf"
cargo build -p swarmpilot-runtime --target thumbv7em-none-eabihf --release

step "cargo test --workspace"
cargo test --workspace --release

step "benches compile"
cargo bench -p swarmpilot-sim --no-run

echo
echo "scripts/test.sh: all checks passed"
