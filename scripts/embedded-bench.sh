#!/usr/bin/env bash
# Figures of the int8 actor on a Cortex-M4 (QEMU mps2-an386): instructions
# per inference, counted exactly by a TCG plugin between the firmware's
# swp_bench_start and swp_bench_end symbols (QEMU does not model the DWT
# cycle counter), MACs per inference, stack high-water mark (cortex-m-rt's
# paint-stack) and the firmware's flash and RAM sizes.
#
# Usage: scripts/embedded-bench.sh      (needs qemu-system-arm, gcc, readelf)
set -euo pipefail
cd "$(dirname "$0")/.."

plugin_dir=scripts/qemu-insn-count
plugin=$plugin_dir/insn_count.so
gcc -shared -fPIC -O2 -Wall -Wextra -o "$plugin" "$plugin_dir/insn_count.c"
(cd runtime/firmware && cargo build --release --quiet)
elf=runtime/firmware/target/thumbv7em-none-eabihf/release/swarmpilot-firmware
sym() { readelf -sW "$elf" | awk -v s="$1" '$8 == s { print $2 }'; }
start=$(sym swp_bench_start)
end=$(sym swp_bench_end)
[ -n "$start" ] && [ -n "$end" ] && [ "$start" != "$end" ] || { echo "marker symbols not found" >&2; exit 1; }
counts=$(mktemp)
log=$(mktemp)
trap 'rm -f "$counts" "$log"' EXIT
timeout 300 qemu-system-arm -machine mps2-an386 -cpu cortex-m4 -nographic \
  -semihosting-config enable=on,target=native \
  -plugin "$plugin,start=0x$start,end=0x$end,out=$counts" -kernel "$elf" >"$log"
insns=$(awk '$1 == "instructions" { print $2 }' "$counts")
windows=$(awk '$1 == "windows" { print $2 }' "$counts")
macs_done=$(awk '$1 == "macs_performed" { print $2 }' "$log")
macs_most=$(awk '$1 == "macs_most" { print $2 }' "$log")
records=$(awk '$1 == "inferences" { print $2 }' "$log")
[ "$records" = "$windows" ] || { echo "firmware ran $records inferences, plugin saw $windows windows" >&2; exit 1; }
stack=$(awk '$1 == "stack_bytes" { print $2 }' "$log")
# Flash: what is loaded from ROM (.vector_table, .text, .rodata, .data's
# load image); RAM: .data + .bss + .uninit (the stack comes on top).
flash=0
ram=0
while read -r name size; do
  bytes=$((16#$size))
  case "$name" in
    .vector_table|.text|.rodata) flash=$((flash + bytes)) ;;
    .data) flash=$((flash + bytes)); ram=$((ram + bytes)) ;;
    .bss|.uninit) ram=$((ram + bytes)) ;;
  esac
done < <(readelf -SW "$elf" | sed -n 's/^ *\[ *[0-9]*\] *\(\.[^ ]*\) *[A-Z_]* *[0-9a-f]* *[0-9a-f]* *\([0-9a-f]*\).*/\1 \2/p')
blob=$(stat -c %s runtime/tests/golden/policy.blob)
per=$((insns / windows))
macs=$((macs_done / windows))
# Instructions over the MACs these inferences really performed (the golden
# records have between 0 and 4 neighbours; absent ones cost nothing).
ipm=$(awk -v a="$insns" -v b="$macs_done" 'BEGIN { printf "%.2f", a / b }')
cat <<JSON
{"target": "cortex-m4 (qemu mps2-an386)", "inferences": $windows, "instructions_per_inference": $per, "macs": $macs, "macs_most": $macs_most, "instructions_per_mac": $ipm, "stack_bytes": $stack, "flash_bytes": $flash, "ram_bytes": $ram, "blob_bytes": $blob}
JSON
