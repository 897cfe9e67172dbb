#!/usr/bin/env bash
# The main job on the shipped defaults (installs what is missing first):
#   1. generate the shipped identifier's C and prove it bit-exact over 10^6 vectors;
#   2. generate the whole rack firmware of models/eps_rack.toml and verify every block;
#   3. run PIL sessions against the simulated target (the same generated C, built for the
#      host, and for the Cortex-M4 under QEMU when the toolchain is present) in closed loop
#      with the rack simulator, with metrics, recordings and plots (scripts/demo_hil.sh);
#   4. when arm-none-eabi-gcc and qemu-system-arm are present, verify every block on the
#      emulated Cortex-M4 and report the cost of every block on the chip;
#   5. a standard XCP master (pyxcp's xcp-info and xcp-fetch-a2l) attaches to the simulated drive
#      running in real time and fetches its A2L (scripts/demo_xcp.sh).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$here/scripts/bootstrap.sh"
cd "$here"
annfw=.venv/bin/annfw
out=out/demo
mkdir -p "$out"

echo "== 1. the shipped identifier (models/eps_identifier_5-5-1.json): generate and verify 10^6 vectors"
$annfw generate models/eps_identifier_5-5-1.json -o "$out/eps_identifier"
$annfw verify models/eps_identifier_5-5-1.json --source "$out/eps_identifier" --vectors 1000000

echo "== 2. the rack firmware (models/eps_rack.toml): generate and verify every block"
$annfw generate --board models/eps_rack.toml -o "$out/firmware"
$annfw verify --board models/eps_rack.toml --source "$out/firmware" --vectors 100000

echo "== 3. PIL sessions against the simulated target (host build; Cortex-M4 in QEMU when present)"
bash scripts/demo_hil.sh

if command -v arm-none-eabi-gcc >/dev/null && command -v qemu-system-arm >/dev/null; then
  echo "== 4. every block on the emulated Cortex-M4 (qemu-system-arm -M mps2-an386): bit-exact, and its cost"
  $annfw verify --board models/eps_rack.toml --source "$out/firmware" --vectors 20000 --target qemu-m4
  $annfw bench --board models/eps_rack.toml --source "$out/firmware" --target qemu-m4
fi
echo "== 5. XCP: pyxcp attaches to the running simulated drive over TCP (docs/xcp.md)"
bash scripts/demo_xcp.sh
echo "== done: everything is under $out"
