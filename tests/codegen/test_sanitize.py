"""Sanitizers as a user option (issue 11): ``annfw verify --sanitize``, ``$CC``, and the
bootstrap's check that clang's sanitizer runtime comes from a package it installs.

One sanitized verify per block kind (the ANN, and every block of the shipped board);
C that overflows on purpose, which the sanitized build must catch (and the plain build
passes bit-exact); the bootstrap's scripts/sanitizer_check.sh on its three outcomes."""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from annfw.cli import main
from annfw.codegen import build
from annfw.codegen.cli_codegen import generate_board, generate_model, load_board_and_model
from annfw.codegen.firmware import firmware_checks, plan_firmware
from annfw.codegen.targets import SanitizedHostTarget, get_target
from annfw.codegen.verify import run_checks
from annfw.errors import BuildError, InputError

ROOT = Path(__file__).resolve().parents[2]
MODEL = ROOT / "models" / "eps_identifier_sim.json"
BOARD = ROOT / "models" / "eps_rack.toml"
CHECK = ROOT / "scripts" / "sanitizer_check.sh"
BLOCKS = ["encoder", "six_step", "hall", "pid", "control_step", "commutation_step"]
VECTORS = 2000
REPORT = re.compile(r"Sanitizer|runtime error")


def _clang_major() -> int | None:
    if shutil.which("clang") is None:
        return None
    m = re.search(r"clang version (\d+)\.", subprocess.run(["clang", "--version"], capture_output=True,
                                                           text=True).stdout)
    return int(m.group(1)) if m else None


@pytest.fixture(scope="module")
def sanitizer_cc(tmp_path_factory) -> str:
    """The sanitized build's compiler; fails (not skips) when it cannot build: scripts/bootstrap.sh
    installs the runtime, and a suite that silently skips the sanitizers proves nothing."""
    if not any(shutil.which(c) for c in ("clang", "gcc", "cc")) and not os.environ.get("CC"):
        pytest.skip("no host C compiler")
    cc = build.host_cc(sanitize=True)
    d = tmp_path_factory.mktemp("san_probe")
    (d / "p.c").write_text("int main(void) { return 0; }\n")
    try:
        build.run_exe(build.compile_exe([d / "p.c"], [], d / "p", cc=cc, sanitize=True), b"", sanitize=True)
    except BuildError as exc:
        pytest.fail(f"{cc} cannot build sanitized programs (run scripts/bootstrap.sh): {exc}")
    return cc


