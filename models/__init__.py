"""annfw.models: what the system is. Model files, plant simulators, training and identification.

Knows nothing of C or of links: imports only ``annfw.errors``/``annfw.files`` outside itself.
"""

from pathlib import Path

SHIPPED_DIR = Path(__file__).resolve().parent
SHIPPED_BOARD = SHIPPED_DIR / "eps_rack.toml"
