"""Fixed-point semantics of annfw, in numpy.

This module and ``firmware_templates/annfw_fixed.h`` are the only two places
where the arithmetic is written down.  Every function here has a C twin of
the same name (``annfw_<name>``) and computes exactly the same integers.

Conventions (see docs/fixed-point.md):

* Values are held in numpy ``int64`` arrays so that no intermediate wraps in
  Python; the C twin uses the narrowest type that the plan proves safe.
* Right shifts are arithmetic (floor).  ``rshift_round`` rounds half up:
  ``(x + 2**(n-1)) >> n``.
* Saturation clamps; nothing ever wraps.
"""

from __future__ import annotations

import numpy as np

INT16_MIN = -32768
INT16_MAX = 32767
INT32_MIN = -(2**31)
INT32_MAX = 2**31 - 1

# --- tanh -------------------------------------------------------------------
# Input: int16 in Q12 (real = z / 4096, so [-8, 8)).  Output: int16 in Q15.
# Odd symmetry; |z| is clamped to TANH_A_MAX; the domain [0, 6) is cut into
# TANH_SEGMENTS segments of 2**TANH_SEG_BITS counts (h = 1/8), each with a
# quadratic  y = A + (B + C*u)*u,  u = t / 2**TANH_SEG_BITS, evaluated as
#   r = Bs + rshift_round(Cs * t, TANH_SEG_BITS + TANH_C_BITS - TANH_B_BITS)
#   y = A  + rshift_round(r * t,  TANH_SEG_BITS + TANH_B_BITS)
# with Bs = B * 2**TANH_B_BITS and Cs = C * 2**TANH_C_BITS (r = 2**TANH_B_BITS * (B + C*u)).
TANH_IN_FRAC = 12
TANH_OUT_FRAC = 15
TANH_SEG_BITS = 9
TANH_SEGMENTS = 48
TANH_B_BITS = 2  # B is stored as B * 2**TANH_B_BITS
TANH_C_BITS = 7  # C is stored as C * 2**TANH_C_BITS
TANH_A_MAX = TANH_SEGMENTS * (1 << TANH_SEG_BITS) - 1  # 24575, i.e. 6 - 2**-12


def sat16(x):
    """Clamp to the int16 range."""
    return np.clip(np.asarray(x, dtype=np.int64), INT16_MIN, INT16_MAX)


def clamp(x, lo: int, hi: int):
    """Clamp to [lo, hi]."""
    return np.clip(np.asarray(x, dtype=np.int64), lo, hi)


def rshift_round(x, n: int):
    """Arithmetic right shift by n >= 0 bits, rounding half up (toward +inf)."""
    x = np.asarray(x, dtype=np.int64)
    if n == 0:
        return x
    return (x + (1 << (n - 1))) >> n


def shift(x, n: int):
    """Scale by 2**-n: rounding right shift for n > 0, exact left shift for n <= 0."""
    x = np.asarray(x, dtype=np.int64)
    if n >= 0:
        return rshift_round(x, n)
    return x * (1 << (-n))


def _fit_tanh_table() -> np.ndarray:
    """Per-segment (A, B4, C64) int16 coefficients, fitted then centred on the exact integer formula."""
    h = 1 << TANH_SEG_BITS
    t = np.arange(h, dtype=np.float64)
    u = t / h
    rows = []
    for i in range(TANH_SEGMENTS):
        z = (i * h + t) / (1 << TANH_IN_FRAC)
        target = np.tanh(z) * (1 << TANH_OUT_FRAC)
        # least-squares quadratic in u, then quantise B and C
        V = np.stack([np.ones_like(u), u, u * u], axis=1)
        a, b, c = np.linalg.lstsq(V, target, rcond=None)[0]
        b4, c64 = int(round(b * (1 << TANH_B_BITS))), int(round(c * (1 << TANH_C_BITS)))
        ti = np.arange(h, dtype=np.int64)
        body = rshift_round((b4 + rshift_round(c64 * ti, TANH_SEG_BITS + TANH_C_BITS - TANH_B_BITS)) * ti,
                            TANH_SEG_BITS + TANH_B_BITS)
        # choose A to centre the integer error band (minimax in A)
        resid = target - body
        a_int = int(np.floor((resid.max() + resid.min()) / 2 + 0.5))
        rows.append((min(a_int, INT16_MAX), b4, c64))
    tab = np.array(rows, dtype=np.int64)
    assert np.all(np.abs(tab) <= INT16_MAX)
    return tab


TANH_TABLE = _fit_tanh_table()


def tanh_q12_q15(z):
    """tanh of an int16 Q12 value, as int16 Q15 (table with quadratic interpolation)."""
    z = np.asarray(z, dtype=np.int64)
    neg = z < 0
    a = np.minimum(np.abs(z), TANH_A_MAX)
    i = a >> TANH_SEG_BITS
    t = a & ((1 << TANH_SEG_BITS) - 1)
    A = TANH_TABLE[i, 0]
    B4 = TANH_TABLE[i, 1]
    C64 = TANH_TABLE[i, 2]
    r = B4 + rshift_round(C64 * t, TANH_SEG_BITS + TANH_C_BITS - TANH_B_BITS)
    y = A + rshift_round(r * t, TANH_SEG_BITS + TANH_B_BITS)
    y = np.minimum(y, INT16_MAX)
    return np.where(neg, -y, y)
