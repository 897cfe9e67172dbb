"""Planar single-pendulum gantry crane of ``002_9ef5fede1522998d.txt`` (eq. (1)-(4), Table I).

Re-derivation (the printed eq. (1)-(2) are damaged in their U_m terms).
Cart position ``x_c`` (positive right), pendulum angle ``alpha`` (0 hanging
down, positive counter-clockwise, so the bob sits at
``(x_c + l_p sin alpha, -l_p cos alpha)``), ``I_p`` about the centre of gravity.

Lagrangian ``L = T - V`` with::

    T = 1/2 (M_c + M_p) xd^2 + M_p l_p cos(alpha) xd ad + 1/2 (I_p + M_p l_p^2) ad^2
    V = -M_p g l_p cos(alpha)

gives, with the generalised forces ``F - B_eq xd`` on the cart and
``-B_p ad`` on the pendulum::

    (M_c + M_p) xdd + M_p l_p cos(a) add - M_p l_p sin(a) ad^2 = F - B_eq xd
    M_p l_p cos(a) xdd + (I_p + M_p l_p^2) add + M_p g l_p sin(a) = -B_p ad

The cart force of the DC motor through gearbox and pinion (armature
inductance neglected, as the paper does) is::

    F = eta_g K_g eta_m K_t (U_m - K_g K_m xd / r_mp) / (R_m r_mp)

Solving the 2x2 system (determinant
``(M_c + M_p) I_p + M_c M_p l_p^2 + M_p^2 l_p^2 sin^2(a)``, the printed
denominator) reproduces every term of eq. (1)-(2) except the damaged ones:
the input enters ``xdd`` as ``+(I_p + M_p l_p^2) b_u U_m / den`` (not
multiplied twice by ``I_p + M_p l_p^2``) and ``add`` as
``-M_p l_p cos(a) b_u U_m / den`` with ``b_u = eta_g K_g eta_m K_t / (R_m r_mp)``;
the back-EMF term enters with the sign of a damping force.  Linearised
about rest this gives eq. (3) (checked in ``tests/models/test_gantry.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

STATES = ("x_c", "alpha", "x_c_dot", "alpha_dot")
OUTPUTS = ("x_c", "alpha")

# Eq. (3)-(4) of 002 as printed, for checks.
A_PAPER = np.array(
    [
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
        [0.0, 1.5216, -11.6513, 0.0049],
        [0.0, -26.1093, 26.8458, -0.0841],
    ]
)
B_PAPER = np.array([[0.0], [0.0], [1.5304], [-3.5261]])


@dataclass(frozen=True)
class GantryParams:
    """Table I of 002 (SI units; B_eq acts on the cart velocity, as eq. (1)-(3) use it)."""

    b_eq: float = 5.4
    b_p: float = 0.0024
    eta_g: float = 1.0
    eta_m: float = 1.0
    g: float = 9.81
    i_p: float = 0.0078838
    j_m: float = 3.9001e-7  # included in M_c (Table I); not used separately
    k_g: float = 3.71
    k_m: float = 0.0076776
    k_t: float = 0.007683
    l_p: float = 0.3302
    m_c: float = 1.0731
    m_p: float = 0.23
    r_m: float = 2.6
    r_mp: float = 0.00635

    @property
    def b_u(self) -> float:
        """Cart force per volt (N/V)."""
        return self.eta_g * self.k_g * self.eta_m * self.k_t / (self.r_m * self.r_mp)

    @property
    def b_emf(self) -> float:
        """Back-EMF damping seen at the cart (N s/m)."""
        return self.eta_g * self.k_g**2 * self.eta_m * self.k_t * self.k_m / (self.r_m * self.r_mp**2)


class Gantry:
    """Nonlinear gantry dynamics, its linearisation about rest, and a sampled simulator."""

    def __init__(self, params: GantryParams | None = None):
        self.p = params or GantryParams()

    def deriv(self, x: np.ndarray, u: float) -> np.ndarray:
        """Time derivative of ``[x_c, alpha, x_c_dot, alpha_dot]`` under motor voltage ``u`` (V)."""
        p = self.p
        _, a, xd, ad = x
        s, c = math.sin(a), math.cos(a)
        ml = p.m_p * p.l_p
        jp = p.i_p + p.m_p * p.l_p**2
        mt = p.m_c + p.m_p
        f = p.b_u * u - (p.b_eq + p.b_emf) * xd + ml * s * ad * ad  # cart equation right side
        q = -p.b_p * ad - ml * p.g * s  # pendulum equation right side
        den = mt * jp - (ml * c) ** 2
        xdd = (jp * f - ml * c * q) / den
        add = (mt * q - ml * c * f) / den
        return np.array([xd, ad, xdd, add])

    def linearize(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """A, B, C, D of eq. (3)-(4) about rest (analytic), states :data:`STATES`."""
        p = self.p
        ml = p.m_p * p.l_p
        jp = p.i_p + p.m_p * p.l_p**2
        mt = p.m_c + p.m_p
        den = mt * jp - ml**2
        bx = p.b_eq + p.b_emf
        a = np.zeros((4, 4))
        a[0, 2] = a[1, 3] = 1.0
        a[2, 1] = ml * ml * p.g / den
        a[2, 2] = -jp * bx / den
        a[2, 3] = ml * p.b_p / den
        a[3, 1] = -mt * ml * p.g / den
        a[3, 2] = ml * bx / den
        a[3, 3] = -mt * p.b_p / den
        b = np.array([[0.0], [0.0], [jp * p.b_u / den], [-ml * p.b_u / den]])
        c = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
        d = np.zeros((2, 1))
        return a, b, c, d

    def simulate(self, u, Ts: float = 0.06, x0=None, substeps: int = 12) -> np.ndarray:
        """States at ``k Ts`` for ``k = 0..len(u)``, each ``u[k]`` held over ``[k Ts, (k+1) Ts)``.

        Classical RK4 with ``substeps`` steps per sample (5 ms at Ts = 0.06 s,
        well inside the fastest time constant, about 1/11.7 s).
        """
        u = np.asarray(u, dtype=float).ravel()
        x = np.zeros(4) if x0 is None else np.asarray(x0, dtype=float).copy()
        h = Ts / substeps
        out = np.empty((len(u) + 1, 4))
        out[0] = x
        f = self.deriv
        for k, uk in enumerate(u):
            for _ in range(substeps):
                k1 = f(x, uk)
                k2 = f(x + 0.5 * h * k1, uk)
                k3 = f(x + 0.5 * h * k2, uk)
                k4 = f(x + h * k3, uk)
                x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
            out[k + 1] = x
        return out


def linearize(params: GantryParams | None = None):
    """Module-level shortcut for :meth:`Gantry.linearize`."""
    return Gantry(params).linearize()


def simulate(u, Ts: float = 0.06, x0=None, params: GantryParams | None = None) -> np.ndarray:
    """Module-level shortcut for :meth:`Gantry.simulate`."""
    return Gantry(params).simulate(u, Ts=Ts, x0=x0)
