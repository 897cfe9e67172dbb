"""Float64 reference PID of ``000_3e97e16e7bdeaa94.txt`` eq. (1), sampled at 400 Hz.

``u = K1 e + K2 int(e) dt + K3 de/dt`` with the paper's gains K1 = 0.113,
K2 = 2.016, K3 = 0.0000025 (Fig. 4(b)).

Units (the paper gives none; chosen here, see docs/plants.md):

* error ``e = r - y`` in degrees of steering angle;
* output ``u`` in volts: the signed average line voltage the six-step drive
  applies to the motor (the paper's "voltage reference for the BLDCM
  switching device", Sec. IV), limited to +-12 V, the supply.

So K1 is in V/deg, K2 in V/(deg s), K3 in V s/deg.

Discretisation (Ts = 1/fs):

* integral by backward Euler, ``I += K2 Ts e``, with anti-windup by
  conditional integration: when the step would drive the output past a
  limit, ``I`` only grows to where ``P + I + D`` meets the limit (and is
  never pulled back by the clamp); ``I`` is also clamped to the output limits;
* derivative on the measurement (no kick on reference steps) through a
  first-order low-pass of time constant ``tau_d``:
  ``D = a D + (1 - a) (-K3 (y - y_prev) / Ts)``, ``a = tau_d / (tau_d + Ts)``;
* ``u = clamp(K1 e + I + D)``.

Optional reference slew-rate limit ``r_rate_dps`` (deg/s, board key
``reference_rate_dps``, docs/pid.md): the error is ``r_lim - y`` where
``r_lim`` starts at the measurement on the first step after a reset and
then moves toward ``r`` by at most ``r_rate_dps Ts`` per step.

The fixed-point firmware PID is compared against this class.
"""

from __future__ import annotations

from dataclasses import dataclass

K1_PAPER = 0.113
K2_PAPER = 2.016
K3_PAPER = 0.0000025


@dataclass
class PidFloat:
    """Positional PID with output limit, conditional-integration anti-windup, filtered D on y."""

    k1: float = K1_PAPER
    k2: float = K2_PAPER
    k3: float = K3_PAPER
    fs: float = 400.0
    u_max: float = 12.0
    u_min: float = -12.0
    tau_d: float = 0.005  # s, derivative filter time constant (two samples)
    r_rate_dps: float | None = None  # deg/s, reference slew-rate limit; None: off

    def __post_init__(self) -> None:
        if self.fs <= 0:
            raise ValueError("fs must be positive")
        if self.u_min >= self.u_max:
            raise ValueError("u_min must be below u_max")
        self.reset()

    def reset(self) -> None:
        """Zero the integrator and the derivative filter; the next step has no D kick."""
        self.integral = 0.0
        self.d_term = 0.0
        self._y_prev: float | None = None
        self.r_lim: float | None = None  # the rate-limited reference (deg), with r_rate_dps
        self.u = 0.0

    def step(self, r_deg: float, y_meas_deg: float) -> float:
        """One sample: reference and measured steering angle (deg) -> command (V)."""
        ts = 1.0 / self.fs
        if self.r_rate_dps is not None:   # the ramp starts at y on the first step since reset
            if self._y_prev is None:
                self.r_lim = y_meas_deg
            else:
                dr = self.r_rate_dps * ts
                self.r_lim += min(max(r_deg - self.r_lim, -dr), dr)
            r_deg = self.r_lim
        e = r_deg - y_meas_deg
        if self._y_prev is None:
            self._y_prev = y_meas_deg
        a = self.tau_d / (self.tau_d + ts)
        self.d_term = a * self.d_term + (1.0 - a) * (-self.k3 * (y_meas_deg - self._y_prev) / ts)
        self._y_prev = y_meas_deg
        p = self.k1 * e
        i_new = self.integral + self.k2 * ts * e
        u_try = p + i_new + self.d_term
        if u_try > self.u_max and e > 0:  # integrate only up to the limit, never past it
            i_new = max(self.integral, self.u_max - p - self.d_term)
        elif u_try < self.u_min and e < 0:
            i_new = min(self.integral, self.u_min - p - self.d_term)
        self.integral = min(max(i_new, self.u_min), self.u_max)
        u = p + self.integral + self.d_term
        self.u = min(max(u, self.u_min), self.u_max)
        return self.u
