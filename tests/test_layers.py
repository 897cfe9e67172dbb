"""The house runs one way: annfw.models <- annfw.codegen <- annfw.hil, in one package, annfw.

Every import in the package's sources (module level and inside functions) is read with
``ast`` and resolved to an absolute name; an import against the layers fails here.
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# repository folder -> installed package (pyproject.toml's package-dir)
FOLDERS = {"annfw": "annfw", "codegen": "annfw.codegen", "models": "annfw.models", "hil": "annfw.hil",
           "firmware_templates": "annfw.firmware_templates"}
# what each layer may import from annfw (besides itself)
BASE = {"annfw", "annfw.errors", "annfw.files"}
ALLOWED = {
    "annfw.firmware_templates": set(),
    "annfw.models": BASE,
    "annfw.codegen": BASE | {"annfw.models", "annfw.firmware_templates"},
    "annfw.hil": BASE | {"annfw.models", "annfw.codegen", "annfw.firmware_templates"},
}
OLD_TOP_LEVEL = {"codegen", "models", "hil", "firmware_templates"}


def _modules():
    for folder, pkg in FOLDERS.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT / folder).with_suffix("")
            parts = [] if rel.name == "__init__" and len(rel.parts) == 1 else list(rel.parts)
            if parts and parts[-1] == "__init__":
                parts = parts[:-1]
                is_pkg = True
            else:
                is_pkg = rel.name == "__init__"
            yield path, ".".join([pkg, *parts]), is_pkg


def _imports(path: Path, module: str, is_pkg: bool):
    """(line, absolute module name) of every import in the file."""
    tree = ast.parse(path.read_text(), str(path))
    package = module if is_pkg else module.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield node.lineno, a.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            yield node.lineno, name
            if node.module is None or node.level:   # "from . import x" names sub-modules
                for a in node.names:
                    yield node.lineno, f"{name}.{a.name}"


def _layer(name: str) -> str | None:
    for layer in ALLOWED:
        if name == layer or name.startswith(layer + "."):
            return layer
    return None


def _violations(mods) -> list[str]:
    bad = []
    for path, module, is_pkg in mods:
        own = _layer(module)
        for line, name in _imports(path, module, is_pkg):
            top = name.split(".")[0]
            rel = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path
            where = f"{rel}:{line}: {module} imports {name}"
            if top in OLD_TOP_LEVEL:
                bad.append(f"{where} (import annfw.{name}: one package, no module loaded twice)")
                continue
            if top != "annfw":
                continue
            target = _layer(name)
            if own is None:                       # annfw itself: errors/files below every layer, cli above
                if module in BASE and target is not None:
                    bad.append(f"{where} (annfw.errors and annfw.files sit below every layer)")
                continue
            if target is None:
                if name.rpartition(".")[0] == "annfw" and name not in BASE and name != "annfw.__version__":
                    if name.startswith("annfw.cli") or name.startswith("annfw.__main__"):
                        bad.append(f"{where} (only the command line sits above the layers)")
                continue
            if target != own and target not in ALLOWED[own]:
                bad.append(f"{where} (the house runs annfw.models <- annfw.codegen <- annfw.hil)")
    return bad


def test_imports_follow_the_layers():
    bad = _violations(list(_modules()))
    assert not bad, "\n".join(bad)


def test_the_check_catches_an_import_against_the_layers(tmp_path):
    """A models module that imports codegen, and a codegen module that imports hil, are caught."""
    (tmp_path / "m.py").write_text("def f():\n    from annfw.codegen.plan import plan_model\n")
    (tmp_path / "c.py").write_text("from ..hil import link\n")
    (tmp_path / "o.py").write_text("import codegen.fixed\n")
    bad = _violations([(tmp_path / "m.py", "annfw.models.m", False),
                       (tmp_path / "c.py", "annfw.codegen.c", False),
                       (tmp_path / "o.py", "annfw.hil.o", False)])
    text = "\n".join(bad)
    assert "annfw.models.m imports annfw.codegen.plan" in text
    assert "annfw.codegen.c imports annfw.hil.link" in text
    assert "annfw.hil.o imports codegen.fixed" in text
    ok = tmp_path / "ok.py"
    ok.write_text("from annfw.errors import InputError\nfrom ..models import board\nfrom . import fixed\n")
    assert _violations([(ok, "annfw.codegen.ok", False)]) == []


def test_pyproject_lists_every_package():
    doc = tomllib.loads((ROOT / "pyproject.toml").read_text())
    st = doc["tool"]["setuptools"]
    assert st["package-dir"] == {pkg: folder for folder, pkg in FOLDERS.items()}
    found = sorted(m for p, m, is_pkg in _modules() if is_pkg)
    assert sorted(st["packages"]) == found
    assert doc["project"]["scripts"]["annfw"] == "annfw.cli:main"


@pytest.mark.parametrize("layer,forbidden", [("annfw.models", ("annfw.codegen", "annfw.hil")),
                                             ("annfw.codegen", ("annfw.hil",))])
def test_importing_a_layer_loads_nothing_above_it(layer, forbidden):
    """At run time too: importing every module of a layer loads no module of a layer above it."""
    mods = [m for p, m, _ in _modules() if m.startswith(layer)]
    code = ("import importlib, sys\n"
            f"for m in {mods!r}:\n    importlib.import_module(m)\n"
            "print(' '.join(sorted(sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=os.path.expanduser("~"),
                         timeout=300)
    assert out.returncode == 0, out.stderr
    loaded = out.stdout.split()
    assert not [m for m in loaded if m.startswith(forbidden)], [m for m in loaded if m.startswith(forbidden)]
    assert not [m for m in loaded if m.split(".")[0] in OLD_TOP_LEVEL]


@pytest.mark.parametrize("cmd", [["annfw"], [sys.executable, "-m", "annfw"]], ids=["script", "python-m"])
def test_command_line_runs_outside_the_repository(cmd, tmp_path):
    if cmd == ["annfw"]:
        cmd = [str(Path(sys.executable).with_name("annfw"))]
    out = subprocess.run([*cmd, "--help"], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "generate" in out.stdout and "hil" in out.stdout
    assert "exit codes" in out.stdout


def test_wheel_installs_one_top_level_package(tmp_path):
    """The wheel holds annfw/ only (no top-level codegen, models, hil, firmware_templates), with the data files."""
    import zipfile

    out = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(tmp_path), str(ROOT)],
                         capture_output=True, text=True, timeout=600)
    if out.returncode != 0 and "Could not find a version" in out.stderr:
        pytest.skip("no package index reachable to build the wheel's build environment")
    assert out.returncode == 0, out.stderr[-2000:]
    (wheel,) = tmp_path.glob("annfw-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert {n.split("/")[0] for n in names if not n.startswith("annfw-")} == {"annfw"}
    for needed in ("annfw/__main__.py", "annfw/codegen/plan.py", "annfw/hil/drive_sim.py",
                   "annfw/models/eps_rack.toml", "annfw/models/data/eps_train.csv",
                   "annfw/firmware_templates/mlp.c.j2", "annfw/firmware_templates/ports/cortex_m/mps2_an386.ld",
                   "annfw/firmware_templates/link/annfw_link.c"):
        assert needed in names, needed
