"""A per-instruction Cortex-M4 cycle model applied to the blocks unicorn executed.

Zero-wait memory, no flash wait states (Cortex-M4 TRM timings): 1 cycle per instruction, except
a single LDR/STR 2 (1 when it follows another single load/store: N in a row take N + 1),
LDRD/STRD 3, LDM/STM/PUSH/POP and VLDM/VSTM/VPUSH/VPOP 1 + N (N words), VLDR/VSTR 2, the
VMLA/VMLS/VFMA family 3, VDIV/VSQRT 14, SDIV/UDIV 12 (worst case), and P_REFILL = 2 pipeline
refill cycles for every taken branch (a block left other than by falling through).  IT counts 1;
conditional instructions skipped inside an IT block count their full cost.  An estimate of the
mix, not a measurement: on a chip, DWT->CYCCNT decides.  (Used by ``annfw bench`` and
benchmarks/side_by_side.py; the M0's own timings differ: its figures are the same model.)
"""

from __future__ import annotations

import bisect
import re
import subprocess
from pathlib import Path

P_REFILL = 2
_LS_SINGLE = re.compile(r"^(ldr|str)(b|h|sb|sh|ex|exb|exh|t|bt|ht|sbt|sht)?$")
_COND = ("eq", "ne", "cs", "cc", "mi", "pl", "vs", "vc", "hi", "ls", "ge", "lt", "gt", "le", "al", "hs", "lo")


def _nregs(ops: str) -> int:
    m = re.search(r"\{([^}]*)\}", ops)
    if not m:
        return 1
    n = 0
    for part in m.group(1).split(","):
        part = part.strip()
        if "-" in part:
            a, b = part.split("-")
            n += int(b.strip()[1:]) - int(a.strip()[1:]) + 1
        elif part:
            n += 1
    if re.search(r"\bd\d", m.group(1)):
        n *= 2
    return n


def disassemble(elf: str | Path, objdump: str = "arm-none-eabi-objdump") -> dict[int, tuple[str, str]]:
    """{address: (mnemonic, operands)} of every instruction of the ELF."""
    txt = subprocess.run([objdump, "-d", "--no-show-raw-insn", str(elf)],
                         capture_output=True, text=True, check=True).stdout
    insns = {}
    for line in txt.splitlines():
        m = re.match(r"^\s*([0-9a-f]+):\s+([a-z][a-z0-9.]*)\s*(.*)$", line)
        if m and not m.group(2).startswith("."):
            insns[int(m.group(1), 16)] = (m.group(2), m.group(3))
    return insns


def insn_cycles(mn: str, ops: str, prev_ls: bool) -> tuple[int, bool]:
    """(cycles, is a single load/store) of one instruction, not counting a taken branch."""
    base = mn.split(".")[0]
    if base.startswith("v"):
        if base.startswith(("vldm", "vstm", "vpush", "vpop")):
            return 1 + _nregs(ops), False
        if base.startswith(("vldr", "vstr")):
            return 2, False
        if base.startswith(("vmla", "vmls", "vnmla", "vnmls", "vfma", "vfms", "vfnma", "vfnms")):
            return 3, False
        if base.startswith(("vdiv", "vsqrt")):
            return 14, False
        return 1, False
    if base[-2:] in _COND and len(base) > 2 and base[:-2] in ("b", "bx", "ldr", "str", "mov", "pop", "add"):
        base = base[:-2]
    if base.startswith(("ldm", "stm", "push", "pop")):
        return 1 + _nregs(ops), False
    if base in ("ldrd", "strd"):
        return 3, False
    if base in ("sdiv", "udiv"):
        return 12, False
    if _LS_SINGLE.match(base):
        return (1 if prev_ls else 2), True
    return 1, False


class BlockCycles:
    """Cycles of an executed block (address, size) of one ELF, from its disassembly."""

    def __init__(self, elf: str | Path, objdump: str = "arm-none-eabi-objdump"):
        self.insns = disassemble(elf, objdump)
        self.addrs = sorted(self.insns)
        self._cache: dict[tuple[int, int], tuple[int, int]] = {}

    def block(self, key: tuple[int, int]) -> tuple[int, int]:
        """(instructions, cycles without taken-branch refills) of the block."""
        got = self._cache.get(key)
        if got is None:
            addr, size = key
            i = bisect.bisect_left(self.addrs, addr)
            n = cyc = 0
            prev_ls = False
            while i < len(self.addrs) and self.addrs[i] < addr + size:
                c, prev_ls = insn_cycles(*self.insns[self.addrs[i]], prev_ls)
                cyc += c
                n += 1
                i += 1
            got = self._cache[key] = (n, cyc)
        return got
