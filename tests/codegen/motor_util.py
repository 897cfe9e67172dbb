"""Shared helpers of the encoder / six_step / hall tests: render, patch, verify, strict builds."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from annfw.codegen.render import write_sources
from annfw.codegen.verify import run_checks

STRICT = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wshadow", "-Werror", "-O2"]
# float / libm symbols that integer-only code must never pull in
FLOAT_SYMS = re.compile(r"__aeabi_(f|d|[ui]2[fd]|[fd]2)|__(add|sub|mul|div)[sd]f3|__float|__fix|"
                        r"\b(sqrt|sin|cos|tan|exp|log|pow|floor|ceil|fabs|tanh)f?\b")


def write(tmp: Path, files: dict) -> Path:
    write_sources(tmp, files, {}, [])
    return tmp


def patch(src: Path, fname: str, old: str, new: str, count: int = 1) -> None:
    p = src / fname
    t = p.read_text()
    assert old in t, f"{old!r} not in {fname}"
    p.write_text(t.replace(old, new, count))


def verify(src: Path, checks: list, n: int, seed: int = 3) -> dict:
    return run_checks(checks, src, n, seed)


def verify_on(src: Path, checks: list, n: int, target, seed: int = 3) -> dict:
    return run_checks(checks, src, n, seed, target=target)


def strict_compile(src: Path, sources: list[str], tmp: Path) -> None:
    for cc in ("gcc", "clang"):
        if shutil.which(cc) is None:
            continue
        r = subprocess.run([cc, *STRICT, "-c", *[str(src / s) for s in sources]], cwd=tmp,
                           capture_output=True, text=True)
        assert r.returncode == 0 and not r.stderr.strip(), f"{cc}:\n{r.stderr}"


def m0_undefined(src: Path, sources: list[str], tmp: Path) -> set[str]:
    """Compile for Cortex-M0 soft-float with the strict flags; return the undefined symbols."""
    if shutil.which("arm-none-eabi-gcc") is None:
        pytest.skip("arm-none-eabi-gcc not installed")
    objs = []
    for s in sources:
        o = tmp / (Path(s).stem + ".m0.o")
        r = subprocess.run(["arm-none-eabi-gcc", *STRICT, "-mcpu=cortex-m0", "-mthumb", "-mfloat-abi=soft",
                            "-c", str(src / s), "-o", str(o)], capture_output=True, text=True)
        assert r.returncode == 0 and not r.stderr.strip(), r.stderr
        objs.append(str(o))
    r = subprocess.run(["arm-none-eabi-nm", "-u", *objs], capture_output=True, text=True, check=True)
    return {ln.split()[-1] for ln in r.stdout.splitlines() if ln.strip() and not ln.endswith(":")}


def strip_comments(text: str) -> str:
    """C text without its comments (to look for forbidden words in code only)."""
    return re.sub(r"/\*.*?\*/|//[^\n]*", "", text, flags=re.S)


class SanitizedHostTarget:
    """Host target that builds runners with UBSan (every signed overflow, bad shift, ... aborts)."""

    name = "host-ubsan"

    def build_runner(self, sources, include_dirs, work, exe_name):
        from annfw.codegen import build
        return build.compile_exe(sources, include_dirs, Path(work) / exe_name,
                                 extra_flags=["-fsanitize=undefined", "-fno-sanitize-recover=all"])

    def run(self, exe, stdin):
        from annfw.codegen import build
        return build.run_exe(exe, stdin)


def ubsan_available(tmp: Path) -> bool:
    from annfw.codegen import build
    c = tmp / "ubsan_probe.c"
    c.write_text("int main(void) { return 0; }\n")
    try:
        r = subprocess.run([build.host_cc(), "-fsanitize=undefined", str(c), "-o", str(tmp / "ubsan_probe")],
                           capture_output=True)
    except Exception:
        return False
    return r.returncode == 0
