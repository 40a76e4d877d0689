"""Static equilibria: where the member forces balance with no external load.

Prestressed library structures are in equilibrium in their reference geometry. The
paper's X is not (its springs all have rest length 1 m), so environments regulate
around the stable equilibrium nearest to the given geometry, found by minimising the
elastic energy from there (scipy BFGS with the analytic gradient, -D^T f).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

from .coordinates import pseudo_inverse
from .model import TensegrityModel


def force_residual(model: TensegrityModel, r: np.ndarray) -> float:
    """Largest net node force (N) at rest in configuration r (n, dim)."""
    return float(np.abs(model.accelerations(r) * model.masses[:, None]).max())


def find_equilibrium(model: TensegrityModel, r0: np.ndarray | None = None, tol: float = 1e-10):
    """Node positions (n, dim) of a stable equilibrium near r0 (default the reference).

    Returns r0 itself when it already is one (residual <= tol N). Raises RuntimeError
    when the minimiser does not reach a residual below 1e-8 N. The centre of mass and
    the orientation are those of the energy descent from r0.
    """
    r0 = np.array(model.structure.nodes if r0 is None else r0, dtype=float)
    if force_residual(model, r0) <= tol and _is_stable(model, r0):
        return r0
    shape = r0.shape
    # the energy is scaled by its start value; an unstressed start (0 J, e.g. cables at
    # their rest length) is scaled by 1 J instead of dividing by zero
    energy0 = model.energy(r0, np.zeros(shape)) or 1.0

    def energy(flat: np.ndarray) -> tuple[float, np.ndarray]:
        r = flat.reshape(shape)
        value = model.energy(r, np.zeros(shape)) / energy0
        grad = -(model.accelerations(r) * model.masses[:, None]).ravel() / energy0
        return value, grad

    result = minimize(energy, r0.ravel(), jac=True, method="BFGS", options={"gtol": 1e-14})
    r = result.x.reshape(shape)
    # polish with Newton steps on the minimal coordinates for a clean residual; the shape
    # stiffness is singular along the dim (dim - 1) / 2 rigid rotations, so its
    # pseudo-inverse takes that known rank (not a round-off cutoff)
    rotations = model.dim * (model.dim - 1) // 2
    for _ in range(20):
        if force_residual(model, r) <= tol:
            break
        lin = model.linearize(r)
        n_z = model.n_z
        stiffness = lin.A[n_z:, :n_z]
        step = pseudo_inverse(stiffness, n_z - rotations) @ (
            -lin.c[n_z:] - stiffness @ lin.x0[:n_z]
        )
        r = model.node_positions(lin.x0[:n_z] + step, model.com(r))
    if force_residual(model, r) > 1e-8:
        raise RuntimeError(f"no equilibrium found: residual {force_residual(model, r):.3e} N")
    return r


def _is_stable(model: TensegrityModel, r: np.ndarray) -> bool:
    lin = model.linearize(r)
    # rigid rotations give a zero eigenvalue pair that round-off splits by ~1e-6
    return bool(np.linalg.eigvals(lin.A).real.max() <= 1e-5)
