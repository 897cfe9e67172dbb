"""annfw HIL harness: protocol codec, link layer, transports, sessions and recordings.

The wire protocol is specified in ``docs/hil-protocol.md``; the firmware side of
the link layer lives in ``firmware_templates/link/``.
"""

from __future__ import annotations

PROTOCOL_VERSION = 2

__all__ = ["PROTOCOL_VERSION"]
