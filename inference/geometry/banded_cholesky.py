"""Solve a symmetric positive definite banded system, without BLAS threads.

The refinement's normal matrices are small and banded (a window of 15 frames of 13
landmarks: n = 585, bandwidth ~80). LAPACK's banded Cholesky is fast on one thread, but
OpenBLAS starts its thread pool for it, and on a loaded host that costs ~10x. A compiled
loop (numba, a dependency of the triangulation kernel too) does the same factorisation
single-threaded in ~1.5 ms; without numba we fall back to LAPACK.
"""

from __future__ import annotations

import numpy as np
from scipy import linalg

try:
    import numba as nb

    from inference.geometry.numba_cache import CACHE
except ImportError:  # the LAPACK path below serves instead
    nb = None
    CACHE = False


def _cholesky_solve(upper: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, bool]:
    """LAPACK upper banded storage (u + 1, n), ``upper[u + i - j, j] = A[i, j]`` for
    i <= j, and b (n,) -> (x, True), or (NaN, False) if A is not positive definite."""
    u = upper.shape[0] - 1
    n = upper.shape[1]
    # Row i of the factor holds L[i, k] for k in [i - u, i] at column u + k - i.
    factor = np.zeros((n, u + 1))
    for j in range(n):
        s = upper[u, j]
        for k in range(max(0, j - u), j):
            s -= factor[j, u + k - j] * factor[j, u + k - j]
        if not s > 0.0:
            return np.full(n, np.nan), False
        d = np.sqrt(s)
        factor[j, u] = d
        for i in range(j + 1, min(n, j + u + 1)):
            t = upper[u + j - i, i]
            for k in range(max(0, i - u), j):
                t -= factor[i, u + k - i] * factor[j, u + k - j]
            factor[i, u + j - i] = t / d
    y = b.copy()
    for i in range(n):  # L y = b
        s = y[i]
        for k in range(max(0, i - u), i):
            s -= factor[i, u + k - i] * y[k]
        y[i] = s / factor[i, u]
    for i in range(n - 1, -1, -1):  # L^T x = y
        s = y[i]
        for k in range(i + 1, min(n, i + u + 1)):
            s -= factor[k, u + i - k] * y[k]
        y[i] = s / factor[i, u]
    return y, True


_compiled = (
    None
    if nb is None
    else nb.njit(cache=CACHE, fastmath={"reassoc", "contract"}, error_model="numpy")(_cholesky_solve)
)


def solve_banded_spd(upper: np.ndarray, b: np.ndarray, *, compiled: bool = True) -> np.ndarray | None:
    """x with A x = b for A in LAPACK upper banded storage (u + 1, n); None when A is
    not positive definite. ``compiled=False`` forces the LAPACK path."""
    upper = np.ascontiguousarray(upper, dtype=np.float64)
    b = np.ascontiguousarray(b, dtype=np.float64)
    if compiled and _compiled is not None:
        x, ok = _compiled(upper, b)
        return x if ok else None
    try:
        return linalg.solveh_banded(upper, b, check_finite=False)
    except linalg.LinAlgError:
        return None
