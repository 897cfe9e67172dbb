"""The files that drop a generated directory into a real project (docs/integration.md).

``integration_files`` renders, from ``firmware_templates/integration/``:

* ``CMakeLists.txt`` (role ``build``): CMake 3.20+, a static library named after the model or the
  board, ASM enabled for ``annfw_kernels_m4.S`` on ARM processors, and the example executable;
* ``annfw.mk`` (role ``build``): a Make fragment with ``ANNFW_<NAME>_SRCS``, ``_ASM_SRCS``, ``_INC``
  and ``_CFLAGS`` for a user Makefile to include;
* ``cmake/arm-none-eabi.cmake`` (role ``build``): a toolchain file for a Cortex-M cross build;
* ``example/main.c`` (role ``example``): a ``main`` that calls every block, for the host.

``annfw verify`` builds only the roles ``source`` (and ``drive``), so these are listed in the manifest
but never linked into a runner.
"""

from __future__ import annotations

import re

from annfw import __version__

from .plan import MlpPlan

BUILD_ROLE = "build"
EXAMPLE_ROLE = "example"
EXAMPLE_STEPS = 20        # model steps the example prints
EXAMPLE_CONTROL_STEPS = 40  # drive control periods the example prints

_HAL_PROTO = re.compile(r"^(\w+)\s+(annfw_hal_\w+)\((.*)\);\s*$", re.M)


def example_input(k: int, i: int, lo: int, hi: int) -> int:
    """Input i of step k in example/main.c (the same integers as the C): a walk over [lo, hi]."""
    return lo + ((k * 7 + i * 3) % 17) * (hi - lo) // 16


def _model_ctx(plan: MlpPlan) -> dict:
    m = plan.model
    v2 = m.version >= 2
    ins = plan.in_signals if v2 else plan.step_signals
    return {
        "name": plan.name, "NAME": plan.name.upper(), "v2": v2, "static": v2 and m.is_static,
        "inputs": [{"name": s.name, "lo": s.lo, "hi": s.hi} for s in ins],
        "n_out": len(plan.outputs),
    }


def _hal_stubs(hal_h: str) -> list[dict]:
    """The prototypes of annfw_hal.h, with a stub body each: pointers written 0, return 0 (no sense)."""
    stubs = []
    for ret, fname, params in _HAL_PROTO.findall(hal_h):
        args = [] if params.strip() == "void" else [p.strip() for p in params.split(",")]
        writes = [a.split("*")[-1].strip() for a in args if "*" in a and not a.startswith("const")]
        unused = [a.split("*")[-1].strip() for a in args if a.startswith("const")]
        stubs.append({"ret": ret, "name": fname, "params": params, "writes": writes, "unused": unused})
    return stubs


def integration_files(name: str, files: dict[str, tuple[str, str]], plans: list[MlpPlan] = (),
                      fw=None) -> dict[str, tuple[str, str]]:
    """{file name: (role, text)} of the CMake, Make and example files for ``files`` (the generated set).

    ``name`` names the library (a C identifier: the model's or the board's name); ``plans`` are the
    models the example calls, ``fw`` the board firmware (annfw.codegen.firmware.Firmware) whose drive
    it runs with stub HAL functions.
    """
    from .render import environment
    ident = re.sub(r"\W", "_", name)
    lib_c = sorted(n for n, (r, _) in files.items() if r in ("source", "drive", "xcp") and n.endswith(".c"))
    asm = sorted(n for n, (r, _) in files.items() if r == "source" and n.endswith(".S"))
    headers = sorted(n for n, (r, _) in files.items() if n.endswith(".h"))
    drive = None
    if fw is not None:
        drive = {"ratio": max(1, round(fw.board.commutation_hz / fw.board.loop_hz)),
                 "hal": _hal_stubs(files["annfw_hal.h"][1]), "board": fw.board.name}
    ctx = {
        "version": __version__, "name": ident, "NAME": ident.upper(), "c_sources": lib_c, "asm_sources": asm,
        "headers": headers, "models": [_model_ctx(p) for p in plans], "drive": drive,
        "steps": EXAMPLE_STEPS, "control_steps": EXAMPLE_CONTROL_STEPS,
    }
    env = environment()
    r = lambda t: env.get_template(f"integration/{t}").render(ctx)  # noqa: E731
    return {
        "CMakeLists.txt": (BUILD_ROLE, r("CMakeLists.txt.j2")),
        "annfw.mk": (BUILD_ROLE, r("annfw.mk.j2")),
        "cmake/arm-none-eabi.cmake": (BUILD_ROLE, r("arm-none-eabi.cmake.j2")),
        "example/main.c": (EXAMPLE_ROLE, r("example_main.c.j2")),
    }
