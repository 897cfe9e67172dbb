"""Build-and-run targets other than the host compiler (see docs/cortex-m.md)."""
