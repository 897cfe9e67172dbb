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
# Odd symmetry; a2 = usat(2|z|, 20) is twice |z| clamped to 8 - 2**-17 (one USAT
# with a shifted operand on the M4; tanh rounds to 32767 in Q15 from 5.9 on).  [0, 8) is cut into TANH_SEGMENTS segments of
# 2**TANH_SEG_BITS counts (h = 1/4), each with a cubic
#   y = A + (B + (C + D*u)*u)*u,   u = t / 2**14,  t = |z| mod 2**14
# evaluated by Horner's rule with the M4's SMLAWB (acc + (a*b) >> 16, with b
# a signed halfword): with t15 = a2 mod 2**15 (so u = t15 / 2**15) and the coefficients
# stored as int16 scaled by 2**(0, 1, 2, 3), every step is one smlawb:
#   v = smlawb(Ds, t15, Cs);  v = smlawb(v, t15, Bs);  y = smlawb(v, t15, A)
# then y is clamped to [0, 32767] (one USAT) and the sign restored with the
# sign mask m = z >> 31 as (y ^ m) - m.
TANH_IN_FRAC = 16
TANH_OUT_FRAC = 15
TANH_SEG_BITS = 14
TANH_SEGMENTS = 32
TANH_A_MAX = TANH_SEGMENTS * (1 << TANH_SEG_BITS) - 1  # 2**19 - 1 = 8 - 2**-16 in Q16
TANH_Z_LIM = 1 << 29  # pre-activations are clamped to +/- this before tanh (2|z| fits int32)


def sat16(x):
    """Clamp to the int16 range."""
    return np.minimum(np.maximum(np.asarray(x, dtype=np.int64), INT16_MIN), INT16_MAX)  # np.clip, cheaper


def clamp(x, lo: int, hi: int):
    """Clamp to [lo, hi]."""
    return np.minimum(np.maximum(np.asarray(x, dtype=np.int64), lo), hi)  # np.clip, cheaper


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


def pack16(lo, hi):
    """Two int16 in one int32 word: lo in bits 0-15, hi in bits 16-31."""
    lo = np.asarray(lo, dtype=np.int64)
    hi = np.asarray(hi, dtype=np.int64)
    return hi * 65536 + (lo & 0xFFFF)


def lo16(w):
    w = np.asarray(w, dtype=np.int64)
    return ((w & 0xFFFF) ^ 0x8000) - 0x8000


def hi16(w):
    return np.asarray(w, dtype=np.int64) >> 16


def smlad(w, x, acc):
    """acc + lo(w)*lo(x) + hi(w)*hi(x) (the M4's SMLAD without overflow)."""
    return np.asarray(acc, dtype=np.int64) + lo16(w) * lo16(x) + hi16(w) * hi16(x)


def usat(x, n: int):
    """Clamp to [0, 2**n - 1] (the M4's USAT)."""
    return np.minimum(np.maximum(np.asarray(x, dtype=np.int64), 0), (1 << n) - 1)  # np.clip, cheaper


def smlawb(a, b, acc):
    """acc + floor(a * b / 2**16), a int32, b int16 (the M4's SMLAWB)."""
    a = np.asarray(a, dtype=np.int64)
    return np.asarray(acc, dtype=np.int64) + ((a * np.asarray(b, dtype=np.int64)) >> 16)


def _tanh_body(Bs, Cs, Ds, t15):
    """Horner part of the tanh cubic (everything but A)."""
    v = smlawb(Ds, t15, Cs)
    v = smlawb(v, t15, Bs)
    return smlawb(v, t15, 0)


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
        Bs, Cs, Ds = (int(round(c[j] * 2**j)) for j in (1, 2, 3))
        resid = target - _tanh_body(Bs, Cs, Ds, 2 * t)
        A = 0 if i == 0 else int(np.floor((resid.max() + resid.min()) / 2 + 0.5))  # tanh(0) = 0 exactly
        rows.append((min(A, INT16_MAX), Bs, Cs, Ds))
    tab = np.array(rows, dtype=np.int64)
    assert np.all(np.abs(tab) <= INT16_MAX)
    return tab


