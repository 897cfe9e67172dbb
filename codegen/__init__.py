"""annfw code generation: fixed-point plans, bit-exact references, C rendering and verification."""

__version__ = "0.1.0"