@pytest.fixture(scope="module")
def board_src(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("san_board") / "src"
    generate_board(str(BOARD), str(d))
    return d


@pytest.fixture()
def mlp_src(tmp_path) -> Path:
    d = tmp_path / "mlp"
    generate_model(str(MODEL), str(d))
    return d


def _is_sanitized(exe: Path) -> bool:
    syms = subprocess.run(["nm", str(exe)], capture_output=True, text=True).stdout
    return "__asan_init" in syms and "__ubsan_handle" in syms


# --- one sanitized verify per block kind ---------------------------------------------------------

def test_sanitized_verify_of_the_ann(sanitizer_cc, mlp_src, capsys) -> None:
    rc = main(["verify", str(MODEL), "--source", str(mlp_src), "--sanitize", "--vectors", str(VECTORS), "--json"])
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 0, out
    assert out["target"] == "host-sanitized"
    assert out["vectors"] == VECTORS and out["mismatches"] == 0


@pytest.mark.parametrize("block", BLOCKS)
def test_sanitized_verify_of_each_board_block(sanitizer_cc, board_src, block) -> None:
    fw = plan_firmware(load_board_and_model(str(BOARD), warn=False))
    checks = [c for c in firmware_checks(fw) if c.name == block]
    assert len(checks) == 1
    built: list[bool] = []

    class Target(SanitizedHostTarget):
        def build_runner(self, *a):
            exe = super().build_runner(*a)
            built.append(_is_sanitized(exe))
            return exe

    s = run_checks(checks, board_src, VECTORS, 11, target=Target(sanitizer_cc))
    b = s["blocks"][block]
    assert s["target"] == "host-sanitized"
    assert b["vectors"] >= VECTORS and b["mismatches"] == 0, b
    assert built and all(built)


# --- C that overflows on purpose -----------------------------------------------------------------

BAD_C = {
    "signed_overflow": ("#include <limits.h>\n#include <stdio.h>\n"
                        "int main(int argc, char **argv) {\n"
                        "    volatile int x = INT_MAX;\n    int y = x + argc;\n"
                        "    printf(\"%d\\n\", y + (argv[0] == 0));\n    return 0;\n}\n",
                        "signed integer overflow"),
    "out_of_bounds_write": ("#include <stdio.h>\n"
                            "int main(int argc, char **argv) {\n"
                            "    volatile int buf[4];\n    volatile int *p = buf;\n    volatile int i = 3 + argc;\n"
                            "    p[i] = 1;\n    printf(\"%d\\n\", buf[0] + (argv[0] == 0));\n    return 0;\n}\n",
                            "stack-buffer-overflow"),
    "leak": ("#include <stdlib.h>\n#include <stdio.h>\n"
             "int main(void) {\n    char *volatile p = malloc(64);\n    printf(\"%p\\n\", (void *)p);\n"
             "    p = 0;\n    return 0;\n}\n",
             "detected memory leaks"),
}


@pytest.mark.parametrize("case", sorted(BAD_C))
def test_the_sanitized_build_catches_deliberate_bugs(sanitizer_cc, tmp_path, case) -> None:
    """The build path of annfw verify --sanitize (compile_exe, run_exe): a report is a BuildError.
    The leak case shows that LeakSanitizer works on this machine (it needs to stop the process's
    threads; some sandboxes refuse)."""
    text, what = BAD_C[case]
    (tmp_path / "bad.c").write_text(text)
    target = get_target("host-sanitized")
    exe = target.build_runner([tmp_path / "bad.c"], [], tmp_path, "bad")
    with pytest.raises(BuildError, match="sanitizer report") as exc:
        target.run(exe, b"")
    assert what in str(exc.value)
    plain = build.compile_exe([tmp_path / "bad.c"], [], tmp_path / "plain")
    if case != "out_of_bounds_write":   # undefined, but without the sanitizers nobody notices
        assert build.run_exe(plain, b"")


# the generated ANN with one line of undefined behaviour that leaves every output as it was
UB_LINES = {
    "signed_overflow": ("volatile int32_t annfw_ub = 2147483647; annfw_ub = annfw_ub + (int32_t)(x_r | 1);",
                        "signed integer overflow"),
    "out_of_bounds_write": ("volatile int16_t annfw_ub[2], *annfw_p = annfw_ub; volatile int annfw_i = 2; annfw_p[annfw_i] = x_r;",
                            "stack-buffer-overflow"),
}


def _inject(src: Path, line: str) -> None:
    c = src / "eps_identifier.c"
    text, n = re.subn(r"(int16_t eps_identifier_step\(eps_identifier_state_t \*s, int16_t x_r\)\s*\{)",
                      lambda m: m.group(1) + "\n    " + line, c.read_text())
    assert n == 1
    c.write_text(text)
    manifest = src / "annfw-manifest.json"  # keep the manifest's hash: only the C is under test
    doc = json.loads(manifest.read_text())
    for f in doc["files"]:
        if f["path"] == c.name:
            f["sha256"] = hashlib.sha256(c.read_bytes()).hexdigest()
    manifest.write_text(json.dumps(doc, indent=2))


@pytest.mark.parametrize("case", sorted(UB_LINES))
def test_verify_sanitize_fails_on_undefined_behaviour_in_the_c(sanitizer_cc, mlp_src, capsys, case) -> None:
    line, what = UB_LINES[case]
    _inject(mlp_src, line)
    if case == "signed_overflow":   # the plain build wraps and stays bit-exact: only the sanitizer sees it
        assert main(["verify", str(MODEL), "--source", str(mlp_src), "--vectors", "500"]) == 0
        capsys.readouterr()
    rc = main(["verify", str(MODEL), "--source", str(mlp_src), "--sanitize", "--vectors", "500"])
    err = capsys.readouterr().err
    assert rc == 3, err
    assert "sanitizer report" in err and what in err


# --- CC and bad combinations ---------------------------------------------------------------------

def test_sanitize_with_a_qemu_target_is_exit_2(mlp_src, capsys) -> None:
    for target in ("qemu-m4", "qemu-m4-hard"):
        rc = main(["verify", str(MODEL), "--source", str(mlp_src), "--sanitize", "--target", target])
        err = capsys.readouterr().err
        assert rc == 2 and "--sanitize" in err and target in err, err


def test_cc_naming_no_executable_is_exit_2(mlp_src, capsys, monkeypatch) -> None:
    for cc in ("/nonexistent/cc", "no-such-compiler-xyz"):
        monkeypatch.setenv("CC", cc)
        for extra in ([], ["--sanitize"]):
            rc = main(["verify", str(MODEL), "--source", str(mlp_src), "--vectors", "10", *extra])
            err = capsys.readouterr().err
            assert rc == 2, err
            assert f"CC={cc!r} names no executable" in err
    with pytest.raises(InputError, match="CC"):
        build.host_cc()


def _wrapper(tmp_path: Path, real: str) -> tuple[Path, Path]:
    log = tmp_path / "cc.log"
    w = tmp_path / "my-cc"
    w.write_text(f"#!/bin/sh\necho \"$@\" >> '{log}'\nexec '{real}' \"$@\"\n")
    w.chmod(0o755)
    return w, log


def test_verify_honours_cc(sanitizer_cc, mlp_src, tmp_path, capsys, monkeypatch) -> None:
    """CC as a path (a wrapper that logs its calls), and CC=gcc for the sanitized build."""
    w, log = _wrapper(tmp_path, shutil.which("gcc") or sanitizer_cc)
    monkeypatch.setenv("CC", str(w))
    assert main(["verify", str(MODEL), "--source", str(mlp_src), "--vectors", "200"]) == 0
    assert "-O2" in log.read_text()
    log.unlink()
    assert main(["verify", str(MODEL), "--source", str(mlp_src), "--vectors", "200", "--sanitize"]) == 0
    assert "-fsanitize=address,undefined" in log.read_text()
    if shutil.which("gcc"):
        monkeypatch.setenv("CC", "gcc")
        assert main(["verify", str(MODEL), "--source", str(mlp_src), "--vectors", "200", "--sanitize"]) == 0
    capsys.readouterr()


# --- the bootstrap's check -----------------------------------------------------------------------

def _check(*packages: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", str(CHECK), *packages], capture_output=True, text=True, timeout=120,
                          env={**os.environ, **(env or {})})


def _runtime_package() -> str | None:
    """The Debian package of the runtime clang links (None without dpkg or clang)."""
    if shutil.which("dpkg") is None or _clang_major() is None:
        return None
    out = subprocess.run(["clang", "-fsanitize=address,undefined", "-x", "c", "-", "-o", "/dev/null", "-###"],
                         input="", capture_output=True, text=True).stderr
    files = sorted(set(re.findall(r'"?(/[^" ]*libclang_rt[^" ]*)"?', out)))
    for f in files:
        r = subprocess.run(["dpkg", "-S", f], capture_output=True, text=True)
        if r.returncode == 0:
            return r.stdout.split(":")[0]
    return None


def test_bootstrap_lists_the_runtime_package() -> None:
    text = (ROOT / "scripts" / "bootstrap.sh").read_text()
    assert 'libclang-rt-${clang_major}-dev' in text and "sanitizer_check.sh" in text
    pkg = _runtime_package()
    if pkg is None:
        pytest.skip("no clang sanitizer runtime from a Debian package here")
    assert pkg == f"libclang-rt-{_clang_major()}-dev"   # what the bootstrap installs
    r = _check("clang", pkg)
    assert r.returncode == 0, r.stderr


def test_bootstrap_check_names_a_package_missing_from_its_list() -> None:
    """The CI machine that had the runtime installed by hand: the check fails and names it."""
    pkg = _runtime_package()
    if pkg is None:
        pytest.skip("no clang sanitizer runtime from a Debian package here")
    r = _check("gcc", "clang", "libclang-rt-999-dev")
    assert r.returncode == 1
    assert f"from the Debian package {pkg}, which is missing from the bootstrap's list" in r.stderr
    assert f"add {pkg} there" in r.stderr


def test_bootstrap_check_reports_a_runtime_that_does_not_link(tmp_path) -> None:
    """A fresh machine: clang finds no sanitizer runtime (here: a resource directory without one)."""
    if shutil.which("clang") is None:
        pytest.skip("clang not installed")
    w = tmp_path / "clang-no-rt"
    w.write_text(f"#!/bin/sh\nexec '{shutil.which('clang')}' -resource-dir '{tmp_path}/none' \"$@\"\n")
    w.chmod(0o755)
    r = _check("clang", env={"CC_SAN": str(w)})
    assert r.returncode == 3, r.stderr
    assert "cannot build or run" in r.stderr
    assert re.search(r"runtime \S*libclang_rt\.asan\S*: absent", r.stderr), r.stderr
    r = _check("clang", env={"CC_SAN": str(tmp_path / "nothing")})
    assert r.returncode == 3 and "not found" in r.stderr
