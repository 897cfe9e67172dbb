#!/usr/bin/env bash
# Part of scripts/demo.sh: a standard XCP master attaches to the running simulated drive.
# annfw hil --sim --mode stream serves XCP on TCP beside its own link (docs/xcp.md); pyxcp's own
# tools then read the slave (xcp-info) and fetch the A2L through GET_ID/UPLOAD (xcp-fetch-a2l),
# which must be byte-identical to the one `annfw generate --board` wrote.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
out=out/demo/xcp
rm -rf "$out" && mkdir -p "$out/fetch"
port=$(.venv/bin/python -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
cat > "$out/pyxcp_conf.py" <<CONF
c = get_config()  # noqa: F821
c.Transport.layer = "ETH"
c.Transport.Eth.host = "127.0.0.1"
c.Transport.Eth.port = $port
c.Transport.Eth.protocol = "TCP"
c.Transport.Eth.tcp_nodelay = True
CONF
.venv/bin/annfw hil --sim --mode stream --seconds 30 --xcp "tcp:127.0.0.1:$port" > "$out/hil.log" 2>&1 &
hil=$!
trap 'kill -TERM $hil 2>/dev/null || true; wait $hil 2>/dev/null || true' EXIT
for _ in $(seq 1 300); do   # until the slave listens (the first run builds the simulated drive)
  if .venv/bin/python -c "import socket; socket.create_connection(('127.0.0.1', $port), 0.2).close()" 2>/dev/null; then
    break
  fi
  kill -0 $hil 2>/dev/null || { cat "$out/hil.log"; exit 1; }
  sleep 0.2
done
sleep 0.5
.venv/bin/xcp-info -c "$out/pyxcp_conf.py" > "$out/xcp-info.txt" 2>&1
grep -E "'maxCto'|'maxDto'|'byteOrder'|^ASCII_TEXT|^FILENAME|^EPK" "$out/xcp-info.txt" | sed 's/^/   xcp-info: /'
(cd "$out/fetch" && ../../../../.venv/bin/xcp-fetch-a2l -c ../pyxcp_conf.py > ../fetch.log 2>&1)
if cmp -s "$out/fetch/eps_rack.a2l" out/demo/firmware/eps_rack.a2l; then
  echo "   xcp-fetch-a2l: $(wc -c < "$out/fetch/eps_rack.a2l") bytes, byte-identical to out/demo/firmware/eps_rack.a2l"
else
  echo "   xcp-fetch-a2l: the fetched A2L differs from out/demo/firmware/eps_rack.a2l" >&2
  exit 1
fi
