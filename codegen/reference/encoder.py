"""Bit-exact Python reference of the ``encoder`` block (firmware_templates/encoder.*.j2).

Vectorised over a batch of independent encoder instances (axis 0).  Every
method takes an optional boolean ``mask``: the operation applies only where it
is true, so a batch can run different operations in the same step
(:meth:`EncoderReference.step`).  Integer semantics come from
:mod:`annfw.codegen.fixed`; the constants from :class:`annfw.codegen.checks.encoder.EncoderParams`
(``params.constants()``).  docs/encoder.md describes the formats.

State (dict of int64 arrays, shape (batch,)):
  count      raw multi-turn count, encoder sense, held as uint32 (0 .. 2**32-1)
  theta      angle within the revolution, encoder sense, 0 .. CPR-1
  last_raw   last hardware counter value;  last_ab  last A/B/I levels
  flags      F_HAVE_AB | F_HAVE_RAW | F_HOMED | F_SPD
  bad_run    consecutive bad index pulses
  errors, index_good, index_bad   saturating uint16 counters
  spd_count, spd_t   count and edge time of the last speed window with an edge
  speed      last speed estimate (output format)
"""

from __future__ import annotations

import numpy as np

from .. import fixed

F_HAVE_AB = 1
F_HAVE_RAW = 2
F_HOMED = 4
F_SPD = 8

OP_LEVELS, OP_COUNTER, OP_INDEX, OP_SPEED, OP_SETPOS = 0, 1, 2, 3, 4

U32 = (1 << 32) - 1
SAT16 = 0xFFFF
OUT_FIELDS = ("pos", "speed", "mech", "elec", "steer", "homed", "errors", "index_good", "index_bad")


def _m(mask, n):
    return np.ones(n, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)


