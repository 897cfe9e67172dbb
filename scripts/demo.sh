#!/usr/bin/env bash
# The main job on the shipped defaults (installs what is missing first):
# generate the shipped model's C, prove it bit-exact over 10^6 vectors.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$here/scripts/bootstrap.sh"
cd "$here"
annfw=.venv/bin/annfw
out=out/demo
mkdir -p "$out"

echo "== 1. generate C for the shipped identifier (models/eps_identifier_5-5-1.json)"
$annfw generate models/eps_identifier_5-5-1.json -o "$out/eps_identifier"

echo "== 2. verify it bit-exact against the Python reference (10^6 vectors)"
$annfw verify models/eps_identifier_5-5-1.json --source "$out/eps_identifier" --vectors 1000000

echo "== done: sources in $out"
