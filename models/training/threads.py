"""One BLAS thread for the small, many-times-repeated products of training.

OpenBLAS threads a 560x70 ``J^T J`` over both cores; when the other core is
busy each product waits for it and LM gets 10-20x slower.  Training runs
inside :func:`single_blas_thread` (threadpoolctl; a no-op without it).
"""

from __future__ import annotations

import contextlib

try:
    from threadpoolctl import threadpool_limits
except ImportError:  # pragma: no cover
    threadpool_limits = None


def single_blas_thread():
    if threadpool_limits is None:  # pragma: no cover
        return contextlib.nullcontext()
    return threadpool_limits(1, user_api="blas")
