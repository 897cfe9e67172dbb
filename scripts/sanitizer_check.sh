#!/usr/bin/env bash
# Can clang build and run a program with AddressSanitizer and UBSan, and does its
# sanitizer runtime come from a Debian package the bootstrap installs?
#
#   bash scripts/sanitizer_check.sh PACKAGE...
#
# PACKAGE...: the Debian packages scripts/bootstrap.sh installs (its list).
# Exit 0: a -fsanitize=address,undefined program builds and runs, and every runtime
#         file it links (clang -###) belongs to a listed package (dpkg -S), or to none.
# Exit 1: it builds and runs, but a runtime file comes from a package missing from the list
#         (a machine where the package was installed by hand): the message names it.
# Exit 3: it does not build or does not run: the message shows the compiler's error and
#         the runtime files clang looks for, and who provides them if dpkg knows.
# CC_SAN overrides the compiler (default clang).  Takes about a second.
set -uo pipefail
cc="${CC_SAN:-clang}"
flags=(-fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer -g -O1)
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
cat >"$tmp/t.c" <<'EOF'
#include <stdio.h>
#include <stdlib.h>
int main(int argc, char **argv) {
    int *a = malloc(4 * sizeof *a);
    if (!a) return 1;
    for (int i = 0; i < 4; i++) a[i] = i * argc;
    printf("%d\n", a[3] + (int)(argv[0] != 0));
    free(a);
    return 0;
}
EOF

# the runtime files the link uses (with clang: the libclang_rt archives on its link line)
runtime_files() {
  "$cc" "${flags[@]}" "$tmp/t.c" -o "$tmp/t" -### 2>&1 | tr ' ' '\n' | tr -d '"' \
    | grep -E '(clang_rt|libasan|libubsan)[^/]*$' | sort -u
}

# the Debian package owning a file, if any (the path as given, resolved, and with or without /usr)
owner() {
  local f="$1" p
  command -v dpkg >/dev/null 2>&1 || return 1
  for p in "$f" "$(readlink -f "$f" 2>/dev/null)" "${f#/usr}" "/usr$f"; do
    [ -n "$p" ] || continue
    dpkg -S "$p" 2>/dev/null | head -1 | cut -d: -f1 | grep . && return 0
  done
  return 1
}

if ! command -v "$cc" >/dev/null 2>&1; then
  echo "[sanitizer check] $cc not found" >&2
  exit 3
fi
if ! out="$("$cc" "${flags[@]}" "$tmp/t.c" -o "$tmp/t" 2>&1)" \
   || ! run="$(ASAN_OPTIONS=detect_leaks=1 "$tmp/t" 2>&1)"; then
  echo "[sanitizer check] $cc ${flags[*]} cannot build or run a program:" >&2
  echo "${out:-}${run:-}" | tail -5 | sed 's/^/    /' >&2
  while read -r f; do
    [ -n "$f" ] || continue
    if [ -e "$f" ]; then pkg="$(owner "$f" || echo "no Debian package")"; else pkg="absent"; fi
    echo "    runtime $f: $pkg" >&2
  done < <(runtime_files)
  echo "    (which package ships an absent file: apt-file search FILE, or packages.debian.org)" >&2
  exit 3
fi

listed=" $* "
declare -A unlisted=()
while read -r f; do
  [ -n "$f" ] || continue
  pkg="$(owner "$f")" || continue   # not from a Debian package (a clang built by hand): nothing to list
  case "$listed" in *" $pkg "*) ;; *) unlisted[$pkg]+=" $f" ;; esac
done < <(runtime_files)
for pkg in "${!unlisted[@]}"; do
  echo "[sanitizer check] $cc links the sanitizer runtime (${unlisted[$pkg]# }) from the Debian package" \
       "$pkg, which is missing from the bootstrap's list (scripts/bootstrap.sh): add $pkg there" >&2
done
[ ${#unlisted[@]} -eq 0 ]
