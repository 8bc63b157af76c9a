"""A damped Gauss-Newton (Levenberg-Marquardt) solver for sparse robust least squares.

Minimises ``sum_i rho_i(r_i(x)^2) / 2`` by iteratively reweighted least squares: each
step solves the sparse normal equations ``(J^T W J + lambda D) dx = -J^T W r`` with
``W = rho'(r^2)`` (the robust loss's weights) and ``D`` the diagonal of ``J^T W J``,
and is kept only if it lowers the cost. The problems of the sequence refinement have
banded normal matrices (parameters frame-major: the smoothness term couples a frame
with the two either side of it), so each step is one banded Cholesky factorisation,
O(n b^2) (:mod:`inference.geometry.banded_cholesky`), and a direct solve converges in a handful of iterations where an iterative
trust-region solver needs dozens.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import sparse

from inference.geometry.banded_cholesky import solve_banded_spd

logger = logging.getLogger(__name__)

_INITIAL_DAMPING = 1e-4
_DAMPING_DOWN = 0.3
_DAMPING_UP = 10.0
_MAX_DAMPING = 1e8
# Floor on the normal matrix's diagonal, so a parameter no residual touches stays fixed.
_DIAGONAL_FLOOR = 1e-12


def _upper_bands(matrix: sparse.spmatrix) -> np.ndarray:
    """The upper triangle of a symmetric sparse (n, n) matrix in LAPACK banded storage
    (u + 1, n): ``out[u + i - j, j] = a[i, j]`` for i <= j."""
    coo = matrix.tocoo()
    upper = coo.row <= coo.col
    row, col, data = coo.row[upper], coo.col[upper], coo.data[upper]
    bandwidth = int(np.max(col - row)) if col.size else 0
    out = np.zeros((bandwidth + 1, matrix.shape[0]))
    np.add.at(out, (bandwidth + row - col, col), data)
    return out


@dataclass(frozen=True)
class SolveReport:
    x: np.ndarray
    cost: float
    initial_cost: float
    iterations: int
    converged: bool


def solve_robust_least_squares(
    residuals: Callable[[np.ndarray], np.ndarray],
    jacobian: Callable[[np.ndarray], sparse.csr_matrix],
    loss: Callable[[np.ndarray], np.ndarray],
    x0: np.ndarray,
    *,
    max_iterations: int,
    step_tolerance: float = 1e-6,
    cost_tolerance: float = 1e-6,
) -> SolveReport:
    """Minimise the robust cost from ``x0``.

    ``loss(z)`` takes squared residuals and returns (3, m) rho, rho', rho'' (scipy's
    convention; rho'' is unused). Stops when a step moves no parameter by more than
    ``step_tolerance`` or lowers the cost by less than ``cost_tolerance`` relative.
    """
    x = np.array(x0, dtype=np.float64)
    r = residuals(x)
    cost = 0.5 * float(np.sum(loss(r * r)[0]))
    initial_cost = cost
    damping = _INITIAL_DAMPING
    converged = False
    iteration = 0
    for iteration in range(1, max_iterations + 1):  # noqa: B007 - reported below
        row_weight = loss(r * r)[1]
        jac = jacobian(x)
        weighted = sparse.diags(row_weight) @ jac
        bands = _upper_bands(jac.T @ weighted)
        gradient = weighted.T @ r
        diagonal = np.maximum(bands[-1], _DIAGONAL_FLOOR)
        accepted = False
        while damping <= _MAX_DAMPING:
            damped = bands.copy()
            damped[-1] = diagonal * (1.0 + damping)
            solution = solve_banded_spd(damped, gradient)
            if solution is None:
                damping *= _DAMPING_UP  # not positive definite at this damping
                continue
            step = -solution
            x_trial = x + step
            r_trial = residuals(x_trial)
            cost_trial = 0.5 * float(np.sum(loss(r_trial * r_trial)[0]))
            if np.isfinite(cost_trial) and cost_trial <= cost:
                accepted = True
                break
            damping *= _DAMPING_UP
        if not accepted:
            converged = True  # no descent direction left at any damping: a minimum
            break
        decrease = cost - cost_trial
        x, r, cost = x_trial, r_trial, cost_trial
        damping = max(damping * _DAMPING_DOWN, 1e-12)
        if np.max(np.abs(step)) < step_tolerance or decrease <= cost_tolerance * max(cost, 1e-300):
            converged = True
            break
    logger.debug(
        "robust least squares: cost %.6g -> %.6g in %d iterations (converged: %s)",
        initial_cost, cost, iteration, converged,
    )
    return SolveReport(x, cost, initial_cost, iteration, converged)
