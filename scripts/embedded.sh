#!/usr/bin/env bash
# The embedded path, end to end: builds the Cortex-M4 test firmware, runs it
# under QEMU (mps2-an386, semihosting), checks the Arm int8 kernel against its
# definition on 770 shapes (bin kernel_check), and that the actions the
# firmware prints are bit-identical to the host's golden ones
# (runtime/tests/golden/: the feed-forward policy's, and the recurrent
# policy's over sequences with its state carried).
#
# Usage: scripts/embedded.sh        (called by scripts/test.sh)
set -euo pipefail
cd "$(dirname "$0")/.."

missing=()
command -v qemu-system-arm >/dev/null || missing+=(qemu-system-arm)
if command -v rustup >/dev/null; then
  rustup target list --installed | grep -qx thumbv7em-none-eabihf || missing+=("the Rust target thumbv7em-none-eabihf")
fi
if (( ${#missing[@]} )); then
  echo "scripts/embedded.sh needs ${missing[*]}: install them (Debian: apt-get install qemu-system-arm; rustup target add thumbv7em-none-eabihf; scripts/test.sh does both)" >&2
  exit 2
fi

timeout_s=120
elf=runtime/firmware/target/thumbv7em-none-eabihf/release/swarmpilot-firmware
(cd runtime/firmware && cargo build --release --quiet)
out=$(mktemp)
trap 'rm -f "$out"' EXIT
kelf=runtime/firmware/target/thumbv7em-none-eabihf/release/kernel_check
if ! timeout "$timeout_s" qemu-system-arm -machine mps2-an386 -cpu cortex-m4 -nographic \
    -semihosting-config enable=on,target=native -kernel "$kelf" >"$out"; then
  echo "embedded: the Arm int8 kernel differs from its definition:" >&2
  cat "$out" >&2
  exit 1
fi
echo "embedded: Arm int8 kernel equal to its definition on $(awk '$1 == "kernel_shapes_checked" { print $2 }' "$out") shapes"
if ! timeout "$timeout_s" qemu-system-arm -machine mps2-an386 -cpu cortex-m4 -nographic \
    -semihosting-config enable=on,target=native -kernel "$elf" >"$out"; then
  echo "embedded: firmware failed or timed out under QEMU:" >&2
  cat "$out" >&2
  exit 1
fi
if ! diff <(grep -E '^[0-9a-f]{8} [0-9a-f]{8}$' "$out") \
    <(cat runtime/tests/golden/expected.txt runtime/tests/golden/recurrent_expected.txt); then
  echo "embedded: Cortex-M4 actions differ from the host's" >&2
  exit 1
fi
n=$(grep -cE '^[0-9a-f]{8} [0-9a-f]{8}$' "$out")
echo "embedded: $n actions bit-identical on Cortex-M4 (QEMU) and x86-64 ($(wc -l <runtime/tests/golden/recurrent_expected.txt) of them recurrent steps, the state carried over sequences of 8); $(grep stack_bytes "$out")"
