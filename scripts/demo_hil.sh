#!/usr/bin/env bash
# PIL sessions of the README's main job (scripts/demo.sh calls this):
#   1. against the simulated target: the composed drive of the shipped board, generated and
#      built for the host, over a pty, in closed loop with the rack simulator;
#   2. when arm-none-eabi-gcc and qemu-system-arm are present, against the same firmware
#      built for the Cortex-M4 and running in QEMU (mps2-an386), its UART0 on a loopback
#      TCP socket (socket://127.0.0.1:PORT, nodelay);
# every target output compared bit for bit with the Python reference.  Recordings (CSV +
# JSON sidecar) and plots go under out/demo/hil/{host,qemu-m4}/; the metrics are printed,
# and the two trajectories are compared.  Exit status non-zero on any mismatch.
#   SCENARIO=sine:0.5:5 scripts/demo_hil.sh      (default step:+10)
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
annfw=.venv/bin/annfw
py=.venv/bin/python
board=models/eps_rack.toml
scenario="${SCENARIO:-step:+10}"
out=out/demo/hil
mkdir -p "$out"

summary() {  # the last line of annfw hil --json: metrics and link figures
  "$py" -c '
import json, sys
d = json.loads(sys.stdin.read().strip().splitlines()[-1])
keys = ("target", "scenario", "steps", "mismatches", "steps_per_s", "rise_time_s", "overshoot_pct",
        "steady_state_error_pct", "rms_error_deg", "lag_s", "frames_sent", "crc_errors", "timeouts")
for k in keys:
    if k in d:
        print(f"   {k:24s} {d[k]}")
if d.get("first_mismatch"):
    print("   first mismatch:", json.dumps(d["first_mismatch"]))
sys.exit(1 if d.get("mismatches") or "error" in d else 0)'
}

targets=(host)
if command -v arm-none-eabi-gcc >/dev/null && command -v qemu-system-arm >/dev/null; then
  targets+=(qemu-m4)
else
  echo "   (arm-none-eabi-gcc or qemu-system-arm missing: the QEMU session is skipped)"
fi

for t in "${targets[@]}"; do
  echo "== PIL against the simulated target ($t), $scenario, board $board"
  rm -rf "${out:?}/$t"
  mkdir -p "$out/$t"
  rc=0
  $annfw hil --sim --target "$t" --board "$board" --mode pil --scenario "$scenario" --json \
    --record "$out/$t" --plot "$out/$t/pil_${scenario//:/_}.png" > "$out/$t/summary.json" || rc=$?
  summary < "$out/$t/summary.json" || rc=1
  [[ $rc -eq 0 ]] || { echo "demo_hil: the $t session failed (exit $rc)" >&2; exit 1; }
  echo "   recording $out/$t/session.csv, plot $out/$t/pil_${scenario//:/_}.png"
done

if [[ " ${targets[*]} " == *" qemu-m4 "* ]]; then
  "$py" - "$out/host/session.csv" "$out/qemu-m4/session.csv" <<'PY'
import csv, sys
a, b = ([r[:6] for r in csv.reader(open(p))] for p in sys.argv[1:3])   # step, ref, steer, state, u, phases
same = a == b
print(f"== host and Cortex-M4 trajectories: {'identical' if same else 'DIFFERENT'} ({len(a) - 1} control steps)")
sys.exit(0 if same else 1)
PY
fi
echo "== done: recordings, plots and summaries under $out"
