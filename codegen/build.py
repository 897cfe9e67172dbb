"""Building C with the host compiler, and running test runners."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

from annfw.errors import BuildError

STRICT_FLAGS = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wshadow"]


def host_cc() -> str:
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if not cc:
        raise BuildError("no host C compiler found (install gcc, or set CC)")
    return cc


def compile_exe(sources: list[Path], include_dirs: list[Path], out: Path, cc: str | None = None,
                extra_flags: list[str] | None = None, werror: bool = False) -> Path:
    """Compile and link ``sources`` into ``out``.  Raises BuildError with the compiler's output."""
    cc = cc or host_cc()
    cmd = [cc, *STRICT_FLAGS, *(["-Werror"] if werror else []), "-O2",
           *[f"-I{d}" for d in include_dirs], *map(str, sources), "-o", str(out), *(extra_flags or [])]
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise BuildError(f"cannot run {cc}: {exc}") from None
    if res.returncode != 0:
        raise BuildError(f"C build failed ({' '.join(cmd)}):\n{res.stderr.strip()}")
    if res.stderr.strip():
        print(res.stderr.strip(), file=__import__("sys").stderr)
    return out


def run_exe(exe: Path, stdin: bytes, timeout: float = 600.0) -> bytes:
    """Run a test runner with binary stdin; return its stdout.  Raises BuildError if it fails."""
    try:
        res = subprocess.run([str(exe)], input=stdin, capture_output=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        raise BuildError(f"runner {exe.name} timed out after {timeout:.0f} s") from None
    except OSError as exc:
        raise BuildError(f"cannot run {exe}: {exc}") from None
    if res.returncode != 0:
        raise BuildError(f"runner {exe.name} failed with exit code {res.returncode}: "
                         f"{res.stderr.decode(errors='replace').strip()}")
    return res.stdout