TANH_TABLE = _fit_tanh_table()


def tanh_q16_q15(z):
    """tanh of an int32 Q16 value (|z| <= 2**29), as int16 Q15 (cubic segments, see above)."""
    z = np.asarray(z, dtype=np.int64)
    a2 = usat(2 * np.abs(z), 20)
    i = a2 >> (TANH_SEG_BITS + 1)
    t15 = a2 & ((1 << (TANH_SEG_BITS + 1)) - 1)
    T = TANH_TABLE
    y = usat(smlawb(smlawb(smlawb(T[i, 3], t15, T[i, 2]), t15, T[i, 1]), t15, T[i, 0]), 15)
    m = z >> 63
    return (y ^ m) - m


# --- annfw-mlp/2 activations (firmware_templates/annfw_act.h.j2) --------------
# sigmoid(x) = (1 + tanh(x/2)) / 2: the input is int32 Q15 of x, which is Q16 of x/2, so the
# tanh table serves both; the output is int16 Q15 in [0, 32767], rounded half up and saturated
# (one USAT).  leaky_relu: x >= 0 ? x : round_half_up(x * alpha_q / 2**15), alpha_q = round(alpha * 2**15)
# (0 <= alpha_q <= 32768; the product of an int16 and alpha_q fits int32); input and output in the
# same Q format.  relu and clip are clamps of the shifted accumulator (annfw_clamp32), no function.
SIGMOID_IN_FRAC = 15
SIGMOID_OUT_FRAC = 15
LEAKY_FRAC = 15


def sigmoid_q15_q15(z):
    """sigmoid of an int32 Q15 value (|z| <= 2**29), as int16 Q15 in [0, 32767]."""
    t = tanh_q16_q15(z)
    return usat((t + 32769) >> 1, 15)


def leaky_alpha_q(alpha: float) -> int:
    """The leaky_relu slope as a Q15 multiplier (0 <= alpha <= 1 -> 0..32768)."""
    return int(round(alpha * (1 << LEAKY_FRAC)))


def leaky_q15(x, alpha_q: int):
    """leaky_relu of int16 values x: x where x >= 0, else (x * alpha_q + 2**14) >> 15."""
    x = np.asarray(x, dtype=np.int64)
    return np.where(x >= 0, x, (x * alpha_q + (1 << (LEAKY_FRAC - 1))) >> LEAKY_FRAC)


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


# --- the Q30 tanh (``--max-error``: a layer whose error the bound must not carry) ------------------
# Input: int32 in Q20 (|z| <= 2**30).  Output: int32 in Q30.  Odd symmetry as tanh_q16_q15; a =
# min(|z|, TANHW_A_MAX) (tanh(10) = 1 - 4e-9, within 5 LSB of Q30 of 1); [0, 10) is cut into
# TANHW_SEGMENTS segments of 2**TANHW_SEG_BITS counts (h = 1/4), each with a quintic in
# u = t / 2**18, t = a mod 2**18, int32 coefficients in Q30, evaluated by Horner's rule with
# int64 products and floor shifts:  v = c5;  v = c_k + ((v * t) >> 18) for k = 4 .. 0;
# then v is clamped to [0, 2**30] and the sign restored.  The table lives in its own shared file,
# annfw_tanh_q30.c (symbol annfw_tanh_q30_table), declared with the function in annfw_tanh_q30.h,
# so a model using it links beside models using the Q15 table.
TANHW_IN_FRAC = 20
TANHW_OUT_FRAC = 30
TANHW_SEG_BITS = 18
TANHW_SEGMENTS = 40
TANHW_DEGREE = 5
TANHW_A_MAX = TANHW_SEGMENTS * (1 << TANHW_SEG_BITS) - 1   # 10 - 2**-20 in Q20
TANHW_Z_LIM = 1 << 30
TANHW_ONE = 1 << TANHW_OUT_FRAC
SIGMOIDW_IN_FRAC = 19    # Q19 of x is Q20 of x/2


def _tanhw_poly(T, i, t):
    v = T[i, TANHW_DEGREE]
    for k in range(TANHW_DEGREE - 1, -1, -1):
        v = T[i, k] + ((v * t) >> TANHW_SEG_BITS)
    return v


