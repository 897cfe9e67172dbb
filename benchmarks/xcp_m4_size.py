#!/usr/bin/env python3
"""Flash and RAM of the XCP slave on the Cortex-M4 (docs/xcp.md, "Cost on the M4").

Builds the simulated drive for qemu-m4 (hil/drive_target.build_sim_drive_m4) twice, without and with XCP on
SxI (``xcp_sxi=True``: the slave, the SxI framing, the identification ROM with the A2L text, the UART1 port),
with arm-none-eabi-gcc -O2 and --gc-sections, and prints from the linker map each XCP object's linked flash
and RAM, the slave's state (annfw_xcp_t and the port's UART1 struct, static in main) from the symbol table,
and the whole ELF's difference.

    .venv/bin/python benchmarks/xcp_m4_size.py [--board models/eps_rack.toml] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

OBJECTS = ("annfw_xcp.o", "annfw_xcp_tl.o", "annfw_xcp_drive.o", "annfw_xcp_rom.o", "xcp_sxi_cmsdk.o")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                 epilog="\n".join(__doc__.split("\n")[1:]),
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--board", default=str(ROOT / "models" / "eps_rack.toml"), help="board file")
    ap.add_argument("--json", action="store_true", help="also print one JSON object")
    a = ap.parse_args(argv)
    if not Path(a.board).is_file():
        ap.error(f"--board: no such file: {a.board}")

    from annfw.codegen.targets import qemu_m4
    from annfw.hil.drive_target import build_sim_drive_m4

    with tempfile.TemporaryDirectory(prefix="annfw-xcp-size-") as d:
        plain = build_sim_drive_m4(a.board, Path(d) / "plain")
        sxi = build_sim_drive_m4(a.board, Path(d) / "sxi", xcp_sxi=True)
        e0, e1 = qemu_m4.elf_sizes(plain), qemu_m4.elf_sizes(sxi)
        objs = qemu_m4.object_sizes(sxi.with_suffix(".map"))
        syms = qemu_m4.symbol_sizes(sxi)
    per = {}
    for o in OBJECTS:
        hit = next((v for k, v in objs.items() if k.endswith("/" + o)), {"flash": 0, "ram": 0})
        per[o] = hit
    state = {k.split("@")[0]: v["size"] for k, v in syms.items()
             if k.split("@")[0].split(".")[0] in ("xcp", "xs", "sxi_rx_buf")}
    out = {"elf_without": e0, "elf_with": e1,
           "flash_added": e1["flash"] - e0["flash"], "ram_added": e1["ram"] - e0["ram"],
           "objects": per, "state": state}
    print(f"simulated drive on qemu-m4, {Path(a.board).name}: flash {e0['flash']} -> {e1['flash']} B "
          f"(+{out['flash_added']}), RAM (data + bss) {e0['ram']} -> {e1['ram']} B (+{out['ram_added']})")
    for o, v in per.items():
        print(f"  {o:<22} flash {v['flash']:>6} B  RAM {v['ram']:>6} B")
    for k, v in sorted(state.items()):
        print(f"  static {k:<15} {v:>6} B")
    if a.json:
        print(json.dumps(out, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
