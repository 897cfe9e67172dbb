"""Exact guest instructions per call of a C function on the Cortex-M4, with unicorn.

QEMU's ``-icount`` with SysTick only resolves 40 instructions on mps2, so this
module runs the function itself in the unicorn emulator (QEMU's Thumb-2
translator as a library) on the very ELF built by :mod:`annfw.codegen.targets.qemu_m4`:
the ELF's loadable segments are mapped at their run addresses (``.data`` is
already initialised, ``.bss`` zeroed), a stack and a scratch heap are mapped
beside them, and the symbol is called with AAPCS arguments and a return address
at which emulation stops.  Every instruction issued between entry and return
is counted, callees (libgcc, libm) included.  An instruction inside an IT
block whose condition fails counts too: the M4 issues it as a NOP and it takes
its cycle.  Counts are instructions, not cycles: see docs/cortex-m.md.

    m = M4Machine(elf)
    state = m.alloc(64)                      # zeroed scratch memory
    x = m.alloc_bytes(struct.pack("<6h", *inputs))
    ret, n = m.call("mlp_step", state, x)    # return value (r0), instructions
    stats = count_calls(elf, "f", [(1, 2), (3, 4)])   # mean/max over inputs

Counting uses unicorn's basic-block hook and the Thumb-2 encoding length of
each instruction of the block (one Python call per block, not per
instruction).  ``exact=True`` uses the per-instruction hook instead: slower,
and it counts *executed* instructions, i.e. it leaves out IT-block
instructions whose condition failed; without IT blocks both agree (the tests
check that).
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Sequence

from annfw.errors import BuildError

SCRATCH_BASE = 0x30000000  # outside the mps2 map: return stub, scratch heap
SCRATCH_SIZE = 0x00100000
STACK_TOP = 0x30200000  # stack: [STACK_TOP - STACK_SIZE, STACK_TOP)
STACK_SIZE = 0x00100000
RETURN_ADDR = SCRATCH_BASE  # emulation stops when the callee returns here
PAGE = 0x1000
PUSH_SLACK = 256  # bytes a store may lie below SP before SP moves (PUSH, STMDB, VPUSH of up to 64 words)
CPACR = 0xE000ED88


# --- a small ELF32 little-endian reader (no pyelftools) --------------------------

@dataclass
class ElfImage:
    entry: int
    segments: list[tuple[int, bytes, int]]  # (vaddr, file bytes, memsz)
    symbols: dict[str, tuple[int, int, int]]  # name -> (value, size, st_info)
    load_copies: list[tuple[int, bytes]] = field(default_factory=list)  # (paddr, bytes) where paddr != vaddr


def read_elf(path: str | os.PathLike) -> ElfImage:
    data = Path(path).read_bytes()
    if data[:4] != b"\x7fELF" or data[4] != 1 or data[5] != 1:
        raise BuildError(f"{path}: not a 32-bit little-endian ELF")
    (e_type, e_machine, _v, e_entry, e_phoff, e_shoff, _flags, _ehsize, e_phentsize,
     e_phnum, e_shentsize, e_shnum, _shstrndx) = struct.unpack_from("<HHIIIIIHHHHHH", data, 16)
    if e_machine != 40:
        raise BuildError(f"{path}: not an ARM ELF (e_machine {e_machine})")
    segments = []
    copies = []
    for i in range(e_phnum):
        p_type, p_offset, p_vaddr, p_paddr, p_filesz, p_memsz, _fl, _al = struct.unpack_from(
            "<IIIIIIII", data, e_phoff + i * e_phentsize)
        if p_type == 1 and p_memsz:  # PT_LOAD
            segments.append((p_vaddr, data[p_offset:p_offset + p_filesz], p_memsz))
            if p_paddr != p_vaddr and p_filesz:  # .data's load image in flash
                copies.append((p_paddr, data[p_offset:p_offset + p_filesz]))
    sections = [struct.unpack_from("<IIIIIIIIII", data, e_shoff + i * e_shentsize) for i in range(e_shnum)]
    symbols: dict[str, tuple[int, int, int]] = {}
    for sh in sections:
        if sh[1] != 2:  # SHT_SYMTAB
            continue
        strtab = sections[sh[6]]
        str_off = strtab[4]
        for k in range(sh[5] // 16):
            st_name, st_value, st_size, st_info, _o, st_shndx = struct.unpack_from("<IIIBBH", data, sh[4] + 16 * k)
            if st_name == 0 or st_shndx == 0:
                continue
            end = data.index(b"\0", str_off + st_name)
            name = data[str_off + st_name:end].decode(errors="replace")
            # prefer global definitions over locals of the same name
            if name not in symbols or (st_info >> 4) == 1:
                symbols[name] = (st_value, st_size, st_info)
    return ElfImage(e_entry, segments, symbols, copies)


def thumb_instruction_count(code: bytes) -> int:
    """Number of Thumb-2 instructions in ``code`` (16- and 32-bit encodings)."""
    n = i = 0
    end = len(code) - 1
    while i < end:
        hw = code[i] | (code[i + 1] << 8)
        i += 4 if (hw >> 11) in (0x1D, 0x1E, 0x1F) else 2
        n += 1
    return n


def _runs(pages: list[int]):
    """Maximal runs [lo, hi) of consecutive page numbers."""
    start = prev = None
    for p in pages:
        if start is None:
            start = prev = p
        elif p == prev + 1:
            prev = p
        else:
            yield start, prev + 1
            start = prev = p
    if start is not None:
        yield start, prev + 1


# --- the machine -----------------------------------------------------------------

@dataclass
class CallStats:
    symbol: str
    counts: list[int] = field(default_factory=list)
    stack_max: int | None = None  # deepest stack use of a call in bytes (run_program only)
    blocks: dict | None = None    # run_program(profile=True): {(address, size): executions} over every call
    taken: dict | None = None     # ... and {(address, size): exits other than by falling through}

    @property
    def mean(self) -> float:
        return sum(self.counts) / len(self.counts) if self.counts else 0.0

    @property
    def max(self) -> int:
        return max(self.counts) if self.counts else 0

    @property
    def min(self) -> int:
        return min(self.counts) if self.counts else 0

    def as_dict(self) -> dict:
        d = {"instructions_mean": self.mean, "instructions_max": self.max,
             "instructions_min": self.min, "calls": len(self.counts)}
        if self.stack_max is not None:
            d["stack_bytes"] = self.stack_max
        return d


def _unicorn():
    try:
        import unicorn  # noqa: F401
        from unicorn import arm_const  # noqa: F401
    except ImportError as exc:  # pragma: no cover - depends on the venv
        raise BuildError("instruction counts need the unicorn package: pip install unicorn") from exc
    return unicorn


def unicorn_available() -> bool:
    try:
        import unicorn  # noqa: F401
    except ImportError:
        return False
    return True


class M4Machine:
    """A Cortex-M4 (unicorn) with an ELF loaded, for calling its functions.

    ``core`` (a target name or :class:`~annfw.codegen.targets.cores.Core`; default the core
    the ELF was built for, else the M4) selects unicorn's CPU model and the memory map."""

    def __init__(self, elf: str | os.PathLike, max_instructions: int = 10_000_000, core=None):
        uc_mod = _unicorn()
        from unicorn import arm_const as A

        from .qemu_m4 import core_of_elf

        self.core = core_of_elf(elf, core)
        self._A = A
        self.elf_path = Path(elf)
        self.image = read_elf(elf)
        self.max_instructions = max_instructions
        uc = uc_mod.Uc(uc_mod.UC_ARCH_ARM, uc_mod.UC_MODE_THUMB | uc_mod.UC_MODE_MCLASS)
        try:
            uc.ctl_set_cpu_model(getattr(A, self.core.unicorn_model))
        except Exception:  # pragma: no cover - older unicorn
            pass
        self.uc = uc
        # the board's memories (mps2-an386: code at 0, data/heap/stack at 0x20000000), then any
        # segment outside them; .data both at its run address and its load image
        regions = [tuple(r) for r in self.core.regions]
        for lo, hi in regions:
            uc.mem_map(lo, hi - lo)
        pages: set[int] = set()
        for vaddr, _payload, memsz in self.image.segments:
            for p in range(vaddr // PAGE, (vaddr + memsz + PAGE - 1) // PAGE):
                if not any(lo <= p * PAGE < hi for lo, hi in regions):
                    pages.add(p)
        for lo, hi in _runs(sorted(pages)):
            uc.mem_map(lo * PAGE, (hi - lo) * PAGE)
        for vaddr, payload, _memsz in self.image.segments:
            uc.mem_write(vaddr, payload)
        for paddr, payload in self.image.load_copies:
            uc.mem_write(paddr, payload)
        uc.mem_map(SCRATCH_BASE, SCRATCH_SIZE)
        uc.mem_map(STACK_TOP - STACK_SIZE, STACK_SIZE)
        # the return stub: "b ." (never executed: emulation stops at its address)
        uc.mem_write(RETURN_ADDR, b"\xfe\xe7")
        self._heap = SCRATCH_BASE + 0x100
        self._block_cache: dict[tuple[int, int], int] = {}
        self._count = 0
        self._exact = False
        self._hook = None
        self._enable_fpu()

    # memory
    def alloc(self, size: int, align: int = 8) -> int:
        """Zeroed scratch memory; returns its address."""
        addr = (self._heap + align - 1) & ~(align - 1)
        if addr + size > SCRATCH_BASE + SCRATCH_SIZE:
            raise BuildError("M4Machine: scratch memory exhausted")
        self._heap = addr + size
        self.uc.mem_write(addr, b"\0" * size)
        return addr

    def alloc_bytes(self, payload: bytes, align: int = 8) -> int:
        addr = self.alloc(len(payload), align)
        self.uc.mem_write(addr, payload)
        return addr

    def write(self, addr: int, payload: bytes) -> None:
        self.uc.mem_write(addr, payload)

    def read(self, addr: int, size: int) -> bytes:
        return bytes(self.uc.mem_read(addr, size))

    def symbol(self, name: str) -> int:
        try:
            return self.image.symbols[name][0]
        except KeyError as exc:
            raise BuildError(f"{self.elf_path.name}: no symbol {name!r}") from exc

    def symbol_size(self, name: str) -> int:
        return self.image.symbols[name][1]

    def _enable_fpu(self) -> None:
        """What Reset_Handler does: CP10/CP11 full access (harmless for soft float)."""
        try:
            self.uc.mem_map(CPACR & ~(PAGE - 1), PAGE)
        except Exception:
            pass
        try:
            self.uc.mem_write(CPACR, struct.pack("<I", 0xF << 20))
        except Exception:
            pass
        reg = getattr(self._A, "UC_ARM_REG_CPACR", None)
        if reg is not None:
            try:
                self.uc.reg_write(reg, self.uc.reg_read(reg) | (0xF << 20))
            except Exception:  # pragma: no cover
                pass

    # counting
    def _on_block(self, uc, address, size, _user):
        key = (address, size)
        n = self._block_cache.get(key)
        if n is None:
            n = thumb_instruction_count(bytes(uc.mem_read(address, size)))
            self._block_cache[key] = n
        self._count += n
        if self._count > self.max_instructions:
            uc.emu_stop()

    def _on_insn(self, uc, address, size, _user):
        self._count += 1
        if self._count > self.max_instructions:
            uc.emu_stop()

    def call(self, symbol: str | int, *args: int, exact: bool = False) -> tuple[int, int]:
        """Call ``symbol`` with integer/pointer ``args``; return (r0, instructions executed)."""
        import unicorn as uc_mod

        A = self._A
        uc = self.uc
        addr = self.symbol(symbol) if isinstance(symbol, str) else int(symbol)
        if self._hook is None or exact != self._exact:
            if self._hook is not None:
                uc.hook_del(self._hook)
            if exact:
                self._hook = uc.hook_add(uc_mod.UC_HOOK_CODE, self._on_insn)
            else:
                self._hook = uc.hook_add(uc_mod.UC_HOOK_BLOCK, self._on_block)
            self._exact = exact
        words = [int(a) & 0xFFFFFFFF for a in args]
        sp = STACK_TOP - 64
        stacked = words[4:]
        if stacked:
            sp -= 4 * len(stacked)
            sp &= ~7
            uc.mem_write(sp, struct.pack(f"<{len(stacked)}I", *stacked))
        regs = [A.UC_ARM_REG_R0, A.UC_ARM_REG_R1, A.UC_ARM_REG_R2, A.UC_ARM_REG_R3]
        for reg, w in zip(regs, words[:4]):
            uc.reg_write(reg, w)
        uc.reg_write(A.UC_ARM_REG_SP, sp)
        uc.reg_write(A.UC_ARM_REG_LR, RETURN_ADDR | 1)
        self._count = 0
        try:
            uc.emu_start(addr | 1, RETURN_ADDR)
        except uc_mod.UcError as exc:
            pc = uc.reg_read(A.UC_ARM_REG_PC)
            raise BuildError(f"{self.elf_path.name}: {symbol} faulted in unicorn at pc={pc:#x}: {exc}") from exc
        pc = uc.reg_read(A.UC_ARM_REG_PC)
        if pc & ~1 != RETURN_ADDR:
            raise BuildError(f"{self.elf_path.name}: {symbol} did not return within "
                             f"{self.max_instructions} instructions (pc={pc:#x})")
        return uc.reg_read(A.UC_ARM_REG_R0), self._count

    def reg(self, name: str) -> int:
        return self.uc.reg_read(getattr(self._A, f"UC_ARM_REG_{name.upper()}"))


def count_calls(
    elf: str | os.PathLike,
    symbol: str,
    inputs: Iterable[Sequence[int]] | None = None,
    *,
    setup: Callable[[M4Machine, int], Sequence[int]] | None = None,
    calls: int | None = None,
    exact: bool = False,
    machine: M4Machine | None = None,
) -> CallStats:
    """Instructions per call of ``symbol`` over recorded inputs: mean, max, every count.

    Either ``inputs`` (one argument tuple per call), or ``setup(machine, i)``
    called before call i to write the i-th record into memory and return the
    arguments (with ``calls`` the number of calls).  State kept in memory
    between calls (a closed loop) carries over: one machine serves all calls.
    """
    m = machine or M4Machine(elf)
    stats = CallStats(symbol)
    if setup is not None:
        if calls is None:
            raise BuildError("count_calls: setup needs calls")
        for i in range(calls):
            args = setup(m, i)
            stats.counts.append(m.call(symbol, *args, exact=exact)[1])
    else:
        for args in inputs or [()]:
            stats.counts.append(m.call(symbol, *args, exact=exact)[1])
    return stats


# --- whole programs: a runner from reset, semihosting stdio, per-call counts ---------

SYS_OPEN, SYS_CLOSE, SYS_WRITEC, SYS_WRITE0, SYS_WRITE, SYS_READ = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
SYS_ISTTY, SYS_FLEN, SYS_ERRNO, SYS_GET_CMDLINE, SYS_HEAPINFO = 0x09, 0x0C, 0x13, 0x15, 0x16
SYS_EXIT, SYS_EXIT_EXTENDED = 0x18, 0x20
ADP_STOPPED_APPLICATION_EXIT = 0x20026
_H_STDIN, _H_STDOUT, _H_STDERR = 1, 2, 3


@dataclass
class ProgramRun:
    stdout: bytes
    stderr: bytes
    exit_code: int
    instructions: int
    calls: dict[str, CallStats]


class _CallCounter:
    """Counts instructions per call of a set of functions while a whole program runs."""

    def __init__(self, machine: "M4Machine", functions: dict[int, str], profile: bool = False):
        self.m = machine
        self.profile = profile
        self.prev: tuple[int, int] | None = None
        self.entries = functions  # address (no Thumb bit) -> name
        self.stats = {name: CallStats(name) for name in functions.values()}
        if profile:
            for st in self.stats.values():
                st.blocks, st.taken = {}, {}
        self.total = 0
        self.active: str | None = None
        self.ret = 0
        self.sp = 0
        self.count = 0
        self.low = 0  # lowest stack address written during the active call

    def on_block(self, uc, address, size, _user):
        m = self.m
        key = (address, size)
        n = m._block_cache.get(key)
        if n is None:
            n = thumb_instruction_count(bytes(uc.mem_read(address, size)))
            m._block_cache[key] = n
        self.total += n
        if self.total > m.max_instructions:
            uc.emu_stop()
        if self.active is not None:
            st = self.stats[self.active]
            if self.profile and address != self.prev[0] + self.prev[1]:
                st.taken[self.prev] = st.taken.get(self.prev, 0) + 1
            if address == self.ret and uc.reg_read(m._A.UC_ARM_REG_SP) == self.sp:
                st.counts.append(self.count)
                st.stack_max = max(st.stack_max or 0, self.sp - self.low)
                self.active = None
            else:
                self.count += n
                if self.profile:
                    st.blocks[key] = st.blocks.get(key, 0) + 1
                    self.prev = key
                return
        name = self.entries.get(address)
        if name is not None:
            A = m._A
            self.active = name
            self.ret = uc.reg_read(A.UC_ARM_REG_LR) & ~1
            self.sp = uc.reg_read(A.UC_ARM_REG_SP)
            self.low = self.sp
            self.count = n
            if self.profile:
                st = self.stats[name]
                st.blocks[key] = st.blocks.get(key, 0) + 1
                self.prev = key

    def on_stack_write(self, uc, access, address, size, value, _user):
        # a write of the active call's stack: below the entry SP and at most PUSH_SLACK below the
        # current SP (a PUSH/STMDB writes before it moves SP); not a global below the stack
        if self.active is not None and address < self.low:
            if address >= uc.reg_read(self.m._A.UC_ARM_REG_SP) - PUSH_SLACK:
                self.low = address


def run_program(
    elf: str | os.PathLike,
    stdin_bytes: bytes = b"",
    count_functions: Iterable[str] = (),
    *,
    max_instructions: int = 2_000_000_000,
    core=None,
    profile: bool = False,
) -> ProgramRun:
    """Run an ELF built with the Cortex-M port from reset in unicorn, with semihosting stdio.

    The program's stdin is ``stdin_bytes``; what it writes to stdout and stderr
    is returned.  Every call of each function in ``count_functions`` is counted
    (instructions from entry to the return to its caller, callees included,
    and the deepest stack use, from the writes below the entry stack pointer; with ``profile``
    also every executed block and taken exit, for a cycle model: annfw.codegen.targets.cycles),
    so a verify runner or a closed-loop run gives the exact per-call cost of a
    block on all its recorded inputs.  Raises BuildError on a fault or a
    non-zero exit is reported in ``exit_code``.
    """
    import unicorn as uc_mod

    m = M4Machine(elf, max_instructions=max_instructions, core=core)
    A = m._A
    uc = m.uc
    funcs = {}
    for name in count_functions:
        funcs[m.symbol(name) & ~1] = name
    counter = _CallCounter(m, funcs, profile)
    uc.hook_add(uc_mod.UC_HOOK_BLOCK, counter.on_block)
    syms = m.image.symbols
    if "__stack_limit__" in syms and "_estack" in syms:  # stack depth per call: writes to the stack
        # from the heap's start, not the stack section's: a runner whose main() holds more than
        # STACK_SIZE (the M0's 2 KiB) runs its calls below __stack_limit__, in the unused heap
        lo = syms["__heap_start__"][0] if "__heap_start__" in syms else syms["__stack_limit__"][0]
        uc.hook_add(uc_mod.UC_HOOK_MEM_WRITE, counter.on_stack_write, begin=lo, end=syms["_estack"][0] - 1)
    stdin = memoryview(stdin_bytes)
    pos = [0]
    out = bytearray()
    err = bytearray()
    handles: dict[int, str] = {}
    exit_code = [None]
    cmdline = b"annfw annfw-stdin=@stdin annfw-stdout=@stdout"

    def word(addr, k):
        return struct.unpack_from("<I", uc.mem_read(addr + 4 * k, 4))[0]

    def cstring(addr, limit=4096):
        data = bytes(uc.mem_read(addr, limit))
        return data[:data.index(b"\0")] if b"\0" in data else data

    def semihost(op: int, arg: int) -> int:
        if op == SYS_OPEN:
            name = bytes(uc.mem_read(word(arg, 0), word(arg, 2))).decode(errors="replace")
            mode = word(arg, 1)
            if name == "@stdin" or (name == ":tt" and mode < 4):
                h = _H_STDIN
            elif name == "@stdout" or (name == ":tt" and mode < 8):
                h = _H_STDOUT
            elif name == ":tt":
                h = _H_STDERR
            else:
                return 0xFFFFFFFF
            handles[h] = name
            return h
        if op == SYS_WRITE:
            h, buf, n = word(arg, 0), word(arg, 1), word(arg, 2)
            data = bytes(uc.mem_read(buf, n))
            (out if h == _H_STDOUT else err).extend(data)
            return 0
        if op == SYS_READ:
            h, buf, n = word(arg, 0), word(arg, 1), word(arg, 2)
            if h != _H_STDIN:
                return n
            chunk = stdin[pos[0]:pos[0] + n]
            pos[0] += len(chunk)
            uc.mem_write(buf, bytes(chunk))
            return n - len(chunk)
        if op == SYS_WRITE0:
            err.extend(cstring(arg))
            return 0
        if op == SYS_WRITEC:
            err.extend(bytes(uc.mem_read(arg, 1)))
            return 0
        if op == SYS_GET_CMDLINE:
            buf, n = word(arg, 0), word(arg, 1)
            text = cmdline[: max(0, n - 1)] + b"\0"
            uc.mem_write(buf, text)
            uc.mem_write(arg + 4, struct.pack("<I", len(text) - 1))
            return 0
        if op in (SYS_CLOSE, SYS_ERRNO):
            return 0
        if op == SYS_ISTTY:
            return 1 if handles.get(word(arg, 0)) == ":tt" else 0
        if op == SYS_FLEN:
            return 0xFFFFFFFF
        if op == SYS_EXIT_EXTENDED:
            exit_code[0] = word(arg, 1) if word(arg, 0) == ADP_STOPPED_APPLICATION_EXIT else 1
            uc.emu_stop()
            return 0
        if op == SYS_EXIT:
            exit_code[0] = 0 if arg == ADP_STOPPED_APPLICATION_EXIT else 1
            uc.emu_stop()
            return 0
        raise BuildError(f"{m.elf_path.name}: semihosting call {op:#x} not supported in unicorn")

    fault = []

    def on_intr(uc_, intno, _user):
        pc = uc_.reg_read(A.UC_ARM_REG_PC)
        hw = struct.unpack("<H", uc_.mem_read(pc & ~1, 2))[0]
        if hw == 0xBEAB:  # bkpt 0xab
            try:
                r0 = semihost(uc_.reg_read(A.UC_ARM_REG_R0), uc_.reg_read(A.UC_ARM_REG_R1))
            except BuildError as exc:
                fault.append(str(exc))
                uc_.emu_stop()
                return
            uc_.reg_write(A.UC_ARM_REG_R0, r0 & 0xFFFFFFFF)
            uc_.reg_write(A.UC_ARM_REG_PC, (pc + 2) | 1)
        else:
            fault.append(f"exception {intno} at pc={pc:#x}")
            uc_.emu_stop()

    uc.hook_add(uc_mod.UC_HOOK_INTR, on_intr)
    sp0, reset = struct.unpack("<II", uc.mem_read(m.core.vector_base, 8))
    uc.reg_write(A.UC_ARM_REG_SP, sp0)
    try:
        uc.emu_start(reset | 1, 0xFFFFFFFF)
    except uc_mod.UcError as exc:
        pc = uc.reg_read(A.UC_ARM_REG_PC)
        raise BuildError(f"{m.elf_path.name}: fault in unicorn at pc={pc:#x}: {exc}") from exc
    if fault:
        raise BuildError(f"{m.elf_path.name}: {fault[0]}")
    if exit_code[0] is None:
        raise BuildError(f"{m.elf_path.name}: did not exit within {max_instructions} instructions")
    return ProgramRun(bytes(out), bytes(err), exit_code[0], counter.total, counter.stats)
