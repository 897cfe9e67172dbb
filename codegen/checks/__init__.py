"""Check objects of the firmware blocks for ``annfw verify`` (one module per block)."""
