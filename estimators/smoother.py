"""Fixed-interval Rauch-Tung-Striebel smoother, for the EKF and the UKF.

Given a filter's stored moments over steps k = 0..T-1 -- the posteriors x[k|k], P[k|k],
the priors x[k+1|k], P[k+1|k] of each predict and its cross-covariance
C[k] = Cov(x[k], x[k+1] | y[0..k]) (``predict_cross`` of :class:`~estimators.EKF`:
P[k|k] F_k^T; of :class:`~estimators.UKF`: from the sigma points) -- the smoothed
moments run backwards from x[T-1|T-1]:

    G_k = C[k] P[k+1|k]^-1
    x[k|T-1] = x[k|k] + G_k (x[k+1|T-1] - x[k+1|k])
    P[k|T-1] = P[k|k] + G_k (P[k+1|T-1] - P[k+1|k]) G_k^T

(Rauch, Tung & Striebel 1965; Saerkkae, "Bayesian Filtering and Smoothing", 2013, for
the unscented form). For a linear system with C[k] = P[k|k] A^T this is the textbook
RTS smoother exactly. :class:`SmootherLog` records the moments while a filter runs.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike

from ._checks import Array
from ._linalg import symmetrize
from .base import Estimator

__all__ = ["SmootherLog", "smooth"]


def smooth(
    x_filtered: ArrayLike,
    P_filtered: ArrayLike,
    x_predicted: ArrayLike,
    P_predicted: ArrayLike,
    cross: ArrayLike,
) -> tuple[Array, Array]:
    """Smoothed means (T, n) and covariances (T, n, n) (module docstring).

    ``x_filtered`` (T, n), ``P_filtered`` (T, n, n): x[k|k], P[k|k] for k = 0..T-1;
    ``x_predicted`` (T-1, n), ``P_predicted`` (T-1, n, n): x[k+1|k], P[k+1|k];
    ``cross`` (T-1, n, n): Cov(x[k], x[k+1] | y[0..k]). Raises ValueError for shapes that
    do not fit, non-finite input or a predicted covariance that is not positive definite.
    """
    xf = np.asarray(x_filtered, dtype=float)
    Pf = np.asarray(P_filtered, dtype=float)
    xp = np.asarray(x_predicted, dtype=float)
    Pp = np.asarray(P_predicted, dtype=float)
    C = np.asarray(cross, dtype=float)
    if xf.ndim != 2 or xf.shape[0] == 0:
        raise ValueError(f"x_filtered must be (T, n) with T >= 1, got {xf.shape}")
    T, n = xf.shape
    expected = {
        "P_filtered": (Pf, (T, n, n)),
        "x_predicted": (xp, (T - 1, n)),
        "P_predicted": (Pp, (T - 1, n, n)),
        "cross": (C, (T - 1, n, n)),
    }
    for name, (array, shape) in expected.items():
        if array.shape != shape:
            raise ValueError(f"{name} must have shape {shape}, got {array.shape}")
    for name, array in (("x_filtered", xf), *((k, a) for k, (a, _) in expected.items())):
        if not np.isfinite(array).all():
            raise ValueError(f"{name} contains NaN or inf")
    xs = xf.copy()
    Ps = Pf.copy()
    for k in range(T - 2, -1, -1):
        try:
            factor = scipy.linalg.cho_factor(symmetrize(Pp[k]))
        except np.linalg.LinAlgError:
            raise ValueError(f"P_predicted[{k}] is not positive definite") from None
        gain = scipy.linalg.cho_solve(factor, C[k].T).T  # C P^-1 (P symmetric)
        xs[k] = xf[k] + gain @ (xs[k + 1] - xp[k])
        Ps[k] = symmetrize(Pf[k] + gain @ (Ps[k + 1] - Pp[k]) @ gain.T)
    return xs, Ps


@dataclass
class SmootherLog:
    """The moments :func:`smooth` needs, recorded while a filter runs.

    Call :meth:`after_update` after each ``update`` and :meth:`after_predict` after each
    ``predict`` (the filter must offer ``predict_cross``, as the EKF and UKF do); then
    :meth:`smooth` returns the smoothed means (T, n) and covariances (T, n, n) of the T
    updates recorded. A predict with no update after it (the last step) is dropped.
    """

    x_filtered: list[Array] = field(default_factory=list)
    P_filtered: list[Array] = field(default_factory=list)
    x_predicted: list[Array] = field(default_factory=list)
    P_predicted: list[Array] = field(default_factory=list)
    cross: list[Array] = field(default_factory=list)

    def after_update(self, est: Estimator) -> None:
        if est.P_post is None:
            raise ValueError(f"{est.name} has no covariance: nothing to smooth")
        if len(self.x_filtered) != len(self.x_predicted):
            raise ValueError("after_update: each update after the first must follow a predict")
        self.x_filtered.append(np.array(est.x_post, dtype=float))
        self.P_filtered.append(np.array(est.P_post, dtype=float))

    def after_predict(self, est: Estimator) -> None:
        cross = getattr(est, "predict_cross", None)
        if cross is None:
            raise ValueError(f"{est.name} offers no predict_cross: the smoother needs it")
        if len(self.x_predicted) != len(self.x_filtered) - 1:
            raise ValueError("after_predict: each predict must follow an update")
        self.x_predicted.append(np.array(est.x, dtype=float))
        self.P_predicted.append(np.array(est.P, dtype=float))
        self.cross.append(np.array(cross, dtype=float))

    def smooth(self) -> tuple[Array, Array]:
        T = len(self.x_filtered)
        if T == 0:
            raise ValueError("nothing recorded")
        n = self.x_filtered[0].size
        return smooth(
            np.array(self.x_filtered),
            np.array(self.P_filtered),
            np.array(self.x_predicted[: T - 1]).reshape(T - 1, n),
            np.array(self.P_predicted[: T - 1]).reshape(T - 1, n, n),
            np.array(self.cross[: T - 1]).reshape(T - 1, n, n),
        )
