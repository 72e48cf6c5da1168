#!/usr/bin/env bash
# Figures of the int8 actor on a Cortex-M4 (QEMU mps2-an386): instructions
# per inference, counted exactly by a TCG plugin between the firmware's
# swp_bench_start and swp_bench_end symbols (QEMU does not model the DWT
# cycle counter) over the golden records, divided by the MACs those
# inferences perform (absent neighbours cost none); the same for the worst
# case (every neighbour present, between swp_worst_start and swp_worst_end);
# the recurrent policy's steps (between swp_rec_start and swp_rec_end);
# the stack high-water mark (cortex-m-rt's paint-stack) and the firmware's
# flash and RAM sizes.
#
# Usage: scripts/embedded-bench.sh      (needs qemu-system-arm, gcc, readelf)
set -euo pipefail
cd "$(dirname "$0")/.."

# The tools first: without them the figures below would be divisions by
# nothing.
missing=()
for tool in qemu-system-arm gcc readelf; do
  command -v "$tool" >/dev/null 2>&1 || missing+=("$tool")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "scripts/embedded-bench.sh needs ${missing[*]}: install them (Debian: apt-get install qemu-system-arm gcc binutils; scripts/test.sh does)" >&2
  exit 2
fi
qemu_plugins=$(qemu-system-arm -plugin help 2>&1 || true)
if printf '%s' "$qemu_plugins" | grep -qi "plugins are not supported\|invalid option"; then
  echo "scripts/embedded-bench.sh: this qemu-system-arm has no TCG plugin support (-plugin), which the instruction count needs" >&2
  exit 2
fi

plugin_dir=scripts/qemu-insn-count
plugin=$plugin_dir/insn_count.so
gcc -shared -fPIC -O2 -Wall -Wextra -o "$plugin" "$plugin_dir/insn_count.c"
(cd runtime/firmware && cargo build --release --quiet)
elf=runtime/firmware/target/thumbv7em-none-eabihf/release/swarmpilot-firmware
sym() { readelf -sW "$elf" | awk -v s="$1" '$8 == s { print $2 }'; }
counts=$(mktemp)
log=$(mktemp)
trap 'rm -f "$counts" "$log"' EXIT
# count START END: instructions executed between the two marker symbols,
# summed over every window, then the number of windows.
count() {
  local start end
  start=$(sym "$1")
  end=$(sym "$2")
  [ -n "$start" ] && [ -n "$end" ] && [ "$start" != "$end" ] || { echo "marker symbols $1/$2 not found" >&2; exit 1; }
  timeout 300 qemu-system-arm -machine mps2-an386 -cpu cortex-m4 -nographic \
    -semihosting-config enable=on,target=native \
    -plugin "$plugin,start=0x$start,end=0x$end,out=$counts" -kernel "$elf" >"$log"
  echo "$(awk '$1 == "instructions" { print $2 }' "$counts") $(awk '$1 == "windows" { print $2 }' "$counts")"
}
worst=$(count swp_worst_start swp_worst_end)
read -r worst_insns worst_windows <<<"$worst"
recurrent=$(count swp_rec_start swp_rec_end)
read -r rec_insns rec_windows <<<"$recurrent"
rec_macs=$(awk '$1 == "recurrent_macs_performed" { print $2 }' "$log")
golden=$(count swp_bench_start swp_bench_end)
read -r insns windows <<<"$golden"
macs_done=$(awk '$1 == "macs_performed" { print $2 }' "$log")
records=$(awk '$1 == "inferences" { print $2 }' "$log")
[ "$records" = "$windows" ] || { echo "firmware ran $records inferences, plugin saw $windows windows" >&2; exit 1; }
stack=$(awk '$1 == "stack_bytes" { print $2 }' "$log")
worst_macs=$(awk '$1 == "worst_macs_performed" { print $2 }' "$log")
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
# The same records with every neighbour present: the most work.
worst_per=$((worst_insns / worst_windows))
worst_macs_per=$((worst_macs / worst_windows))
worst_ipm=$(awk -v a="$worst_insns" -v b="$worst_macs" 'BEGIN { printf "%.2f", a / b }')
# The recurrent policy's steps (encoder, GRU and head) over the golden
# sequences.
rec_per=$((rec_insns / rec_windows))
rec_macs_per=$((rec_macs / rec_windows))
rec_ipm=$(awk -v a="$rec_insns" -v b="$rec_macs" 'BEGIN { printf "%.2f", a / b }')
rblob=$(stat -c %s runtime/tests/golden/recurrent.blob)
cat <<JSON
{"target": "cortex-m4 (qemu mps2-an386)", "inferences": $windows, "instructions_per_inference": $per, "macs": $macs, "instructions_per_mac": $ipm, "worst_instructions_per_inference": $worst_per, "worst_macs": $worst_macs_per, "worst_instructions_per_mac": $worst_ipm, "recurrent_steps": $rec_windows, "recurrent_instructions_per_step": $rec_per, "recurrent_macs": $rec_macs_per, "recurrent_instructions_per_mac": $rec_ipm, "recurrent_blob_bytes": $rblob, "stack_bytes": $stack, "flash_bytes": $flash, "ram_bytes": $ram, "blob_bytes": $blob}
JSON
