"""Cortex-M4 target: build an ELF with arm-none-eabi-gcc, run it in QEMU (mps2-an386).

The port in ``firmware_templates/ports/cortex_m`` provides the startup code, the
linker script and newlib system calls on semihosting.  A runner written as a
plain ``int main(void)`` that reads records with ``fread(stdin)`` and writes
results with ``fwrite(stdout)`` builds unchanged for the host and for this
target: :func:`run_elf` hands the guest's stdin and stdout over as host files
(semihosting ``SYS_OPEN``/``SYS_READ``/``SYS_WRITE`` in 16 KiB blocks, named on
the semihosting command line), so reads end with a real end-of-file and a
block of 10^5 vectors costs a few hundred semihosting calls.  The guest's
stderr is the QEMU console (the host's stderr); the guest's exit status is
QEMU's (``SYS_EXIT_EXTENDED``); an unhandled exception exits with 128 + vector.

    elf = build_elf([runner_c, block_c], [include_dir], out_dir, float_abi="hard")
    out = run_elf(elf, stdin_bytes, timeout=120)
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

from annfw.errors import BuildError
from annfw.firmware_templates import TEMPLATE_DIR

from .cores import CORES, Core, core_of

TARGET = "qemu-m4"
CC = "arm-none-eabi-gcc"
QEMU = "qemu-system-arm"
MACHINE = "mps2-an386"

PORTS_DIR = TEMPLATE_DIR / "ports"
PORT_DIR = PORTS_DIR / "cortex_m"
LINKER_SCRIPT = PORT_DIR / "mps2_an386.ld"

STRICT_FLAGS = (
    "-std=c99",
    "-Wall",
    "-Wextra",
    "-Wpedantic",
    "-Wconversion",
    "-Wshadow",
    "-Werror",
)
CPU_FLAGS = ("-mcpu=cortex-m4", "-mthumb")
FLOAT_ABIS = ("soft", "softfp", "hard")
# Keep every function and object in its own section: the linker drops what is
# not used, and the map file gives the size of each object file's share.
SECTION_FLAGS = ("-ffunction-sections", "-fdata-sections")


def toolchain_available() -> bool:
    return shutil.which(CC) is not None


def qemu_available() -> bool:
    return shutil.which(QEMU) is not None


def missing_tools() -> list[str]:
    """Names of the tools this target needs and this machine lacks."""
    return [t for t in (CC, QEMU) if shutil.which(t) is None]


def _core(core: "Core | str | None") -> Core:
    return core if isinstance(core, Core) else core_of(core)


def float_flags(float_abi: str, core: "Core | str | None" = None) -> list[str]:
    c = _core(core)
    if float_abi not in c.float_abis:
        raise BuildError(f"float_abi must be one of {', '.join(c.float_abis)} on {c.target} ({c.cpu}), "
                         f"not {float_abi!r}")
    flags = [f"-mfloat-abi={float_abi}"]
    if float_abi != "soft":
        flags.append(f"-mfpu={c.fpu}")
    return flags


def compile_flags(float_abi: str = "soft", opt: str = "-O2", strict: bool = True,
                  core: "Core | str | None" = None) -> list[str]:
    """The compiler flags of every object of an ELF (without -I/-D) for ``core`` (default the M4)."""
    c = _core(core)
    flags = list(STRICT_FLAGS) if strict else ["-std=c99"]
    return flags + list(c.cpu_flags()) + float_flags(float_abi, c) + [opt, "-g"] + list(SECTION_FLAGS)


def core_of_elf(elf: str | os.PathLike, core: "Core | str | None" = None) -> Core:
    """The core an ELF was built for: ``core`` if given, else the ``NAME.target`` file
    :func:`build_elf` writes beside it, else the M4."""
    if core is not None:
        return _core(core)
    tag = Path(elf).with_suffix(".target")
    try:
        return core_of(tag.read_text().strip())
    except (OSError, Exception):
        return CORES["qemu-m4"]


def _run(cmd: Sequence[str], what: str, timeout: float = 120.0, cwd: Path | None = None):
    try:
        proc = subprocess.run(
            list(map(str, cmd)), capture_output=True, timeout=timeout, cwd=cwd
        )
    except FileNotFoundError as exc:
        raise BuildError(f"{what}: {cmd[0]} not found (install gcc-arm-none-eabi, "
                         f"libnewlib-arm-none-eabi, qemu-system-arm)") from exc
    except subprocess.TimeoutExpired as exc:
        raise BuildError(f"{what}: timed out after {timeout:g} s") from exc
    if proc.returncode != 0:
        msg = (proc.stderr or b"").decode(errors="replace").strip()
        raise BuildError(f"{what} failed (exit {proc.returncode}):\n{msg}\n$ {' '.join(map(str, cmd))}")
    return proc


def _object_names(sources: Sequence[Path]) -> list[str]:
    """One distinct .o name per source, keeping the stem where it is unique."""
    seen: dict[str, int] = {}
    names = []
    for src in sources:
        stem = src.stem
        k = seen.get(stem, 0)
        seen[stem] = k + 1
        names.append(f"{stem}.o" if k == 0 else f"{stem}_{k}.o")
    return names


def build_elf(
    sources: Iterable[str | os.PathLike],
    include_dirs: Iterable[str | os.PathLike] = (),
    out_dir: str | os.PathLike = "build/qemu-m4",
    float_abi: str = "soft",
    opt: str = "-O2",
    *,
    name: str | None = None,
    defines: Iterable[str] = (),
    extra_cflags: Iterable[str] = (),
    relaxed_sources: Iterable[str | os.PathLike] = (),
    with_port: bool = True,
    keep: Iterable[str] = (),
    core: "Core | str | None" = None,
) -> Path:
    """Compile and link ``sources`` (C files) into ``out_dir/<name>.elf`` for ``core``
    (a :class:`~annfw.codegen.targets.cores.Core` or a target name; default the M4).

    Every source, the port included, is compiled with :data:`STRICT_FLAGS`;
    ``relaxed_sources`` (third-party code such as emlearn's) are compiled with
    ``-std=c99`` and no warnings as errors.  Objects go to ``out_dir/obj``, the
    linker map to ``out_dir/<name>.map`` (see :func:`object_sizes`).
    ``defines`` are ``NAME`` or ``NAME=VALUE``.  ``keep`` names symbols that
    ``--gc-sections`` must keep although nothing calls them (functions that
    :mod:`annfw.codegen.targets.icount` calls directly).  Raises BuildError.
    """
    sources = [Path(s) for s in sources]
    relaxed = [Path(s) for s in relaxed_sources]
    if not sources and not relaxed:
        raise BuildError("build_elf: no sources")
    for src in sources + relaxed:
        if not src.is_file():
            raise BuildError(f"build_elf: no such source: {src}")
    if not toolchain_available():
        raise BuildError(f"build_elf: {CC} not found (install gcc-arm-none-eabi and libnewlib-arm-none-eabi)")
    out = Path(out_dir)
    obj_dir = out / "obj"
    obj_dir.mkdir(parents=True, exist_ok=True)
    if name is None:
        name = sources[0].stem if sources else relaxed[0].stem
    c = _core(core)
    port = list(c.port_sources()) if with_port else []
    all_sources = sources + port + relaxed
    includes = [f"-I{Path(d)}" for d in include_dirs] + [f"-I{PORT_DIR}", f"-I{PORTS_DIR}"]
    defs = [f"-D{d}" for d in (*c.defines, *defines)]
    extra = [*c.cflags, *extra_cflags]
    jobs = []
    for src, oname in zip(all_sources, _object_names(all_sources)):
        obj = obj_dir / oname
        flags = compile_flags(float_abi, opt, strict=src not in relaxed, core=c)
        jobs.append(([CC, *flags, *includes, *defs, *extra, "-c", src, "-o", obj], f"compile {src.name}"))
    objects = [Path(cmd[-1]) for cmd, _ in jobs]
    with ThreadPoolExecutor(max_workers=min(len(jobs), os.cpu_count() or 1)) as pool:
        for fut in [pool.submit(_run, cmd, what) for cmd, what in jobs]:
            fut.result()  # the first failure, in source order, raises BuildError
    elf = out / f"{name}.elf"
    map_file = out / f"{name}.map"
    link = [
        CC, *c.cpu_flags(), *float_flags(float_abi, c), opt,
        "-nostartfiles", "-T", c.linker_script,
        "-Wl,--gc-sections", f"-Wl,-Map={map_file}",
        *[f"-Wl,--undefined={k}" for k in keep],
        *objects, "-lm", "-o", elf,
    ]
    _run(link, f"link {elf.name}")
    elf.with_suffix(".target").write_text(c.target + "\n")   # run_elf / spawn_elf pick the machine from it
    return elf


def qemu_command(elf: Path, args: Sequence[str] = (), icount: bool = False,
                 serial: str = "none", core: "Core | str | None" = None,
                 serial1: str | None = None) -> list[str]:
    """The qemu-system-arm command line for ``elf`` with semihosting arguments ``args``.

    ``serial`` is QEMU's ``-serial`` for UART0, e.g. ``"tcp:127.0.0.1:5555,nodelay=on"``;
    ``serial1`` (None: none) the second ``-serial``, UART1 on the mps2 boards (XCP on SxI, docs/xcp.md).
    The machine is the core's (``core``, else the one ``elf`` was built for).
    """
    cmd = [
        QEMU, "-M", core_of_elf(elf, core).machine, "-nographic", "-monitor", "none", "-serial", serial,
        *(["-serial", serial1] if serial1 is not None else []),
        "-semihosting-config", "enable=on,target=native",
        "-kernel", str(elf),
    ]
    if icount:
        cmd += ["-icount", "shift=0"]
    if args:
        cmd += ["-append", " ".join(args)]
    return cmd


@dataclass
class RunResult:
    stdout: bytes
    stderr: bytes
    returncode: int


def run_elf_full(
    elf: str | os.PathLike,
    stdin_bytes: bytes = b"",
    timeout: float = 120.0,
    *,
    args: Sequence[str] = (),
    check: bool = True,
    serial: str = "none",
    core: "Core | str | None" = None,
) -> RunResult:
    """Run ``elf`` in QEMU with ``stdin_bytes`` as its stdin; see :func:`run_elf`."""
    elf = Path(elf)
    if not elf.is_file():
        raise BuildError(f"run_elf: no such ELF: {elf}")
    if not qemu_available():
        raise BuildError(f"run_elf: {QEMU} not found (install qemu-system-arm)")
    with tempfile.TemporaryDirectory(prefix="annfw-qemu-") as tmp:
        tmp_path = Path(tmp)
        if re.search(r"\s", str(tmp_path)):
            raise BuildError(f"run_elf: temporary directory has a space in its path: {tmp_path}")
        fin, fout = tmp_path / "stdin.bin", tmp_path / "stdout.bin"
        fin.write_bytes(stdin_bytes)
        fout.write_bytes(b"")
        sh_args = [elf.name, f"annfw-stdin={fin}", f"annfw-stdout={fout}", *args]
        cmd = qemu_command(elf, sh_args, serial=serial, core=core)
        try:
            proc = subprocess.run(cmd, stdin=subprocess.DEVNULL, capture_output=True, timeout=timeout)
        except subprocess.TimeoutExpired as exc:
            raise BuildError(f"run_elf: {elf.name} did not finish within {timeout:g} s in QEMU") from exc
        result = RunResult(fout.read_bytes(), proc.stderr, proc.returncode)
    if check and result.returncode != 0:
        err = result.stderr.decode(errors="replace").strip()
        why = ""
        if result.returncode >= 128:
            why = f" (unhandled exception, vector {result.returncode - 128})"
        raise BuildError(f"run_elf: {elf.name} exited with status {result.returncode}{why} in QEMU:\n{err}")
    return result


def run_elf(elf: str | os.PathLike, stdin_bytes: bytes = b"", timeout: float = 120.0,
            core: "Core | str | None" = None) -> bytes:
    """Run ``elf`` in ``qemu-system-arm -M mps2-an386`` (or the machine of ``core`` / of the
    core it was built for); return what it wrote to stdout.

    ``stdin_bytes`` is the program's stdin.  Raises BuildError when QEMU is
    missing, the program exits non-zero or faults, or it runs longer than
    ``timeout`` seconds.
    """
    return run_elf_full(elf, stdin_bytes, timeout, core=core).stdout


# --- sizes from the ELF ---------------------------------------------------------

FLASH_ORIGIN, FLASH_END = 0x00000000, 0x00400000
RAM_ORIGIN, RAM_END = 0x20000000, 0x20400000


def _tool(name: str) -> str:
    return CC.replace("gcc", name)


def symbol_sizes(elf: str | os.PathLike) -> dict[str, dict]:
    """{symbol: {"size", "type", "address", "region"}} from ``arm-none-eabi-nm -S``.

    ``type`` is nm's letter (T text, R rodata, D data, B bss, lower case = local);
    ``region`` is "flash" (text, rodata), "ram" (bss) or "flash+ram" (data).
    A local name that occurs in several objects is keyed ``name@address``.
    """
    proc = _run([_tool("nm"), "-S", "--size-sort", str(elf)], "nm")
    out: dict[str, dict] = {}
    for line in proc.stdout.decode().splitlines():
        parts = line.split()
        if len(parts) != 4:
            continue
        addr, size, typ, sym = int(parts[0], 16), int(parts[1], 16), parts[2], parts[3]
        if typ.upper() in "DG":
            region = "flash+ram"
        elif typ.upper() in "BSC":
            region = "ram"
        else:
            region = "flash"
        key = sym if sym not in out else f"{sym}@{addr:#x}"
        out[key] = {"size": size, "type": typ, "address": addr, "region": region}
    return out


_MAP_SECTION = re.compile(r"^ (\.[^\s]+|COMMON)(?:\s+(0x[0-9a-fA-F]+)\s+(0x[0-9a-fA-F]+)\s+(.+))?$")
_MAP_CONT = re.compile(r"^\s+(0x[0-9a-fA-F]+)\s+(0x[0-9a-fA-F]+)\s+(.+)$")


_ALLOC_PREFIXES = (".text", ".rodata", ".data", ".bss", "COMMON", ".isr_vector",
                   ".ARM.ex", ".init_array", ".fini_array", ".glue_7", ".vfp11", ".iplt",
                   ".init", ".fini", ".eh_frame")


def object_sizes(map_file: str | os.PathLike, core: "Core | str | None" = None) -> dict[str, dict[str, int]]:
    """Linked size of each object's share of the ELF, from the linker map.

    Returns {object path (archive members as ``lib.a(member.o)``): {"flash", "ram"}}:
    flash = text + rodata + data initialisers, ram = data + bss.  Only input
    sections that the linker kept are counted (``--gc-sections`` drops the
    rest), so this is what the object costs in this ELF.
    """
    (flash_lo, flash_hi), (ram_lo, ram_hi) = core_of_elf(Path(map_file).with_suffix(".elf"), core).regions
    text = Path(map_file).read_text(errors="replace").splitlines()
    try:
        start = next(i for i, l in enumerate(text) if l.startswith("Linker script and memory map"))
    except StopIteration as exc:
        raise BuildError(f"{map_file}: not a GNU ld map file") from exc
    sizes: dict[str, dict[str, int]] = {}
    pending: str | None = None
    for line in text[start + 1:]:
        sec = addr = size = obj = None
        m = _MAP_SECTION.match(line)
        if m:
            if m.group(2) is None:
                pending = m.group(1)
                continue
            sec, addr, size, obj = m.group(1), m.group(2), m.group(3), m.group(4)
        elif pending is not None:
            c = _MAP_CONT.match(line)
            pending_sec, pending = pending, None
            if not c:
                continue
            sec, addr, size, obj = pending_sec, c.group(1), c.group(2), c.group(3)
        else:
            continue
        pending = None
        a, n = int(addr, 16), int(size, 16)
        if n == 0 or obj.startswith("load address") or obj.startswith("*"):
            continue
        if not sec.startswith(_ALLOC_PREFIXES):
            continue  # debug info, attributes, comments: not on the chip
        obj = obj.strip()
        entry = sizes.setdefault(obj, {"flash": 0, "ram": 0})
        if sec.startswith((".data",)):
            entry["flash"] += n
            entry["ram"] += n
        elif sec.startswith((".bss", "COMMON")):
            entry["ram"] += n
        elif flash_lo <= a < flash_hi:
            entry["flash"] += n
        elif ram_lo <= a < ram_hi:
            entry["ram"] += n
    return sizes


def object_functions(map_file: str | os.PathLike) -> dict[str, list[str]]:
    """{object path: [function names]} of the code the linker kept, from the map.

    Relies on -ffunction-sections (every function in ``.text.<name>``), which
    :func:`build_elf` always passes.
    """
    text = Path(map_file).read_text(errors="replace").splitlines()
    start = next((i for i, l in enumerate(text) if l.startswith("Linker script and memory map")), len(text))
    funcs: dict[str, list[str]] = {}
    pending = None
    for line in text[start + 1:]:
        m = _MAP_SECTION.match(line)
        if m:
            if m.group(2) is None:
                pending = m.group(1)
                continue
            sec, size, obj = m.group(1), m.group(3), m.group(4)
        elif pending is not None:
            c = _MAP_CONT.match(line)
            sec, pending = pending, None
            if not c:
                continue
            size, obj = c.group(2), c.group(3)
        else:
            continue
        pending = None
        if sec.startswith(".text.") and int(size, 16) > 0 and not obj.startswith("load address"):
            funcs.setdefault(obj.strip(), []).append(sec[len(".text."):])
    return funcs


def elf_sizes(elf: str | os.PathLike) -> dict[str, int]:
    """Whole-ELF {"text", "data", "bss", "flash", "ram"} from ``arm-none-eabi-size -A``.

    text counts the vector table, code, constants and unwind tables; the heap
    and stack reservations of the linker script are not counted in bss.
    """
    proc = _run([_tool("size"), "-A", str(elf)], "size")
    text = data = bss = 0
    for line in proc.stdout.decode().splitlines():
        parts = line.split()
        if len(parts) != 3 or not parts[0].startswith("."):
            continue
        sec, size = parts[0], int(parts[1])
        if sec in (".isr_vector", ".text", ".rodata", ".ARM.extab", ".ARM.exidx", ".init_array"):
            text += size
        elif sec == ".data":
            data += size
        elif sec == ".bss":
            bss += size
    return {"text": text, "data": data, "bss": bss, "flash": text + data, "ram": data + bss}


# --- long-running firmware with UART0 on TCP (HIL/PIL) --------------------------------

def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class QemuProcess:
    """A firmware ELF running in QEMU with UART0 as a TCP server on 127.0.0.1.

    ``url`` is for pyserial / ``annfw.hil.transport`` (``socket://127.0.0.1:PORT``); set
    TCP_NODELAY on the client too.  QEMU waits for the client before it starts
    the guest (``wait=on``), so no byte the firmware sends is lost.  Semihosting
    stays on (stdout/stderr of the guest go to ``stdout_path``/QEMU's stderr).
    Use as a context manager, or call ``close()``.
    """

    def __init__(self, elf: str | os.PathLike, port: int | None = None, args: Sequence[str] = (),
                 core: "Core | str | None" = None, uart1: tuple[str, int] | None = None):
        if not qemu_available():
            raise BuildError(f"{QEMU} not found (install qemu-system-arm)")
        self.elf = Path(elf)
        self.port = port or _free_port()
        self.url = f"socket://127.0.0.1:{self.port}"
        self._tmp = tempfile.TemporaryDirectory(prefix="annfw-qemu-")
        self.stdout_path = Path(self._tmp.name) / "stdout.bin"
        serial = f"tcp:127.0.0.1:{self.port},server=on,wait=on,nodelay=on"
        # UART1 (XCP on SxI): a TCP server too, but the guest does not wait for its client, and a write
        # with no client connected is dropped, as on an unplugged wire
        serial1 = None if uart1 is None else f"tcp:{uart1[0]}:{uart1[1]},server=on,wait=off,nodelay=on"
        self.uart1_url = None if uart1 is None else f"socket://{uart1[0]}:{uart1[1]}"
        cmd = qemu_command(self.elf, [self.elf.name, f"annfw-stdout={self.stdout_path}", *args], serial=serial,
                           core=core, serial1=serial1)
        self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.PIPE)

    def wait_listening(self, timeout: float = 10.0) -> None:
        """Block until QEMU accepts connections on the port."""
        import socket
        import time

        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                err = self.proc.stderr.read().decode(errors="replace") if self.proc.stderr else ""
                raise BuildError(f"QEMU exited with status {self.proc.returncode}: {err.strip()}")
            try:
                # QEMU's tcp chardev listens before the guest runs: probing with
                # connect would take the one client slot, so look at the socket table.
                with open("/proc/net/tcp") as f:
                    if any(f":{self.port:04X} " in line and " 0A " in line for line in f):
                        return
            except OSError:
                with socket.socket() as s:
                    s.settimeout(0.1)
                    if s.connect_ex(("127.0.0.1", self.port)) == 0:
                        return
            time.sleep(0.02)
        raise BuildError(f"QEMU did not listen on port {self.port} within {timeout:g} s")

    def wait(self, timeout: float | None = None) -> int:
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired as exc:
            raise BuildError(f"{self.elf.name} did not finish within {timeout:g} s") from exc

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self.proc.stderr:
            self.proc.stderr.close()
        self._tmp.cleanup()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def spawn_elf(elf: str | os.PathLike, port: int | None = None, args: Sequence[str] = (),
              core: "Core | str | None" = None, uart1: tuple[str, int] | None = None) -> QemuProcess:
    """Start ``elf`` in QEMU with UART0 on a TCP server; returns once QEMU listens.  ``uart1``:
    (host, port) of a second TCP server for UART1 (``QemuProcess.uart1_url``)."""
    q = QemuProcess(elf, port, args, core, uart1)
    try:
        q.wait_listening()
    except BaseException:
        q.close()
        raise
    return q