def _fit_tanhw_table() -> np.ndarray:
    """Per-segment int32 coefficients (c0 .. c5) in Q30: least squares in float64 (on every 16th
    count; the first segment through 0, so tanh(0) = 0), rounded, then c0 centred on the integer
    formula's error band (on every 4th count; the error is then measured on every count,
    codegen/tanh_q30.py)."""
    h = 1 << TANHW_SEG_BITS
    t = np.arange(0, h, 4, dtype=np.int64)
    ts = t[::4]
    V = np.stack([(ts / h) ** k for k in range(TANHW_DEGREE + 1)], axis=1)
    rows = []
    for i in range(TANHW_SEGMENTS):
        target = np.tanh((i * h + ts) / 2.0**TANHW_IN_FRAC) * 2.0**TANHW_OUT_FRAC
        c = np.linalg.lstsq(V[:, 1:] if i == 0 else V, target, rcond=None)[0]
        c = np.concatenate([[0.0], c]) if i == 0 else c
        row = np.array([0] + [int(round(v)) for v in c[1:]], dtype=np.int64)
        if i:
            full = np.tanh((i * h + t) / 2.0**TANHW_IN_FRAC) * 2.0**TANHW_OUT_FRAC
            resid = full - _tanhw_poly(row[None, :], 0, t)
            row[0] = int(np.floor((resid.max() + resid.min()) / 2 + 0.5))
        rows.append(row)
    tab = np.array(rows, dtype=np.int64)
    assert np.all(np.abs(tab) <= INT32_MAX)
    return tab


_TANHW: list[np.ndarray] = []


def tanhw_table() -> np.ndarray:
    """The Q30 tanh's coefficients, (TANHW_SEGMENTS, 6) int64 (fitted once, on first use)."""
    if not _TANHW:
        _TANHW.append(_fit_tanhw_table())
    return _TANHW[0]


def tanh_q20_q30(z):
    """tanh of an int32 Q20 value (|z| <= 2**30), as int32 Q30 (quintic segments, see above)."""
    z = np.asarray(z, dtype=np.int64)
    a = np.minimum(np.abs(z), TANHW_A_MAX)
    i = a >> TANHW_SEG_BITS
    t = a & ((1 << TANHW_SEG_BITS) - 1)
    y = np.minimum(np.maximum(_tanhw_poly(tanhw_table(), i, t), 0), TANHW_ONE)
    m = z >> 63
    return (y ^ m) - m


def sigmoid_q19_q30(z):
    """sigmoid of an int32 Q19 value (|z| <= 2**30), as int32 Q30 in [0, 2**30]: (tanh_q20_q30(z) + 2**30 + 1) >> 1."""
    return (tanh_q20_q30(z) + TANHW_ONE + 1) >> 1


def sigmoid_from_tanhw(t):
    """sigmoid_q19_q30 from the tanh_q20_q30 value of the same argument."""
    return (np.asarray(t, dtype=np.int64) + TANHW_ONE + 1) >> 1


_TANHW_VAL: list[np.ndarray] = []


def tanhw_values() -> np.ndarray:
    """tanh_q20_q30 of every count of [0, TANHW_A_MAX] (int32; computed once, 42 MB)."""
    if not _TANHW_VAL:
        out = np.empty(TANHW_A_MAX + 1, dtype=np.int32)
        step = 1 << 21
        for a in range(0, TANHW_A_MAX + 1, step):
            b = min(a + step, TANHW_A_MAX + 1)
            out[a:b] = tanh_q20_q30(np.arange(a, b, dtype=np.int64))
        _TANHW_VAL.append(out)
    return _TANHW_VAL[0]


def tanhw_extremes(a: int, b: int) -> tuple[int, int]:
    """(min, max) of tanh_q20_q30 over every integer of [a, b], 0 <= a <= b (every count evaluated)."""
    y = tanhw_values()
    a, b = min(a, TANHW_A_MAX), min(b, TANHW_A_MAX)   # beyond TANHW_A_MAX: its value
    s = y[a:b + 1]
    return int(s.min()), int(s.max())
