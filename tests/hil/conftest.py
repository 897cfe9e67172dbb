"""Shared fixtures for the HIL tests: the compiled C test target."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
LINK_DIR = ROOT / "firmware_templates" / "link"
C_DIR = Path(__file__).resolve().parent / "c"
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wshadow", "-Werror"]


def build_target(out_dir: Path, cc: str = "gcc", extra: list[str] | None = None) -> Path:
    """Compile tests/hil/c/test_target.c with the link layer; returns the binary."""
    exe = out_dir / f"test_target_{cc}"
    cmd = [cc, *STRICT, "-O2", f"-I{LINK_DIR}", str(C_DIR / "test_target.c"),
           str(LINK_DIR / "annfw_link.c"), "-o", str(exe), *(extra or [])]
    subprocess.run(cmd, check=True, capture_output=True, text=True, timeout=120)
    return exe


@pytest.fixture(scope="session")
def c_target(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if shutil.which("gcc") is None:
        pytest.skip("gcc not installed")
    return build_target(tmp_path_factory.mktemp("hil_c"))
