"""One-hidden-layer perceptron with a single linear output.

    h = tanh(W1 x + b1)          (H,)    hidden layer, tansig
    y = W2 h + b2                scalar  output layer, purelin

``b1``/``b2`` are optional (001's identifier has none).  All arithmetic is in
the network's scaled units; scaling lives in the model file (see
:mod:`annfw.models.training.model_io`).  The parameter vector is
``[W1.ravel() (row-major), b1, W2, b2]`` with the absent biases left out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Mlp:
    """Weights of an I-H-1 network; ``w1`` is (H, I), ``w2`` is (H,)."""

    w1: np.ndarray
    w2: np.ndarray
    b1: np.ndarray | None = None
    b2: float | None = None

    @property
    def n_inputs(self) -> int:
        return int(self.w1.shape[1])

    @property
    def n_hidden(self) -> int:
        return int(self.w1.shape[0])

    @property
    def n_params(self) -> int:
        h, i = self.w1.shape
        return h * i + h + (h if self.b1 is not None else 0) + (1 if self.b2 is not None else 0)

    # -- parameter vector -------------------------------------------------
    def params(self) -> np.ndarray:
        parts = [self.w1.ravel()]
        if self.b1 is not None:
            parts.append(self.b1)
        parts.append(self.w2)
        if self.b2 is not None:
            parts.append(np.array([self.b2]))
        return np.concatenate(parts).astype(float)

    def with_params(self, p: np.ndarray) -> "Mlp":
        h, i = self.w1.shape
        p = np.asarray(p, dtype=float)
        if p.size != self.n_params:
            raise ValueError(f"expected {self.n_params} parameters, got {p.size}")
        k = h * i
        w1 = p[:k].reshape(h, i).copy()
        b1 = None
        if self.b1 is not None:
            b1 = p[k:k + h].copy()
            k += h
        w2 = p[k:k + h].copy()
        k += h
        b2 = float(p[k]) if self.b2 is not None else None
        return Mlp(w1, w2, b1, b2)

    # -- evaluation ---------------------------------------------------------
    def hidden(self, x: np.ndarray) -> np.ndarray:
        a = np.asarray(x, dtype=float) @ self.w1.T
        if self.b1 is not None:
            a = a + self.b1
        return np.tanh(a)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Outputs for the rows of ``x`` (N, I) -> (N,)."""
        y = self.hidden(x) @ self.w2
        return y + self.b2 if self.b2 is not None else y

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """d y / d params for each row of ``x``: (N, n_params), analytic."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        h = self.hidden(x)                                  # (N, H)
        d = (1.0 - h * h) * self.w2                         # (N, H): dy/da
        d[np.abs(d) < 1e-100] = 0.0                         # no denormals: they stall BLAS
        n = x.shape[0]
        parts = [(d[:, :, None] * x[:, None, :]).reshape(n, -1)]
        if self.b1 is not None:
            parts.append(d)
        parts.append(h)
        if self.b2 is not None:
            parts.append(np.ones((n, 1)))
        return np.concatenate(parts, axis=1)

    def input_gradient(self, x: np.ndarray) -> np.ndarray:
        """d y / d x for each row of ``x``: (N, I)."""
        h = self.hidden(x)
        return ((1.0 - h * h) * self.w2) @ self.w1


def init_mlp(n_inputs: int, n_hidden: int, *, bias: bool, rng: np.random.Generator,
             scale: float = 0.5) -> Mlp:
    """Uniform(-scale, scale) weights, zero biases (seeded by ``rng``)."""
    w1 = rng.uniform(-scale, scale, (n_hidden, n_inputs))
    w2 = rng.uniform(-scale, scale, n_hidden)
    if bias:
        return Mlp(w1, w2, np.zeros(n_hidden), 0.0)
    return Mlp(w1, w2)


def init_nguyen_widrow(n_inputs: int, n_hidden: int, *, bias: bool,
                       rng: np.random.Generator) -> Mlp:
    """Nguyen-Widrow initialisation (MATLAB ``initnw``) for inputs in [-1, 1].

    Without biases only the magnitudes of the rows are set.
    """
    beta = 0.7 * n_hidden ** (1.0 / n_inputs)
    w1 = rng.uniform(-1.0, 1.0, (n_hidden, n_inputs))
    w1 *= beta / np.linalg.norm(w1, axis=1, keepdims=True)
    w2 = rng.uniform(-1.0, 1.0, n_hidden)
    if not bias:
        return Mlp(w1, w2)
    b1 = beta * np.linspace(-1.0, 1.0, n_hidden) * np.sign(rng.uniform(-1, 1, n_hidden))
    return Mlp(w1, w2, b1, 0.0)
