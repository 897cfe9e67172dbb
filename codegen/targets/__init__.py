"""Build-and-run targets other than the host compiler (see docs/cortex-m.md).

``get_target(name)`` returns an object with the interface of
``annfw.codegen.verify.Target`` (``name``, ``build_runner``, ``run``), so
``annfw.codegen.verify.run_checks(..., target=get_target("qemu-m4"))`` runs the same
checks inside QEMU.
"""

from __future__ import annotations

from pathlib import Path

TARGET_NAMES = ("host", "qemu-m4", "qemu-m4-hard")


class QemuM4Target:
    """Cortex-M4 (mps2-an386) under qemu-system-arm; runners talk over semihosting stdio."""

    name = "qemu-m4"

    def __init__(self, float_abi: str = "soft", opt: str = "-O2", timeout: float = 600.0):
        self.name = "qemu-m4" if float_abi == "soft" else f"qemu-m4-{float_abi}"
        self.float_abi = float_abi
        self.opt = opt
        self.timeout = timeout

    def build_runner(self, sources: list[Path], include_dirs: list[Path], work: Path, exe_name: str) -> Path:
        from .qemu_m4 import build_elf

        return build_elf(sources, include_dirs, Path(work) / f"{exe_name}-m4", self.float_abi, self.opt,
                         name=exe_name)

    def run(self, exe: Path, stdin: bytes) -> bytes:
        from .qemu_m4 import run_elf

        return run_elf(exe, stdin, timeout=self.timeout)


def get_target(name: str = "host", **options):
    """The verify target called ``name``: "host", "qemu-m4" (soft-float ABI) or
    "qemu-m4-hard" (-mfloat-abi=hard; the blocks never use the FPU, so both must agree)."""
    if name in (None, "host"):
        from ..verify import HostTarget

        return HostTarget()
    if name == "qemu-m4":
        return QemuM4Target(**options)
    if name == "qemu-m4-hard":
        return QemuM4Target(**{"float_abi": "hard", **options})
    from annfw.errors import InputError

    raise InputError(None, "--target", f"expected one of {', '.join(TARGET_NAMES)}, got {name!r}")
