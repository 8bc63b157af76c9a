"""The refinement's solver: Gauss-Newton steps and their banded SPD solve (compiled and LAPACK)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import sparse

from inference.geometry.banded_cholesky import solve_banded_spd
from inference.geometry.gauss_newton import solve_robust_least_squares


def random_banded_spd(
    rng: np.random.Generator, n: int, bandwidth: int
) -> tuple[np.ndarray, np.ndarray]:
    """(dense (n, n), upper banded storage (bandwidth + 1, n)) of an SPD band matrix."""
    a = rng.normal(size=(n, n))
    a = np.triu(np.tril(a, bandwidth), -bandwidth)
    dense = a @ a.T + n * np.eye(n)  # SPD, bandwidth 2 * bandwidth
    dense = np.triu(np.tril(dense, bandwidth), -bandwidth) + n * np.eye(n)  # trim back, still SPD
    u = bandwidth
    upper = np.zeros((u + 1, n))
    for offset in range(u + 1):
        upper[u - offset, offset:] = np.diagonal(dense, offset)
    return dense, upper


@pytest.mark.parametrize("compiled", [True, False])
def test_banded_solve_matches_a_dense_solve(compiled: bool) -> None:
    rng = np.random.default_rng(3)
    dense, upper = random_banded_spd(rng, 60, 7)
    b = rng.normal(size=60)
    x = solve_banded_spd(upper, b, compiled=compiled)
    np.testing.assert_allclose(x, np.linalg.solve(dense, b), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("compiled", [True, False])
def test_an_indefinite_matrix_gives_none(compiled: bool) -> None:
    upper = np.array([[0.0, 2.0, 2.0], [1.0, 1.0, 1.0]])  # [[1, 2, 0], [2, 1, 2], [0, 2, 1]]
    assert solve_banded_spd(upper, np.ones(3), compiled=compiled) is None


def test_solver_matches_linear_least_squares() -> None:
    rng = np.random.default_rng(3)
    a = sparse.random(60, 8, density=0.4, random_state=3, format="csr") + sparse.eye(
        60, 8, format="csr"
    )
    b = rng.normal(size=60)

    def squares(z: np.ndarray) -> np.ndarray:
        return np.stack([z, np.ones_like(z), np.zeros_like(z)])

    report = solve_robust_least_squares(
        lambda x: a @ x - b, lambda x: a, squares, np.zeros(8), max_iterations=10
    )
    expected, *_ = np.linalg.lstsq(a.toarray(), b, rcond=None)
    np.testing.assert_allclose(report.x, expected, atol=1e-6)
    assert report.cost <= report.initial_cost
