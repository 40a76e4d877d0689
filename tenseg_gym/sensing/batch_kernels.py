"""Compiled batch drivers of the sampled system's fused calls: the step + Jacobian and
the cable-length readings + Jacobian of B estimates in one parallel call each.

Each copy runs exactly the single calls (``kernel.sampled_step_jacobian``,
``kernel.lengths_and_jacobian``), so row b equals ``TensegritySystem.f_and_F(X[b],
U[b])`` (``h_and_H``) bit for bit, whatever B and the thread count.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..physics.kernel import lengths_and_jacobian, sampled_step_jacobian


@njit(cache=True, parallel=True)
def sampled_steps_and_jacobians(
    X, U, rv_from_x, x_from_rv, n_steps, dt, method, law, rest, inv_mass, external, gravity,
    contact, cstate, anchors_follow, actuated, n, dim,
):  # fmt: skip
    """(x_next (B, d), F (B, d, d), bad (B,)) of X (B, d), U (B, k): row b as
    ``sampled_step_jacobian`` (bad[b] its return value: -1, or the first control that
    leaves a rest length <= 0). ``cstate`` (n, dim + 1), the held contact state, is
    shared and only read (each step runs on a copy)."""
    batch, d = X.shape
    x_next = np.empty((batch, d))
    F = np.empty((batch, d, d))
    bad = np.empty(batch, dtype=np.int64)
    for b in prange(batch):
        work = np.empty((8, n, dim))
        bad[b] = sampled_step_jacobian(
            X[b], U[b], rv_from_x, x_from_rv, n_steps, dt, method, law, rest, inv_mass,
            external, gravity, contact, cstate, anchors_follow, actuated, work, x_next[b], F[b],
        )  # fmt: skip
    return x_next, F, bad


@njit(cache=True, parallel=True)
def lengths_and_jacobians(X, difference_maps):
    """(y (B, p), H (B, p, d), bad (B,)) of X (B, d): row b as ``lengths_and_jacobian``."""
    batch, d = X.shape
    p = difference_maps.shape[0]
    y = np.empty((batch, p))
    H = np.empty((batch, p, d))
    bad = np.empty(batch, dtype=np.int64)
    for b in prange(batch):
        bad[b] = lengths_and_jacobian(X[b], difference_maps, y[b], H[b])
    return y, H, bad
