"""The iterated EKF's measurement update: a damped Gauss-Newton search for the posterior
mode.

With a prior N(x0, P) and a reading y = h(x) + v, v ~ N(0, R), the mode of the posterior
minimises the MAP cost

    J(x) = (x - x0)^T P^-1 (x - x0) + (y - h(x))^T R^-1 (y - h(x)).

Linearising h at a point x_i (h(x) ~ h(x_i) + H_i (x - x_i)) makes J quadratic; its
minimiser is the Gauss-Newton point

    x_gn(x_i) = x0 + K_i (y - h(x_i) - H_i (x0 - x_i)),   K_i = P H_i^T (H_i P H_i^T + R)^-1.

The EKF takes x_gn(x0) and stops. The iterated EKF (Bell and Cathey, 1993) relinearises
at the new point and repeats; with a backtracking line search on J, x_{i+1} = x_i +
alpha (x_gn(x_i) - x_i) with alpha halved until J decreases (the IEKF-L of Skoglund,
Hendeby and Axehill, 2015), J never increases from one iterate to the next, which the
plain Gauss-Newton step does not promise where h bends within the prior's spread.
:func:`posterior_mode` returns the last iterate and h, H there; the EKF then linearises
its covariance update there (``estimators.ekf``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.linalg

from ._checks import Array

#: halvings of the line search's step before an iteration gives up (alpha >= 2^-10)
MAX_HALVINGS = 10
#: the search stops when a step is shorter than this in the prior's metric
#: (sqrt((dx)^T P^-1 dx), in prior standard deviations)
STEP_TOLERANCE = 1e-6

#: measure(x) -> (h(x) (k,), H(x) (k, n)) at a point x (n,), the used rows only
Measure = Callable[[Array], tuple[Array, Array]]


def map_cost(
    x: Array, x0: Array, prior_factor: Array, y: Array, hx: Array, noise_factor: Array
) -> float:
    """J(x) (dimensionless) of the module docstring at x (n,), given h(x) ``hx`` (k,): the
    prior mean x0 (n,), the reading y (k,) and the lower Cholesky factors of P (n, n) and
    R (k, k)."""
    d = scipy.linalg.solve_triangular(prior_factor, x - x0, lower=True)
    e = scipy.linalg.solve_triangular(noise_factor, y - hx, lower=True)
    return float(d @ d + e @ e)


def gauss_newton_point(
    x0: Array, P: Array, y: Array, R: Array, xi: Array, hx: Array, H: Array
) -> Array:
    """x_gn(x_i) (n,) of the module docstring: the minimiser of J with h linearised at
    x_i (n,), where h(x_i) = ``hx`` (k,) and H(x_i) = ``H`` (k, n); x0 (n,), P (n, n) the
    prior, y (k,) the reading, R (k, k) its noise."""
    PHt = P @ H.T
    S = H @ PHt + R
    residual = y - hx - H @ (x0 - xi)
    return x0 + PHt @ scipy.linalg.cho_solve(scipy.linalg.cho_factor(S), residual)


def _trial(measure: Measure, x: Array) -> tuple[Array, Array] | None:
    """measure(x) at a line-search trial x, or None where h or H is not finite there (or
    the measurement refuses x with a ValueError): such a trial only shortens the step."""
    try:
        with np.errstate(over="ignore", invalid="ignore"):  # an overflow only rejects x
            hx, H = measure(x)
    except ValueError:
        return None
    if not (np.isfinite(hx).all() and np.isfinite(H).all()):
        return None
    return hx, H


def posterior_mode(
    x0: Array, P: Array, y: Array, R: Array, measure: Measure, steps: int
) -> tuple[Array, Array, Array, list[float]]:
    """(x (n,), h(x) (k,), H(x) (k, n), costs): at most ``steps`` damped Gauss-Newton
    steps on J from the prior mean x0 (n,) (module docstring), P (n, n) and R (k, k)
    positive definite, y (k,) the reading, ``measure(x) -> (h(x), H(x))``; ``costs`` the
    J of every iterate, x0's first (so len(costs) - 1 steps were taken; strictly
    decreasing).

    Each step is halved up to :data:`MAX_HALVINGS` times until J decreases (a trial
    where h or H is not finite, or which ``measure`` refuses with a ValueError, counts as
    no decrease); the search ends after ``steps`` steps, where the Gauss-Newton step (or
    the step taken) is shorter than :data:`STEP_TOLERANCE` prior standard deviations, or
    where no halving decreases J (a minimum along that line). ``measure`` at x0 is not
    guarded: its errors are the caller's. A P or R whose Cholesky factor does not exist
    raises ``numpy.linalg.LinAlgError``."""
    prior_factor = np.linalg.cholesky(P)
    noise_factor = np.linalg.cholesky(R)
    xi = x0
    hx, H = measure(xi)
    costs = [map_cost(xi, x0, prior_factor, y, hx, noise_factor)]
    for _ in range(steps):
        direction = gauss_newton_point(x0, P, y, R, xi, hx, H) - xi
        length = float(
            np.linalg.norm(scipy.linalg.solve_triangular(prior_factor, direction, lower=True))
        )
        if not np.isfinite(length) or length < STEP_TOLERANCE:
            break  # at the mode (to the tolerance): no step to take
        alpha = 1.0
        for _ in range(MAX_HALVINGS + 1):
            trial = xi + alpha * direction
            measured = _trial(measure, trial)
            if measured is not None:
                with np.errstate(over="ignore", invalid="ignore"):  # inf: no decrease
                    trial_cost = map_cost(trial, x0, prior_factor, y, measured[0], noise_factor)
                if trial_cost < costs[-1]:
                    break
            alpha *= 0.5
        else:
            break  # J does not decrease along the step: xi is a minimum on that line
        xi, (hx, H) = trial, measured
        costs.append(trial_cost)
        if alpha * length < STEP_TOLERANCE:
            break
    return xi, hx, H, costs
