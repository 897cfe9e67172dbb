"""A scalar twin of the drive check's rack (``codegen.checks.control_step.RackPlant``) for PIL.

``RackPlant`` is vectorised for the verify runs (thousands of racks); a PIL session
drives one, and numpy at batch size 1 costs more than the physics.  :class:`ScalarRack`
takes over the state and the drawn parameters of a one-rack ``RackPlant`` and steps it
with Python floats, operation for operation in the same order, so every state value,
HAL input and index capture is bit-identical to ``RackPlant``'s
(``tests/hil/test_fast_pil.py`` steps both side by side).
"""

from __future__ import annotations

# The class lives in codegen/drive_plant.py next to the calibrated rack (codegen.drive_sim,
# which annfw sim and the drive PIL share, may not import hil); re-exported here.
from codegen.drive_plant import ScalarRack, _backemf  # noqa: F401
