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
  [cmake]=cmake
)
# the Debian packages this script installs: the ones above, and
listed=(${need[@]} python3-venv)
SUDO=""
if [ "$(id -u)" != 0 ]; then SUDO="sudo"; fi
apt_install() {
  echo "[bootstrap] installing Debian packages: $*"
  if [ -n "$SUDO" ] && ! command -v sudo >/dev/null 2>&1; then
    echo "[bootstrap] not root and no sudo: install $* by hand" >&2
    return 0
  fi
  # another apt run (a second bootstrap, unattended upgrades) holds the lock: wait for it
  local wait=(-o DPkg::Lock::Timeout=300)
  $SUDO apt-get "${wait[@]}" update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get "${wait[@]}" install -y -qq --no-install-recommends "$@" >/dev/null
}
missing=()
for cmd in "${!need[@]}"; do
  command -v "$cmd" >/dev/null 2>&1 || missing+=(${need[$cmd]})
done
if ! python3 -c 'import venv, ensurepip' >/dev/null 2>&1; then missing+=(python3-venv); fi
if [ ${#missing[@]} -gt 0 ]; then apt_install "${missing[@]}"; fi

# clang's sanitizer runtime (annfw verify --sanitize, the sanitized tests) has no command to
# look for: libclang-rt-N-dev, N clang's major version.  scripts/sanitizer_check.sh builds and
# runs a -fsanitize=address,undefined program and checks that the runtime it links comes from
# a package of this list (a machine where it was installed by hand fails here, naming it).
if command -v clang >/dev/null 2>&1; then
  clang_major="$(clang --version | sed -n 's/.*clang version \([0-9][0-9]*\)\..*/\1/p' | head -1)"
  # ANNFW_SANITIZER_PKG: another name for it (a distribution that packages it differently)
  sanitizer_pkg="${ANNFW_SANITIZER_PKG:-libclang-rt-${clang_major}-dev}"
  listed+=("$sanitizer_pkg")
  rc=0; msg="$(bash scripts/sanitizer_check.sh "${listed[@]}" 2>&1)" || rc=$?
  if [ "$rc" = 3 ]; then
    apt_install "$sanitizer_pkg" || echo "[bootstrap] installing $sanitizer_pkg failed" >&2
    rc=0; msg="$(bash scripts/sanitizer_check.sh "${listed[@]}" 2>&1)" || rc=$?
  fi
  if [ "$rc" != 0 ]; then
    echo "$msg" >&2
    echo "[bootstrap] clang cannot build sanitized programs from this script's packages alone" \
         "(${listed[*]}): see above" >&2
    exit 1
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
  .venv/bin/python -m pip install -q -e ".[test,plot,import,xcp]"
  touch "$stamp"
fi
# benchmark-only dependency of benchmarks/emlearn_compare.py
.venv/bin/python -c 'import emlearn' >/dev/null 2>&1 || .venv/bin/python -m pip install -q emlearn
