"""The five Cortex-M cores annfw builds for, each a port of its own (docs/cortex-m.md, "Five cores").

A :class:`Core` says everything the build, QEMU, unicorn and the size accounting need of
one core: the QEMU machine, the compiler's -mcpu (and FPU for the hard ABIs), the
port's linker script, start-up file (vector table), semihosting layer and UART driver,
the defines that point the shared drivers at that board's peripherals, and the memory
map that unicorn maps for ``annfw bench``.

================  ===========  ==============  =====================================  ==========
target            -mcpu        QEMU machine    code / data                            UART (hil)
================  ===========  ==============  =====================================  ==========
qemu-m0           cortex-m0    microbit        256 KiB flash @0 / 16 KiB SRAM @0x2000_0000  nRF51 UART
qemu-m3           cortex-m3    mps2-an385      4 MiB @0 / 4 MiB @0x2000_0000          CMSDK UART0
qemu-m4           cortex-m4    mps2-an386      4 MiB @0 / 4 MiB @0x2000_0000          CMSDK UART0
qemu-m7           cortex-m7    mps2-an500      4 MiB @0 / 4 MiB @0x2000_0000          CMSDK UART0
qemu-m33          cortex-m33   mps2-an505      4 MiB @0x1000_0000 / 4 MiB @0x3800_0000 (Secure)  CMSDK UART0 @0x5020_0000
================  ===========  ==============  =====================================  ==========

The M0 (ARMv6-M, no DSP, 16 KiB of SRAM) does not use newlib's stdio: its runners read
and write through ``semihost_raw.c`` (raw SYS_READ/SYS_WRITE, 1 KiB buffers), forced in
with ``-include annfw_raw_stdio.h``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from annfw.errors import InputError
from annfw.firmware_templates import TEMPLATE_DIR

PORTS_DIR = TEMPLATE_DIR / "ports"
PORT_DIR = PORTS_DIR / "cortex_m"


@dataclass(frozen=True)
class Core:
    target: str                       # "qemu-m3"
    cpu: str                          # -mcpu
    machine: str                      # qemu-system-arm -M
    linker_script: Path
    startup: Path
    semihost: Path                    # newlib system calls (semihost.c) or the raw layer
    uart: Path                        # UART driver of the board's UART0
    port: Path                        # port.h on this board (tick, link, idle, exit)
    regions: tuple[tuple[int, int], ...]   # ((flash origin, end), (ram origin, end)) for unicorn and sizes
    unicorn_model: str                # unicorn.arm_const name
    fpu: str | None = None            # -mfpu for softfp/hard, None: no FPU (soft only)
    defines: tuple[str, ...] = ()     # for every object of this core
    cflags: tuple[str, ...] = ()      # extra compiler flags (e.g. the forced stdio header)
    core_hz: int = 25_000_000
    uart_emulated: bool = True        # hil --sim --target: the link over UART0 in QEMU
    newlib_stdio: bool = True
    notes: dict = field(default_factory=dict)

    @property
    def flash(self) -> tuple[int, int]:
        return self.regions[0]

    @property
    def ram(self) -> tuple[int, int]:
        return self.regions[1]

    @property
    def vector_base(self) -> int:
        """Where the core fetches the vector table after reset (VTOR / VTOR_S)."""
        return self.regions[0][0]

    @property
    def float_abis(self) -> tuple[str, ...]:
        return ("soft", "softfp", "hard") if self.fpu else ("soft",)

    def cpu_flags(self) -> tuple[str, ...]:
        return (f"-mcpu={self.cpu}", "-mthumb")

    def port_sources(self) -> tuple[Path, ...]:
        """Linked into every ELF of this core: vector table + reset, the semihosting calls and the
        stdio layer on them."""
        return (self.startup, PORT_DIR / "semihost_calls.c", self.semihost)

    def firmware_sources(self) -> tuple[Path, ...]:
        """port.h on this board: the tick and the UART link (firmware, the 400 Hz loop, PIL)."""
        return (self.port, self.uart)


_MPS2 = ((0x00000000, 0x00400000), (0x20000000, 0x20400000))

CORES: dict[str, Core] = {
    "qemu-m0": Core(
        "qemu-m0", "cortex-m0", "microbit", PORT_DIR / "nrf51_microbit.ld", PORT_DIR / "startup_nrf51.c",
        PORT_DIR / "semihost_raw.c", PORT_DIR / "uart_nrf51.c", PORT_DIR / "port_cortex_m.c",
        ((0x00000000, 0x00040000), (0x20000000, 0x20004000)), "UC_CPU_ARM_CORTEX_M0",
        defines=("ANNFW_PORT_NRF51",),
        cflags=("-include", str(PORT_DIR / "annfw_raw_stdio.h")),
        core_hz=16_000_000, newlib_stdio=False),
    "qemu-m3": Core(
        "qemu-m3", "cortex-m3", "mps2-an385", PORT_DIR / "mps2_an386.ld", PORT_DIR / "startup.c",
        PORT_DIR / "semihost.c", PORT_DIR / "uart_cmsdk.c", PORT_DIR / "port_cortex_m.c",
        _MPS2, "UC_CPU_ARM_CORTEX_M3"),
    "qemu-m4": Core(
        "qemu-m4", "cortex-m4", "mps2-an386", PORT_DIR / "mps2_an386.ld", PORT_DIR / "startup.c",
        PORT_DIR / "semihost.c", PORT_DIR / "uart_cmsdk.c", PORT_DIR / "port_cortex_m.c",
        _MPS2, "UC_CPU_ARM_CORTEX_M4", fpu="fpv4-sp-d16"),
    "qemu-m7": Core(
        "qemu-m7", "cortex-m7", "mps2-an500", PORT_DIR / "mps2_an386.ld", PORT_DIR / "startup.c",
        PORT_DIR / "semihost.c", PORT_DIR / "uart_cmsdk.c", PORT_DIR / "port_cortex_m.c",
        _MPS2, "UC_CPU_ARM_CORTEX_M7", fpu="fpv5-d16"),
    "qemu-m33": Core(
        "qemu-m33", "cortex-m33", "mps2-an505", PORT_DIR / "mps2_an505.ld", PORT_DIR / "startup_an505.c",
        PORT_DIR / "semihost.c", PORT_DIR / "uart_cmsdk.c", PORT_DIR / "port_cortex_m.c",
        ((0x10000000, 0x10400000), (0x38000000, 0x38400000)), "UC_CPU_ARM_CORTEX_M33",
        fpu="fpv5-sp-d16",
        defines=("ANNFW_CMSDK_UART0_BASE=0x50200000u", "ANNFW_CMSDK_UART0_RX_IRQ=32u",
                 "ANNFW_CORE_HZ=20000000u"),
        core_hz=20_000_000),
}

CORE_TARGETS = tuple(CORES)


def core_of(target: str | None) -> Core:
    """The core of a target name: "qemu-m4-hard" is the M4; None is the M4 (the default)."""
    if target is None:
        return CORES["qemu-m4"]
    name = target
    for suffix in ("-hard", "-softfp"):
        if name.endswith(suffix):
            name = name[: -len(suffix)]
    try:
        return CORES[name]
    except KeyError:
        raise InputError(None, "--target", f"expected one of {', '.join(CORES)}, got {target!r}") from None
