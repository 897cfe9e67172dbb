"""annfw.codegen: model -> fixed-point plan -> C -> proof (bit-exact references, rendering, verification)."""

from annfw import __version__

__all__ = ["__version__"]
