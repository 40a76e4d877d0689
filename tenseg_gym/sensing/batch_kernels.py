"""Compiled batch drivers of the sampled system's fused calls: the step + Jacobian and
the cable-length readings + Jacobian of B estimates in one parallel call each.

Each copy runs exactly the arithmetic of the single calls, so row b equals
``TensegritySystem.f_and_F(X[b], U[b])`` (``h_and_H``) bit for bit, whatever B and the
thread count: ``kernel.sampled_step_jacobian`` is ``kernel.sampled_steps_jacobians_lanes``
with one lane, and the estimates here run in lane groups of the same function;
``kernel.lengths_and_jacobian`` runs per copy.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from estimators._numba_cache import declare_source_dependencies

from ..physics import kernel
from ..physics.kernel import LANES, lengths_and_jacobian, sampled_steps_jacobians_lanes

# these drivers compile in the kernel's functions: their cache entries depend on it
declare_source_dependencies(__file__, kernel.__file__)

#: numbers in one lane group's tangents (n*dim x d per lane) the batched EKF step allows:
#: groups wide enough for the lane loops to vectorise, yet bounded in memory (4096 left
#: the 66-state icosahedron one lane a group, where the lane loops do not vectorise: about
#: 6x slower per estimate-step than 8 estimates in one group, in an ad-hoc timing). The
#: groups are also capped so that every thread gets one.
GROUP_TANGENTS = 65536


@njit(cache=True, parallel=True)
def sampled_steps_and_jacobians(
    X, U, rv_from_x, x_from_rv, n_steps, dt, method, law, rest, inv_mass, external, gravity,
    contact, cstate, anchors_follow, actuated, n, dim, threads,
):  # fmt: skip
    """(x_next (B, d), F (B, d, d), bad (B,)) of X (B, d), U (B, k): row b as
    ``sampled_step_jacobian`` (bad[b] its return value: -1, or the first control that
    leaves a rest length <= 0). The estimates run in lane groups side by side
    (``kernel.sampled_steps_jacobians_lanes``, each lane the arithmetic of a lone one),
    the groups spread over threads. ``cstate`` (n, dim + 1), the held contact state, is
    shared and only read (each step runs on a copy). ``threads``: the thread count the
    groups are spread over (numba's; a group per thread at least, when the batch allows:
    the grouping changes no bits)."""
    batch, d = X.shape
    x_next = np.empty((batch, d))
    F = np.empty((batch, d, d))
    bad = np.empty(batch, dtype=np.int64)
    per_thread = (batch + threads - 1) // max(1, threads)
    lanes = max(1, min(LANES, GROUP_TANGENTS // max(1, n * dim * d), per_thread))
    for g in prange((batch + lanes - 1) // lanes):
        start = g * lanes
        stop = min(batch, start + lanes)
        sampled_steps_jacobians_lanes(
            X[start:stop], U[start:stop], rv_from_x, x_from_rv, n_steps, dt, method, law, rest,
            inv_mass, external, gravity, contact, cstate, anchors_follow, actuated, n, dim,
            x_next[start:stop], F[start:stop], bad[start:stop],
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
