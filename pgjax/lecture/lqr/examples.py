"""Documented LQR test systems (numpy float64; convert inside ``with jax.enable_x64(True):``)."""
from __future__ import annotations

from typing import NamedTuple

import numpy as np


class ExampleSystem(NamedTuple):
    """A small LQR system with x0 ~ (0, sigma0) and a stabilising start gain K0 (u = K x)."""
    name: str
    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    sigma0: np.ndarray
    K0: np.ndarray


def double_integrator() -> ExampleSystem:
    """Unit-step double integrator: position/velocity x, force u.

    A = [[1, 1], [0, 1]], B = [[½], [1]], Q = I₂, R = 1, Σ0 = I₂ (open loop unstable, double
    eigenvalue 1). Start gain K0 = [[−0.5, −1]] (u = K x), for which A + BK0 has |λ| = ½.
    """
    return ExampleSystem("double_integrator", np.array([[1.0, 1.0], [0.0, 1.0]]),
                         np.array([[0.5], [1.0]]), np.eye(2), np.eye(1), np.eye(2),
                         np.array([[-0.5, -1.0]]))


def random_stable_system(seed: int = 0, n: int = 3, m: int = 2,
                         radius: float = 0.9) -> ExampleSystem:
    """A random 3×2 system with stable A: K0 = 0 is stabilising.

    ``numpy.random.default_rng(seed)``: A has i.i.d. N(0, 1) entries rescaled to spectral radius
    ``radius``; B has N(0, 1) entries; Q = I, R = I, Σ0 = I.
    """
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    A *= radius / np.max(np.abs(np.linalg.eigvals(A)))
    B = rng.normal(size=(n, m))
    return ExampleSystem(f"random_stable_{n}x{m}_seed{seed}", A, B, np.eye(n), np.eye(m),
                         np.eye(n), np.zeros((m, n)))


__all__ = ["ExampleSystem", "double_integrator", "random_stable_system"]
