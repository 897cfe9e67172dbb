#!/usr/bin/env bash
# Install what annfw needs on a fresh Debian/Ubuntu machine: Debian packages, a venv, pip packages.
# Idempotent: a second run only checks.  Sourced or executed; leaves .venv ready.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"

# Debian packages: command -> package
declare -A need=(
  [gcc]=gcc
  [clang]=clang
  [arm-none-eabi-gcc]="gcc-arm-none-eabi libnewlib-arm-none-eabi"
  [qemu-system-arm]=qemu-system-arm
)
missing=()
for cmd in "${!need[@]}"; do
  command -v "$cmd" >/dev/null 2>&1 || missing+=(${need[$cmd]})
done
if ! python3 -c 'import venv, ensurepip' >/dev/null 2>&1; then missing+=(python3-venv); fi
if [ ${#missing[@]} -gt 0 ]; then
  echo "[bootstrap] installing Debian packages: ${missing[*]}"
  SUDO=""
  if [ "$(id -u)" != 0 ]; then SUDO="sudo"; fi
  if [ -n "$SUDO" ] && ! command -v sudo >/dev/null 2>&1; then
    echo "[bootstrap] not root and no sudo: install ${missing[*]} by hand" >&2
  else
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
  fi
fi

# Python venv with the project installed in editable mode
if [ ! -x .venv/bin/python ]; then
  echo "[bootstrap] creating .venv"
  python3 -m venv .venv
fi
stamp=.venv/.annfw-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  echo "[bootstrap] installing pip packages"
  .venv/bin/python -m pip install -q --upgrade pip >/dev/null
  .venv/bin/python -m pip install -q -e ".[test,plot]"
  touch "$stamp"
fi
# benchmark-only dependency of benchmarks/emlearn_compare.py
.venv/bin/python -c 'import emlearn' >/dev/null 2>&1 || .venv/bin/python -m pip install -q emlearn
