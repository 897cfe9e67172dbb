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
# Input: int32 in Q16 (real = z / 65536).  Output: int16 in Q15.
# Odd symmetry; |z| is clamped to TANH_A_MAX (6 - 2**-16), beyond which tanh
# rounds to 32767 in Q15 anyway.  [0, 6) is cut into TANH_SEGMENTS segments of
# 2**TANH_SEG_BITS counts (h = 1/4), each with a cubic
#   y = A + (B + (C + D*u)*u)*u,   u = t / 2**S,  t = |z| mod 2**S,  S = TANH_SEG_BITS
# evaluated by Horner's rule in integers, each coefficient stored as int16
# scaled by 2**k (k = TANH_COEF_BITS = (0, kB, kC, kD)):
#   v = Ds
#   v = Cs + rshift_round(v * t, S + kD - kC)
#   v = Bs + rshift_round(v * t, S + kC - kB)
#   y = A  + rshift_round(v * t, S + kB)
# Every product stays below 2**30, so int32 arithmetic is exact.
TANH_IN_FRAC = 16
TANH_OUT_FRAC = 15
TANH_SEG_BITS = 14
TANH_SEGMENTS = 24
TANH_COEF_BITS = (0, 1, 5, 7)
TANH_A_MAX = TANH_SEGMENTS * (1 << TANH_SEG_BITS) - 1  # 393215 = 6 - 2**-16 in Q16
TANH_Z_LIM = 1 << 30  # pre-activations are clamped to +/- this before tanh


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


def shift(x, n):
    """Scale by 2**-n: rounding right shift where n > 0, exact left shift where n <= 0.

    ``n`` may be an array broadcast against ``x`` (one shift per neuron).
    """
    x = np.asarray(x, dtype=np.int64)
    n = np.asarray(n, dtype=np.int64)
    rn = np.maximum(n, 0)
    rnd = np.where(n > 0, np.left_shift(np.int64(1), np.maximum(rn - 1, 0)), 0)
    right = (x + rnd) >> rn
    left = x * np.left_shift(np.int64(1), np.maximum(-n, 0))
    return np.where(n >= 0, right, left)


def _tanh_body(Bs, Cs, Ds, t):
    """Horner part of the tanh polynomial (everything but A)."""
    S = TANH_SEG_BITS
    _, kB, kC, kD = TANH_COEF_BITS
    v = Ds
    v = Cs + rshift_round(v * t, S + kD - kC)
    v = Bs + rshift_round(v * t, S + kC - kB)
    return rshift_round(v * t, S + kB)


def _fit_tanh_table() -> np.ndarray:
    """Per-segment (A, Bs, Cs, Ds) int16 coefficients: least squares, then A centred on the integer formula."""
    h = 1 << TANH_SEG_BITS
    t = np.arange(h, dtype=np.int64)
    u = t / h
    V = np.stack([np.ones_like(u), u, u * u, u * u * u], axis=1)
    rows = []
    for i in range(TANH_SEGMENTS):
        target = np.tanh((i * h + t) / (1 << TANH_IN_FRAC)) * (1 << TANH_OUT_FRAC)
        c = np.linalg.lstsq(V, target, rcond=None)[0]
        Bs, Cs, Ds = (int(round(c[j] * (1 << TANH_COEF_BITS[j]))) for j in (1, 2, 3))
        resid = target - _tanh_body(Bs, Cs, Ds, t)
        A = int(np.floor((resid.max() + resid.min()) / 2 + 0.5))
        rows.append((min(A, INT16_MAX), Bs, Cs, Ds))
    tab = np.array(rows, dtype=np.int64)
    assert np.all(np.abs(tab) <= INT16_MAX)
    return tab


TANH_TABLE = _fit_tanh_table()


def tanh_q16_q15(z):
    """tanh of an int32 Q16 value, as int16 Q15 (cubic segments, see above)."""
    z = np.asarray(z, dtype=np.int64)
    neg = z < 0
    a = np.minimum(np.abs(z), TANH_A_MAX)
    i = a >> TANH_SEG_BITS
    t = a & ((1 << TANH_SEG_BITS) - 1)
    y = TANH_TABLE[i, 0] + _tanh_body(TANH_TABLE[i, 1], TANH_TABLE[i, 2], TANH_TABLE[i, 3], t)
    y = np.minimum(y, INT16_MAX)
    return np.where(neg, -y, y)


# --- modular integer helpers (encoder, six-step) ------------------------------
# C twins: annfw_wrap32, annfw_mulmod_u32 in annfw_fixed.h.

def wrap32(x):
    """Two's-complement int32 view of x mod 2**32 (C: annfw_wrap32 of a uint32_t)."""
    x = np.asarray(x, dtype=np.int64)
    return ((x + (1 << 31)) & 0xFFFFFFFF) - (1 << 31)


def mulmod_params(a: int, c: int, m_max: int) -> tuple[int, int]:
    """(r, s) for :func:`mulmod`: the largest s <= 31 with m_max * floor(a * 2**s / c) < 2**32.

    Requires a, c, m_max >= 1, a * m_max < 2**32 and m_max <= 2**s.
    """
    if a < 1 or c < 1 or m_max < 1 or a * m_max >= 1 << 32:
        raise ValueError(f"mulmod_params: out of range a={a} c={c} m_max={m_max}")
    for s in range(31, -1, -1):
        r = (a << s) // c
        if m_max * r < 1 << 32:
            break
    if m_max > 1 << s:
        raise ValueError(f"mulmod_params: no shift for a={a} c={c} m_max={m_max}")
    return r, s


def mulmod(m, a: int, c: int, r: int, s: int):
    """(a * m) mod c for 0 <= m <= m_max, without division: q = (m*r) >> s is floor(a*m/c)
    or one less (because m <= 2**s), so one conditional subtract corrects the remainder.
    (r, s) come from :func:`mulmod_params`; every intermediate fits uint32."""
    m = np.asarray(m, dtype=np.int64)
    q = (m * r) >> s
    x = a * m - q * c
    return np.where(x >= c, x - c, x)
