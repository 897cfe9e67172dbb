"""The ``commutation_step`` check: the composed fast step over long closed-loop runs.

Same closed-loop machinery as :mod:`annfw.codegen.checks.control_step` (one runner
for both), with 12 fast steps per control step, counting fast steps, and the
stress scenarios: the control loop pausing long enough for the command word to
go stale (the fast step must coast), and hardware-counter glitches.
"""

from __future__ import annotations

from .control_step import ControlStepCheck

NAME = "commutation_step"


class CommutationStepCheck(ControlStepCheck):
    """Bit-exact check of annfw_commutation_step (control steps interleaved)."""

    name = NAME
    k_fast = 12
    stress = True
    count_type = 0
    bench_note = None   # the fast step's cost does not depend on the scenario (46 / 46)
