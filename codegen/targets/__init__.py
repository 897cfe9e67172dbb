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


class SanitizedHostTarget:
    """The host compiler with AddressSanitizer and UBSan (``annfw verify --sanitize``,
    docs/sanitizers.md): a report from a runner is a BuildError (exit 3)."""

    name = "host-sanitized"

    def __init__(self, cc: str | None = None):
        from .. import build

        self.cc = cc or build.host_cc(sanitize=True)

    def build_runner(self, sources: list[Path], include_dirs: list[Path], work: Path, exe_name: str) -> Path:
        from .. import build

        return build.compile_exe(sources, include_dirs, Path(work) / exe_name, cc=self.cc, sanitize=True)

    def run(self, exe: Path, stdin: bytes) -> bytes:
        from .. import build

        return build.run_exe(exe, stdin, sanitize=True)


def sanitized(name: str | None) -> str:
    """The target name of ``--sanitize`` with ``--target name``: the sanitizers run on the host
    only (InputError, exit 2, for a QEMU target)."""
    if name in (None, "host", SanitizedHostTarget.name):
        return SanitizedHostTarget.name
    from annfw.errors import InputError

    raise InputError(None, "--sanitize", f"builds the host C with AddressSanitizer and UBSan; not with --target "
                                         f"{name} (the sanitizers have no runtime on the Cortex-M4)")


def get_target(name: str = "host", **options):
    """The verify target called ``name``: "host", "host-sanitized" (:class:`SanitizedHostTarget`),
    "qemu-m4" (soft-float ABI) or "qemu-m4-hard" (-mfloat-abi=hard; the blocks never use the FPU,
    so both must agree).  The host targets check ``$CC`` here, before any work (exit 2)."""
    if name in (None, "host"):
        from .. import build
        from ..verify import HostTarget

        build.host_cc()
        return HostTarget()
    if name == SanitizedHostTarget.name:
        return SanitizedHostTarget(**options)
    if name == "qemu-m4":
        return QemuM4Target(**options)
    if name == "qemu-m4-hard":
        return QemuM4Target(**{"float_abi": "hard", **options})
    from annfw.errors import InputError

    raise InputError(None, "--target", f"expected one of {', '.join(TARGET_NAMES)}, got {name!r}")
