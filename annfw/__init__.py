"""annfw: trained neural-network weights to bit-exact fixed-point C for microcontrollers.

One installed package with the repository's layers as sub-packages
(``docs/architecture.md``)::

    annfw.models  <-  annfw.codegen  <-  annfw.hil

``annfw.models`` (model files, plants, training) knows nothing of C;
``annfw.codegen`` (model -> plan -> C -> proof) needs no link; ``annfw.hil``
(links, sessions, the closed loop of firmware and plant) uses both.
``annfw.errors`` and ``annfw.files`` sit below all three; ``annfw.cli`` above.
"""

from __future__ import annotations

from pathlib import Path as _Path

__version__ = "0.1.0"

# In a checkout the layers live in the repository's top-level folders
# (codegen/, models/, hil/, firmware_templates/): pyproject.toml maps them onto
# annfw.* for the installed wheel and the editable install.  When this package
# is imported straight from the checkout (the repository root on sys.path and
# no install), the same mapping is made here, so annfw.codegen is codegen/.
_here = _Path(__file__).resolve().parent
if not (_here / "codegen").is_dir() and (_here.parent / "codegen" / "__init__.py").is_file():
    __path__.append(str(_here.parent))  # type: ignore[name-defined]  # noqa: F821


def __getattr__(name: str):
    """``annfw.import_sklearn``: the scikit-learn importer (annfw.codegen.importers), loaded on first use
    so that ``import annfw`` stays light and loads no layer."""
    if name == "import_sklearn":
        import importlib
        return importlib.import_module("annfw.codegen.importers").import_sklearn
    raise AttributeError(f"module 'annfw' has no attribute {name!r}")
