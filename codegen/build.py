"""Building C with the host compiler, and running test runners.

The host compiler is ``$CC`` when set (a name on ``PATH`` or a path), else
``cc``, ``gcc`` or ``clang``.  ``sanitize=True`` builds with AddressSanitizer
and UndefinedBehaviorSanitizer (:data:`SANITIZE_FLAGS`; ``annfw verify
--sanitize``, ``annfw hil --sim --sanitize``, docs/sanitizers.md): every
out-of-bounds access, use after free, leak, signed overflow, bad shift or
misaligned access aborts the runner with a report, which :func:`run_exe`
turns into a BuildError (exit 3).  Without ``$CC`` it prefers clang (the
bootstrap installs its runtime, libclang-rt-N-dev), then gcc.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

from annfw.errors import BuildError, InputError

STRICT_FLAGS = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wshadow"]
# replaces -O2: -O1 keeps the reports' stacks readable at about half the speed of -O2
SANITIZE_FLAGS = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer",
                  "-g", "-O1"]
# the runtime's options for a sanitized runner (the user's ASAN_OPTIONS / UBSAN_OPTIONS come after
# and win).  LeakSanitizer works here (it needs ptrace-like access to the process; checked in
# tests/codegen/test_sanitize.py), so leaks are reported too.
SANITIZER_ENV = {"ASAN_OPTIONS": "detect_leaks=1:halt_on_error=1:abort_on_error=0:exitcode=86",
                 "UBSAN_OPTIONS": "print_stacktrace=1:halt_on_error=1:exitcode=86"}
# what a sanitizer report starts with on stderr
_REPORT = re.compile(r"ERROR: (?:Address|Leak|UndefinedBehavior)Sanitizer|runtime error: ")


def host_cc(sanitize: bool = False) -> str:
    """The host C compiler: ``$CC`` if set (it must name an executable: InputError, exit 2,
    otherwise), else the first of cc, gcc, clang (clang, gcc when ``sanitize``)."""
    env = os.environ.get("CC", "").strip()
    if env:
        cc = shutil.which(env)
        if not cc:
            raise InputError(None, "CC", f"expected a C compiler, a name on PATH or a path: CC={env!r} names "
                                         "no executable (unset CC to use cc, gcc or clang)")
        return cc
    names = ("clang", "gcc", "cc") if sanitize else ("cc", "gcc", "clang")
    cc = next((c for c in map(shutil.which, names) if c), None)
    if not cc:
        raise BuildError("no host C compiler found (install gcc or clang, or set CC)")
    return cc


def sanitizer_env() -> dict[str, str]:
    """The environment of a sanitized runner: :data:`SANITIZER_ENV`, then the user's options."""
    env = dict(os.environ)
    for k, v in SANITIZER_ENV.items():
        env[k] = f"{v}:{env[k]}" if env.get(k) else v
    return env


def build_hint(stderr: str, sanitize: bool) -> str:
    if sanitize and re.search(r"libclang_rt|lib(?:a|ub)san|-fsanitize", stderr):
        return ("\n(the sanitizer runtime is missing: scripts/bootstrap.sh installs clang's, "
                "libclang-rt-N-dev; gcc's comes with libasan and libubsan)")
    return ""


def compile_exe(sources: list[Path], include_dirs: list[Path], out: Path, cc: str | None = None,
                extra_flags: list[str] | None = None, werror: bool = False, sanitize: bool = False) -> Path:
    """Compile and link ``sources`` into ``out``.  Raises BuildError with the compiler's output.
    ``sanitize``: with :data:`SANITIZE_FLAGS` instead of -O2."""
    cc = cc or host_cc(sanitize)
    opt = SANITIZE_FLAGS if sanitize else ["-O2"]
    cmd = [cc, *STRICT_FLAGS, *(["-Werror"] if werror else []), *opt,
           *[f"-I{d}" for d in include_dirs], *map(str, sources), "-o", str(out), *(extra_flags or [])]
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise BuildError(f"cannot run {cc}: {exc}") from None
    if res.returncode != 0:
        raise BuildError(f"C build failed ({' '.join(cmd)}):\n{res.stderr.strip()}"
                         + build_hint(res.stderr, sanitize))
    if res.stderr.strip():
        print(res.stderr.strip(), file=sys.stderr)
    return out


def sanitizer_report(stderr: str) -> str | None:
    """The sanitizer report in a runner's stderr (from its first line), or None."""
    m = _REPORT.search(stderr)
    if not m:
        return None
    start = stderr.rfind("\n", 0, m.start()) + 1
    return stderr[start:].strip()


def run_exe(exe: Path, stdin: bytes, timeout: float = 600.0, sanitize: bool = False) -> bytes:
    """Run a test runner with binary stdin; return its stdout.  Raises BuildError if it fails,
    or if it printed a sanitizer report (``sanitize``: with :func:`sanitizer_env`)."""
    try:
        res = subprocess.run([str(exe)], input=stdin, capture_output=True, timeout=timeout,
                             env=sanitizer_env() if sanitize else None)
    except subprocess.TimeoutExpired:
        raise BuildError(f"runner {exe.name} timed out after {timeout:.0f} s") from None
    except OSError as exc:
        raise BuildError(f"cannot run {exe}: {exc}") from None
    err = res.stderr.decode(errors="replace")
    report = sanitizer_report(err)
    if report is not None:
        raise BuildError(f"runner {exe.name}: sanitizer report (exit code {res.returncode}):\n{report[:6000]}")
    if res.returncode != 0:
        raise BuildError(f"runner {exe.name} failed with exit code {res.returncode}: {err.strip()}")
    return res.stdout
