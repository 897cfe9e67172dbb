"""Python bit-exact references of the firmware blocks, one module per block.

Each module has the same name as its template in firmware_templates/.
"""