class EncoderReference:
    """ABI / hardware-counter decoder, index homing, angles and M/T speed."""

    def __init__(self, params):
        self.params = params
        self.k = params.constants()

    # --- state -----------------------------------------------------------
    def init_state(self, batch: int) -> dict[str, np.ndarray]:
        z = lambda: np.zeros(batch, dtype=np.int64)  # noqa: E731
        return {k: z() for k in ("count", "theta", "last_raw", "last_ab", "flags", "bad_run", "errors",
                                 "index_good", "index_bad", "spd_count", "spd_t", "speed")}

    def set_position(self, st, pos, mask=None):
        """Preset the multi-turn position (motor sense, int32) without touching the angle."""
        k = self.k
        m = _m(mask, st["count"].shape[0])
        if not m.any():
            return  # nothing to update (a cheap exit for PIL at batch size 1)
        pos = np.asarray(pos, dtype=np.int64) & U32
        new = pos if k.direction > 0 else (-pos) & U32
        shift = (new - st["count"]) & U32
        st["spd_count"] = np.where(m, (st["spd_count"] + shift) & U32, st["spd_count"])
        st["count"] = np.where(m, new, st["count"])

    # --- helpers -----------------------------------------------------------
    def _add_theta(self, theta, d):
        """(theta + d) mod CPR for |d| <= 32768."""
        k = self.k
        r = fixed.mulmod(np.abs(d), 1, k.cpr, k.th_r, k.th_s)
        up = theta + r
        up = np.where(up >= k.cpr, up - k.cpr, up)
        dn = np.where(theta >= r, theta - r, theta + k.cpr - r)
        return np.where(d >= 0, up, dn)

    def _step(self, st, d, m):
        """Move by d counts (encoder sense) where m."""
        st["count"] = np.where(m, (st["count"] + d) & U32, st["count"])
        st["theta"] = np.where(m, self._add_theta(st["theta"], d), st["theta"])

    @staticmethod
    def _inc16(x, m):
        return np.where(m & (x < SAT16), x + 1, x)

    def _sdelta(self, raw, last):
        M = self.k.modulus
        d = raw - last
        d = np.where(d < 0, d + M, d)
        return np.where(d > M // 2, d - M, d)

    def _index_at(self, st, at, m):
        """An index pulse seen at angle ``at`` (0..CPR-1, encoder sense), where m."""
        k = self.k
        if not np.any(m):
            return
        e = at - k.index_count
        e = np.where(e < 0, e + k.cpr, e)
        e = np.where(e > k.cpr // 2, e - k.cpr, e)
        homed = (st["flags"] & F_HOMED) != 0
        good = m & (~homed | ((e >= -k.index_window) & (e <= k.index_window)))
        bad = m & ~good
        # correct by -e
        st["count"] = np.where(good, (st["count"] - e) & U32, st["count"])
        st["spd_count"] = np.where(good, (st["spd_count"] - e) & U32, st["spd_count"])
        th = st["theta"] - e
        th = np.where(th < 0, th + k.cpr, np.where(th >= k.cpr, th - k.cpr, th))
        st["theta"] = np.where(good, th, st["theta"])
        st["flags"] = np.where(good, st["flags"] | F_HOMED, st["flags"])
        st["index_good"] = self._inc16(st["index_good"], good)
        st["index_bad"] = self._inc16(st["index_bad"], bad)
        run = np.where(good, 0, np.where(bad, st["bad_run"] + 1, st["bad_run"]))
        drop = bad & (run >= k.index_bad_limit)
        st["bad_run"] = np.where(drop, 0, run)
        st["flags"] = np.where(drop, st["flags"] & ~F_HOMED, st["flags"])

    # --- inputs --------------------------------------------------------------
    def update_levels(self, st, abi, mask=None):
        """One sample of the A/B/I levels: bit 1 = A, bit 0 = B, bit 2 = I (index)."""
        k = self.k
        m = _m(mask, st["count"].shape[0])
        abi = np.asarray(abi, dtype=np.int64) & 7
        have = (st["flags"] & F_HAVE_AB) != 0
        t = k.qdec[((st["last_ab"] & 3) << 2) | (abi & 3)]
        live = m & have
        illegal = live & (t == k.qdec_illegal)
        st["errors"] = self._inc16(st["errors"], illegal)
        d = np.where(live & ~illegal, t, 0)
        self._step(st, d, live & (d != 0))
        if k.index_present:
            rise = live & ((abi & 4) != 0) & ((st["last_ab"] & 4) == 0)
            self._index_at(st, st["theta"], rise)
        st["last_ab"] = np.where(m, abi, st["last_ab"])
        st["flags"] = np.where(m, st["flags"] | F_HAVE_AB, st["flags"])

    def update_counter(self, st, raw, mask=None):
        """One reading of the hardware quadrature counter (0 .. modulus-1)."""
        k = self.k
        m = _m(mask, st["count"].shape[0])
        raw = np.asarray(raw, dtype=np.int64) & 0xFFFF
        ok = m & (raw < k.modulus)
        st["errors"] = self._inc16(st["errors"], m & ~ok)
        have = (st["flags"] & F_HAVE_RAW) != 0
        d = self._sdelta(raw, st["last_raw"])
        self._step(st, d, ok & have)
        st["last_raw"] = np.where(ok, raw, st["last_raw"])
        st["flags"] = np.where(ok, st["flags"] | F_HAVE_RAW, st["flags"])

    def index_capture(self, st, cap, mask=None):
        """The hardware counter value latched at an index edge (timer capture)."""
        k = self.k
        m = _m(mask, st["count"].shape[0])
        if not k.index_present or not m.any():
            return
        cap = np.asarray(cap, dtype=np.int64) & 0xFFFF
        ok = m & (cap < k.modulus)
        st["errors"] = self._inc16(st["errors"], m & ~ok)
        live = ok & ((st["flags"] & F_HAVE_RAW) != 0)
        at = self._add_theta(st["theta"], self._sdelta(cap, st["last_raw"]))
        self._index_at(st, at, live)

    def speed_update(self, st, t_edge, t_now, mask=None):
        """Mixed M/T speed sample (loop rate): t_edge = capture time of the latest edge, t_now = now."""
        k = self.k
        m = _m(mask, st["count"].shape[0])
        if not m.any():
            return
        t_edge = np.asarray(t_edge, dtype=np.int64) & U32
        t_now = np.asarray(t_now, dtype=np.int64) & U32
        valid = (st["flags"] & F_SPD) != 0
        first = m & ~valid
        dn = fixed.wrap32(st["count"] - st["spd_count"])
        moved = m & valid & (dn != 0)
        still = m & valid & (dn == 0)
        # M/T: edges counted over the time between the last edges of two windows
        dt = (t_edge - st["spd_t"]) & U32
        dt = np.where(dt == 0, 1, dt)
        n = np.minimum(np.abs(dn), k.spd_nclamp)
        q = np.minimum((n * k.spd_k) // dt, fixed.INT32_MAX)
        neg = (dn < 0) != (k.direction < 0)
        v_moved = np.where(neg, -q, q)
        # T bound: no edge for `el` ticks means |speed| < 1 count / el
        el = (t_now - st["spd_t"]) & U32
        el1 = np.where(el == 0, 1, el)
        b = k.spd_k // el1
        mag = np.abs(st["speed"])
        lim = np.where(st["speed"] < 0, -b, b)
        v_still = np.where(el >= k.spd_timeout, 0, np.where(mag > b, lim, st["speed"]))
        st["speed"] = np.where(first, 0, np.where(moved, v_moved, np.where(still, v_still, st["speed"])))
        upd = first | moved
        st["spd_count"] = np.where(upd, st["count"], st["spd_count"])
        st["spd_t"] = np.where(upd, t_edge, st["spd_t"])
        st["flags"] = np.where(m, st["flags"] | F_SPD, st["flags"])

    # --- outputs -------------------------------------------------------------
    def position(self, st):
        """Multi-turn position, motor sense, int32 counts (wraps at +/-2**31)."""
        c = st["count"] if self.k.direction > 0 else (-st["count"]) & U32
        return fixed.wrap32(c)

    def mech_angle(self, st):
        """Mechanical angle within the revolution, motor sense, 0..CPR-1 (1/CPR turn)."""
        k = self.k
        th = st["theta"]
        return th if k.direction > 0 else np.where(th == 0, 0, k.cpr - th)

    def elec_angle(self, st):
        """Electrical angle 0..CPR-1 in 1/CPR electrical turn: (P * (mech - align)) mod CPR."""
        k = self.k
        m = self.mech_angle(st) - k.align
        m = np.where(m < 0, m + k.cpr, m)
        return fixed.mulmod(m, k.pole_pairs, k.cpr, k.el_r, k.el_s)

    def steer_angle(self, st):
        """Steering angle, int16 degrees * 2**steer_frac, saturated to +/-32767."""
        k = self.k
        p = self.position(st)
        return fixed.clamp(fixed.rshift_round(p * k.steer_k, k.steer_s), -32767, 32767)

    def steer_angle_float(self, st):
        """The same in float64 (real degrees * 2**frac, clipped), for the error figure."""
        k = self.k
        return np.clip(self.position(st) * k.steer_exact, -32767, 32767)

    def outputs(self, st) -> dict[str, np.ndarray]:
        return {"pos": self.position(st), "speed": st["speed"].copy(), "mech": self.mech_angle(st),
                "elec": self.elec_angle(st), "steer": self.steer_angle(st),
                "homed": ((st["flags"] & F_HOMED) != 0).astype(np.int64), "errors": st["errors"].copy(),
                "index_good": st["index_good"].copy(), "index_bad": st["index_bad"].copy()}

    # --- sequences -------------------------------------------------------------
    def step(self, st, op, a, b, c):
        """One runner record per instance: op (OP_*), a (uint16), b, c (uint32). Returns outputs."""
        op = np.asarray(op)
        self.update_levels(st, a, op == OP_LEVELS)
        self.update_counter(st, a, op == OP_COUNTER)
        self.index_capture(st, a, op == OP_INDEX)
        self.speed_update(st, b, c, op == OP_SPEED)
        self.set_position(st, fixed.wrap32(b), op == OP_SETPOS)
        return self.outputs(st)

    def run(self, op, a, b, c, init_pos=None):
        """Sequences of shape (batch, steps); returns {field: (batch, steps)}."""
        batch, steps = op.shape
        st = self.init_state(batch)
        if init_pos is not None:
            self.set_position(st, init_pos)
        out = {f: np.empty((batch, steps), dtype=np.int64) for f in OUT_FIELDS}
        out["steer_float"] = np.empty((batch, steps))
        for j in range(steps):
            o = self.step(st, op[:, j], a[:, j], b[:, j], c[:, j])
            for f in OUT_FIELDS:
                out[f][:, j] = o[f]
            out["steer_float"][:, j] = self.steer_angle_float(st)
        return out
