"""Build-and-run targets other than the host compiler (see docs/cortex-m.md).

``get_target(name)`` returns an object with the interface of
``annfw.codegen.verify.Target`` (``name``, ``build_runner``, ``run``), so
``annfw.codegen.verify.run_checks(..., target=get_target("qemu-m4"))`` runs the same
checks inside QEMU.
"""

from __future__ import annotations

from pathlib import Path

from .cores import CORE_TARGETS, CORES, core_of

TARGET_NAMES = ("host", "qemu-m4", "qemu-m4-hard", "qemu-m0", "qemu-m3", "qemu-m7", "qemu-m33")
QEMU_TARGETS = ("qemu-m0", "qemu-m3", "qemu-m4", "qemu-m7", "qemu-m33")   # one per core (cores.CORES)


class QemuM4Target:
    """A Cortex-M core under qemu-system-arm (default the M4 on mps2-an386; ``core`` names
    another of :data:`annfw.codegen.targets.cores.CORES`); runners talk over semihosting."""

    name = "qemu-m4"

    def __init__(self, float_abi: str = "soft", opt: str = "-O2", timeout: float = 600.0,
                 core: str = "qemu-m4"):
        self.core = core_of(core)
        self.name = self.core.target if float_abi == "soft" else f"{self.core.target}-{float_abi}"
        self.float_abi = float_abi
        self.opt = opt
        self.timeout = timeout

    def build_runner(self, sources: list[Path], include_dirs: list[Path], work: Path, exe_name: str) -> Path:
        from .qemu_m4 import build_elf

        suffix = "m4" if self.core.target == "qemu-m4" else self.core.target[len("qemu-"):]
        return build_elf(sources, include_dirs, Path(work) / f"{exe_name}-{suffix}", self.float_abi, self.opt,
                         name=exe_name, core=self.core)

    def run(self, exe: Path, stdin: bytes) -> bytes:
        from .qemu_m4 import run_elf

        return run_elf(exe, stdin, timeout=self.timeout, core=self.core)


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
    so both must agree), or another core: "qemu-m0", "qemu-m3", "qemu-m7", "qemu-m33" (soft float).  The host targets check ``$CC`` here, before any work (exit 2)."""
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
    if name in CORES:   # qemu-m0, qemu-m3, qemu-m7, qemu-m33 (docs/cortex-m.md, "Five cores")
        return QemuM4Target(**{"core": name, **options})
    from annfw.errors import InputError

    raise InputError(None, "--target", f"expected one of {', '.join(TARGET_NAMES)}, got {name!r}")
