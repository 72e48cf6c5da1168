#!/usr/bin/env bash
# The whole test suite, from a fresh machine: installs what it needs, then
# checks formatting and lints, builds the no_std runtime for the Cortex-M4
# target, and runs every test of the workspace.
#
# Usage: scripts/test.sh          (CI runs exactly this, via .ci/run)
set -euo pipefail
cd "$(dirname "$0")/.."

step() { printf '\n==> %s\n' "$*"; }

# The host's test builds: the release profile without fat LTO (one codegen
# unit and fat LTO are for the shipped binaries and the benchmarks; linking
# every test binary that way took a third of the suite). The Cortex-M4
# builds keep the release profile as it is (their size and cycle budgets
# are measured on it).
quick() {
  CARGO_PROFILE_RELEASE_LTO=false CARGO_PROFILE_RELEASE_CODEGEN_UNITS=16 \
    CARGO_PROFILE_RELEASE_DEBUG=0 "$@"
}

step "system packages (qemu-system-arm, gcc, python3-venv)"
need=()
command -v qemu-system-arm >/dev/null 2>&1 || need+=(qemu-system-arm)
command -v gcc >/dev/null 2>&1 || need+=(gcc)
command -v readelf >/dev/null 2>&1 || need+=(binutils)
python3 -c "import venv, ensurepip" >/dev/null 2>&1 || need+=(python3-venv)
if [ ${#need[@]} -gt 0 ]; then
  sudo_cmd=""
  [ "$(id -u)" -ne 0 ] && sudo_cmd="sudo"
  $sudo_cmd apt-get update
  DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y "${need[@]}"
fi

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

step "Python venv with pymavlink and MAVSDK (the independent ground stations of the interop tests)"
pyenv=target/pyenv
if ! "$pyenv/bin/python" -c "import pymavlink, mavsdk" >/dev/null 2>&1; then
  python3 -m venv "$pyenv"
  "$pyenv/bin/pip" install --quiet --disable-pip-version-check pymavlink mavsdk
fi
export SWARMPILOT_PYTHON="$PWD/$pyenv/bin/python"
export SWARMPILOT_REQUIRE_PYMAVLINK=1
export SWARMPILOT_REQUIRE_MAVSDK=1

step "the vendored candle-core is upstream 0.11.1 plus trainer/vendor/candle-core.patch"
git apply -R --check --directory=trainer/vendor/candle-core trainer/vendor/candle-core.patch

step "cargo fmt --check"
cargo fmt --all -- --check

step "cargo clippy (workspace, all targets, -D warnings)"
cargo clippy --workspace --all-targets -- -D warnings

step "the bridge with LLM grouping (feature llm)"
cargo clippy -p swarmpilot-bridge --features llm --all-targets -- -D warnings
quick cargo test -p swarmpilot-bridge --features llm --release --lib

step "runtime builds no_std for thumbv7em-none-eabihf (plain, dsp, capi)"
cargo build -p swarmpilot-runtime --target thumbv7em-none-eabihf --release
cargo build -p swarmpilot-runtime --target thumbv7em-none-eabihf --release --features dsp,capi
cargo clippy -p swarmpilot-runtime --features alloc,capi --all-targets -- -D warnings
cargo clippy -p swarmpilot-runtime --features dsp,capi --target thumbv7em-none-eabihf --release -- -D warnings
(cd runtime/firmware && cargo fmt -- --check && cargo clippy --release --quiet -- -D warnings)

step "C header is what cbindgen generates"
command -v cbindgen >/dev/null 2>&1 || cargo install cbindgen --locked --version 0.29.4
header=$(mktemp)
(cd runtime && cbindgen --config cbindgen.toml --output "$header" 2>/dev/null)
diff -u runtime/include/swarmpilot.h "$header" || { echo "runtime/include/swarmpilot.h is stale: regenerate it with cbindgen (see runtime/cbindgen.toml)" >&2; exit 1; }
rm -f "$header"

step "C ABI: a C program against libswarmpilot_ffi.a"
quick cargo build -p swarmpilot-ffi --release
capi_test=$(mktemp)
gcc -std=c11 -Wall -Wextra -Werror -O1 -Iruntime/include runtime/ffi/tests/capi_test.c \
  target/release/libswarmpilot_ffi.a -lm -lpthread -ldl -o "$capi_test"
"$capi_test" runtime/tests/golden
rm -f "$capi_test"

step "Cortex-M4 under QEMU: bit-identical to the host"
bash scripts/embedded.sh

step "cargo test --workspace"
# The end-to-end tests run the workspace's binaries (swarmpilot,
# swarmpilot-sitl, swarmpilot-bridge); cargo test builds only the binaries
# of packages with integration tests, so build them all first.
quick cargo build --workspace --release --bins
quick cargo test --workspace --release

step "the Python package: pip install ./python in a fresh venv, PettingZoo's API and seed tests on every scenario"
pysim=target/pyenv-sim
rm -rf "$pysim"
python3 -m venv "$pysim"
quick "$pysim/bin/pip" install --quiet --disable-pip-version-check ./python pytest
(cd python && "../$pysim/bin/python" -m pytest -q tests)
"$pysim/bin/python" -c "import swarmpilot; from pettingzoo.test import parallel_api_test; parallel_api_test(swarmpilot.parallel_env(scenario='3x8'), num_cycles=200)"

step "the tables of results/safety/, results/performance.md and results/peer/ rebuild from the data beside them"
python3 scripts/safety_tables.py --check results/safety
python3 scripts/performance_table.py --check results
"$pysim/bin/python" scripts/peer_report.py --check results/peer

step "benches compile"
quick cargo bench -p swarmpilot-sim --no-run

echo
echo "scripts/test.sh: all checks passed"
