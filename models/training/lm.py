"""Levenberg-Marquardt with adaptive damping, hand-written in numpy.

The step is eq. (18) of 000 (and eq. (3)): ``dp = -(J^T J + lam I)^-1 J^T r``,
with ``r`` the residual vector and ``J = dr/dp``.  The damping follows MATLAB
``trainlm``: start at ``lam0`` (1e-3), divide by 10 after a successful step,
multiply by 10 and retry after a failed one, give up above ``lam_max``.
Optional early stopping on a validation cost (``max_fail`` rises in a row),
returning the parameters with the best validation cost, as ``trainlm`` does.

Optional regularisation (weight decay, as in 002's modified LM) adds
``sqrt(alpha) * p`` to the residuals, i.e. minimises ``|r|^2 + alpha |p|^2``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.linalg import cho_factor, cho_solve, LinAlgError

from .mlp import Mlp
from .threads import single_blas_thread

ResidualJac = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
Residual = Callable[[np.ndarray], np.ndarray]


@dataclass
class LmResult:
    params: np.ndarray
    cost: float                     # 0.5 |r|^2 (+ regularisation) at params
    iterations: int
    n_fev: int
    lam: float
    stop: str
    history: list[float] = field(default_factory=list)
    val_history: list[float] = field(default_factory=list)


def levenberg_marquardt(resjac: ResidualJac, p0: np.ndarray, **kw) -> LmResult:
    """Minimise ``0.5 |r(p)|^2 + 0.5 alpha |p|^2`` (see :func:`_lm`), with one BLAS thread."""
    with single_blas_thread():
        return _lm(resjac, p0, **kw)


def _lm(resjac: ResidualJac, p0: np.ndarray, *, residual: Residual | None = None,
                        max_iter: int = 200, lam0: float = 1e-3, lam_up: float = 10.0,
                        lam_down: float = 0.1, lam_max: float = 1e10, alpha: float = 0.0,
                        tol_grad: float = 1e-10, tol_cost: float = 0.0,
                        val_cost: Callable[[np.ndarray], float] | None = None,
                        max_fail: int = 6) -> LmResult:
    """Minimise ``0.5 |r(p)|^2 + 0.5 alpha |p|^2``.

    ``resjac(p)`` returns ``(r, J)``; ``residual(p)`` (defaults to the first
    half of ``resjac``) is used for trial points so J is not computed twice.
    """
    if residual is None:
        residual = lambda q: resjac(q)[0]  # noqa: E731
    p = np.asarray(p0, dtype=float).copy()
    n = p.size
    eye = np.eye(n)

    def total(r: np.ndarray, q: np.ndarray) -> float:
        return 0.5 * float(r @ r) + 0.5 * alpha * float(q @ q)

    r, jac = resjac(p)
    cost = total(r, p)
    nfev = 1
    lam = lam0
    hist = [cost]
    vals: list[float] = []
    best_val, best_p, fails = np.inf, p.copy(), 0
    if val_cost is not None:
        best_val = val_cost(p)
        vals.append(best_val)
    stop = "max_iter"
    it = 0
    for it in range(1, max_iter + 1):
        a = jac.T @ jac
        g = jac.T @ r + alpha * p
        if float(np.max(np.abs(g))) < tol_grad:
            stop = "gradient"
            break
        a_reg = a + alpha * eye
        accepted = False
        while lam <= lam_max:
            try:
                step = -cho_solve(cho_factor(a_reg + lam * eye, check_finite=False), g,
                                  check_finite=False)
            except (LinAlgError, ValueError):
                lam *= lam_up
                continue
            q = p + step
            rq = residual(q)
            nfev += 1
            cq = total(rq, q) if np.all(np.isfinite(rq)) else np.inf
            if cq < cost:
                accepted = True
                lam = max(lam * lam_down, 1e-20)
                break
            lam *= lam_up
        if not accepted:
            stop = "lam_max"
            break
        improvement = cost - cq
        p = q
        r, jac = resjac(p)
        nfev += 1
        cost = total(r, p)
        hist.append(cost)
        if val_cost is not None:
            v = val_cost(p)
            vals.append(v)
            if v < best_val:
                best_val, best_p, fails = v, p.copy(), 0
            else:
                fails += 1
                if fails >= max_fail:
                    stop = "validation"
                    break
        if improvement <= tol_cost * max(cost, 1e-300):
            stop = "cost"
            break
    if val_cost is not None:
        p = best_p
        cost = total(residual(p), p)
    return LmResult(p, cost, it, nfev, lam, stop, hist, vals)


def train_mlp_lm(net: Mlp, x: np.ndarray, y: np.ndarray, *, x_val: np.ndarray | None = None,
                 y_val: np.ndarray | None = None, **kw) -> tuple[Mlp, LmResult]:
    """Fit ``net(x) ~ y`` (one-step / series-parallel) by LM; returns the trained copy."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float).ravel()

    def resjac(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m = net.with_params(p)
        return m(x) - y, m.jacobian(x)

    def res(p: np.ndarray) -> np.ndarray:
        return net.with_params(p)(x) - y

    val = None
    if x_val is not None and y_val is not None:
        yv = np.asarray(y_val, dtype=float).ravel()
        val = lambda p: float(np.mean((net.with_params(p)(x_val) - yv) ** 2))  # noqa: E731
    out = levenberg_marquardt(resjac, net.params(), residual=res, val_cost=val, **kw)
    return net.with_params(out.params), out
