#!/usr/bin/env bash
# Run the annfw test suite (installs what is missing first).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$here/scripts/bootstrap.sh"
cd "$here"
exec .venv/bin/python -m pytest -n 2 "$@"
