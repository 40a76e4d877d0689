"""B copies of one estimator advanced together: the filter math of a batch in compiled
calls, each copy getting exactly the numbers the single estimator gives it.

A :class:`BatchFilter` holds the posteriors ``x_post`` (B, dim_x) and ``P_post``
(B, dim_x, dim_x) (None for an observer) of B copies of one estimator and is driven by
index arrays: ``reset(idx)``, ``predict(idx, U)``, ``update(idx, Y)`` act on the copies
``idx`` only, with the same conventions as :class:`~estimators.base.Estimator`.

Fast and slow copies. A copy runs in the batch's compiled calls (the kernels of the
single filters, ``estimators._kalman_kernels``, called per copy inside one parallel
loop, so its numbers do not depend on the batch) as long as its readings are complete
(no NaN, none beyond ``measurement_bound``) and its updates clean (innovation covariance
positive definite, no noise lost in round-off, finite estimate, positive definite P).
The first time one is not, that copy is handed to its own single estimator (built by
the ``factory``, started at the copy's prior with ``reset(x, P)``), which then runs it
until the copy's next reset: dropouts, rejected readings, covariance repairs and errors
are the single estimator's own.

Kinds (:func:`batch_filter` picks one for an estimator):

* :class:`BatchEKF` for :class:`~estimators.ekf.EKF` on a system with the fused batch
  protocols :class:`FusedBatchDynamics` and :class:`FusedBatchMeasurement`: one call
  for the model's steps and Jacobians of all copies, one for their measurement
  functions and Jacobians, one for the covariance predictions and Joseph updates.
* :class:`BatchSteadyStateKalman`, :class:`BatchLuenberger`: constant gains; one
  compiled call per predict and per update.
* :class:`EstimatorArray`: any other estimator (the UKF), one single estimator per copy
  in a Python loop. The same numbers, no batch speed-up.

An estimator with its own fused compiled predict + update plugs in by subclassing
:class:`BatchFilter` (``_reset_fast``, ``_predict_fast``, ``_update_fast``) and
registering the pair with :func:`register_batch_filter`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Protocol, runtime_checkable

import numpy as np

from ._checks import Array
from ._kalman_kernels import (
    covariance_predict_batch,
    joseph_update_batch,
    linear_correct_batch,
    linear_predict_batch,
)
from .base import Estimator
from .ekf import EKF
from .kalman import SteadyStateKalman
from .luenberger import Luenberger

__all__ = [
    "BatchEKF",
    "BatchFilter",
    "BatchLuenberger",
    "BatchSteadyStateKalman",
    "ControlledMeasurement",
    "EstimatorArray",
    "FusedBatchDynamics",
    "FusedBatchMeasurement",
    "batch_filter",
    "register_batch_filter",
]


@runtime_checkable
class FusedBatchDynamics(Protocol):
    """``f_and_F_batch(X (b, dim_x), U (b, dim_u)) -> (f (b, dim_x), F (b, dim_x, dim_x))``:
    :class:`~estimators.systems.FusedDynamics` of every row, row b equal bit for bit to
    ``f_and_F(X[b], U[b])``; ValueError (naming the copy) where that one would raise or
    give a non-finite value."""

    def f_and_F_batch(self, X: Array, U: Array) -> tuple[Array, Array]: ...


@runtime_checkable
class FusedBatchMeasurement(Protocol):
    """``h_and_H_batch(X (b, dim_x)) -> (h (b, dim_y), H (b, dim_y, dim_x))``: the
    :class:`~estimators.systems.FusedMeasurement` of every row, bit for bit."""

    def h_and_H_batch(self, X: Array) -> tuple[Array, Array]: ...


@runtime_checkable
class ControlledMeasurement(Protocol):
    """A system whose measurement function reads the control held over the last step
    (an accelerometer's reading depends on the rest lengths): ``held_control`` (dim_u,)
    is what ``h`` reads under (its ``f`` sets it), ``measurement_uses_control`` says
    whether it matters, and ``h_and_H_batch(X, U)`` reads row b under ``U[b]``. A
    :class:`BatchFilter` then keeps each copy's last control (zeros after a reset) and
    reads each copy under its own."""

    held_control: Array
    measurement_uses_control: bool


class BatchFilter(ABC):
    """B copies of the estimator ``factory()`` builds (see the module docstring).

    Args:
        factory: builds a fresh single estimator (the template and the slow copies).
        num: B, the number of copies.
        x0: (dim_x,) the prior mean of a reset; P0: (dim_x, dim_x) its covariance (None:
            the estimator's own choice, as ``Estimator.reset``).
    """

    def __init__(
        self, factory: Callable[[], Estimator], num: int, x0: Array, P0: Array | None
    ) -> None:
        self.factory = factory
        self.template = factory()
        self.num = int(num)
        self.dim_x, self.dim_y = self.template.dim_x, self.template.dim_y
        self.x0 = np.array(x0, dtype=float)
        self.P0 = None if P0 is None else np.array(P0, dtype=float)
        self.template.reset(self.x0, self.P0)
        self.x_post = np.zeros((self.num, self.dim_x))
        P = self.template.P_post
        self.P_post = None if P is None else np.zeros((self.num, *P.shape))
        self.slow: dict[int, Estimator] = {}  # copy -> its own single estimator
        self.updated = np.zeros(self.num, dtype=bool)  # updated since the last predict/reset
        system = getattr(self.template, "system", None)
        #: the system, when its measurement reads the held control (ControlledMeasurement)
        self.controlled = (
            system
            if isinstance(system, ControlledMeasurement) and system.measurement_uses_control
            else None
        )
        #: (B, dim_u) each copy's last control (zeros after a reset), for ``controlled``
        self.u_held: Array | None = None

    # ---------------------------------------------------------------- driving
    def reset(self, idx: Array) -> None:
        """Restart copies ``idx`` at the prior (x0, P0)."""
        idx = np.asarray(idx, dtype=np.int64)
        for b in idx:
            self.slow.pop(int(b), None)
        self.updated[idx] = False
        if self.u_held is not None:
            self.u_held[idx] = 0.0
        self._reset_fast(idx)

    def predict(self, idx: Array, U: Array) -> None:
        """Propagate copies ``idx`` (b,) with controls U (b, dim_u)."""
        idx = np.asarray(idx, dtype=np.int64)
        U = np.asarray(U, dtype=float)
        if self.controlled is not None:
            if self.u_held is None:
                self.u_held = np.zeros((self.num, U.shape[1]))
            self.u_held[idx] = U
        fast = self._fast_mask(idx)
        for pos in np.flatnonzero(~fast):
            self.slow[int(idx[pos])].predict(U[pos])
        if fast.any():
            self._predict_fast(idx[fast], U[fast])
        self.updated[idx] = False

    def update(self, idx: Array, Y: Array) -> None:
        """Correct copies ``idx`` (b,) with readings Y (b, dim_y) and store their posteriors
        in ``x_post`` / ``P_post``."""
        idx = np.asarray(idx, dtype=np.int64)
        Y = np.asarray(Y, dtype=float)
        fast = self._fast_mask(idx)
        bound = self.template.measurement_bound
        complete = np.isfinite(Y).all(axis=1)
        if bound is not None:
            complete &= (np.abs(Y) <= bound).all(axis=1)
        # an incomplete reading, or a second update before a predict: hand the copy over
        # at its current state (posterior if updated, else prior)
        for pos in np.flatnonzero(fast & (~complete | self.updated[idx])):
            self._go_slow(int(idx[pos]))
        fast &= complete & ~self.updated[idx]
        if fast.any():
            failed = self._update_fast(idx[fast], Y[fast])
            for pos in np.flatnonzero(fast)[failed]:  # redo alone: it raises or repairs
                self._go_slow(int(idx[pos]))
            fast[np.flatnonzero(fast)[failed]] = False
        for pos in np.flatnonzero(~fast):
            b = int(idx[pos])
            est = self.slow[b]
            if self.controlled is not None:  # the copies share the system: read under b's
                est.system.held_control = self._held(np.array([b]))[0]
            est.update(Y[pos])
            self.x_post[b] = est.x_post
            if self.P_post is not None:
                self.P_post[b] = est.P_post
        self.updated[idx] = True

    # ---------------------------------------------------------------- hooks
    @abstractmethod
    def _reset_fast(self, idx: Array) -> None:
        """Set the prior of copies idx to (x0, P0)."""

    @abstractmethod
    def _predict_fast(self, idx: Array, U: Array) -> None:
        """Propagate the fast copies idx from their posteriors."""

    @abstractmethod
    def _update_fast(self, idx: Array, Y: Array) -> Array:
        """Update the fast copies idx with complete readings Y; write x_post (and P_post)
        of the clean ones; return the (b,) bool mask of those that were not clean."""

    @abstractmethod
    def _prior(self, b: int) -> tuple[Array, Array | None]:
        """(x, P) prior of the fast copy b (what its single estimator starts from)."""

    # ---------------------------------------------------------------- internals
    def _held(self, idx: Array) -> Array:
        """(b, dim_u) the last controls of copies idx (zeros before any predict)."""
        if self.u_held is None:
            return np.zeros((len(idx), self.controlled.held_control.shape[0]))
        return self.u_held[idx].copy()

    def _fast_mask(self, idx: Array) -> Array:
        if not self.slow:
            return np.ones(idx.size, dtype=bool)
        return np.array([int(b) not in self.slow for b in idx], dtype=bool)

    def _go_slow(self, b: int) -> None:
        est = self.factory()
        if self.updated[b]:
            x = self.x_post[b].copy()
            P = None if self.P_post is None else self.P_post[b].copy()
        else:
            x, P = self._prior(b)
        est.reset(x, P)
        self.slow[b] = est


class BatchEKF(BatchFilter):
    """:class:`BatchFilter` of an :class:`~estimators.ekf.EKF` on a system with
    :class:`FusedBatchDynamics` and :class:`FusedBatchMeasurement`."""

    def __init__(
        self, factory: Callable[[], Estimator], num: int, x0: Array, P0: Array | None
    ) -> None:
        super().__init__(factory, num, x0, P0)
        ekf = self.template
        if not isinstance(ekf, EKF):
            raise TypeError(f"BatchEKF needs an EKF, got {type(ekf).__name__}")
        system = ekf.system
        if not (
            isinstance(system, FusedBatchDynamics) and isinstance(system, FusedBatchMeasurement)
        ):
            raise TypeError(
                f"BatchEKF needs a system with f_and_F_batch and h_and_H_batch, got "
                f"{type(system).__name__}"
            )
        self.system = system
        self.Q, self.R = ekf.Q, ekf.R
        self.x = np.zeros((self.num, self.dim_x))  # priors
        self.P = np.zeros((self.num, self.dim_x, self.dim_x))

    def _reset_fast(self, idx: Array) -> None:
        self.x[idx] = self.template.x
        self.P[idx] = self.template.P

    def _predict_fast(self, idx: Array, U: Array) -> None:
        x_next, F = self.system.f_and_F_batch(self.x_post[idx], U)
        self.P[idx] = covariance_predict_batch(F, self.P_post[idx], self.Q)
        self.x[idx] = x_next

    def _update_fast(self, idx: Array, Y: Array) -> Array:
        x, P = self.x[idx], self.P[idx]
        if self.controlled is not None:
            hx, H = self.system.h_and_H_batch(x, self._held(idx))
        else:
            hx, H = self.system.h_and_H_batch(x)
        x_post, P_post, ok = joseph_update_batch(x, P, Y - hx, H, self.R)
        self.x_post[idx[ok]] = x_post[ok]
        self.P_post[idx[ok]] = P_post[ok]
        return ~ok

    def _prior(self, b: int) -> tuple[Array, Array | None]:
        return self.x[b].copy(), self.P[b].copy()


class BatchSteadyStateKalman(BatchFilter):
    """:class:`BatchFilter` of a :class:`~estimators.kalman.SteadyStateKalman`."""

    def __init__(
        self, factory: Callable[[], Estimator], num: int, x0: Array, P0: Array | None
    ) -> None:
        super().__init__(factory, num, x0, P0)
        kf = self.template
        if not isinstance(kf, SteadyStateKalman):
            raise TypeError(f"BatchSteadyStateKalman needs one, got {type(kf).__name__}")
        self.x = np.zeros((self.num, self.dim_x))
        self._no_reading = np.zeros((self.num, 0))

    def _reset_fast(self, idx: Array) -> None:
        self.x[idx] = self.template.x
        self.P_post[idx] = self.template.P_posterior

    def _predict_fast(self, idx: Array, U: Array) -> None:
        s = self.template.discrete
        no_gain = self.template._no_gain
        self.x[idx] = linear_predict_batch(
            self.x_post[idx], s.A, s.B, U, s.c, no_gain, self._no_reading[: idx.size]
        )

    def _update_fast(self, idx: Array, Y: Array) -> Array:
        s, kf = self.template.discrete, self.template
        self.x_post[idx] = linear_correct_batch(self.x[idx], Y, kf.K, s.C, s.d)
        self.P_post[idx] = kf.P_posterior
        return np.zeros(idx.size, dtype=bool)

    def _prior(self, b: int) -> tuple[Array, Array | None]:
        return self.x[b].copy(), None


class BatchLuenberger(BatchFilter):
    """:class:`BatchFilter` of a :class:`~estimators.luenberger.Luenberger` observer (its
    update holds the reading for the next predict; the estimate changes in the predict)."""

    def __init__(
        self, factory: Callable[[], Estimator], num: int, x0: Array, P0: Array | None
    ) -> None:
        super().__init__(factory, num, x0, P0)
        if not isinstance(self.template, Luenberger):
            raise TypeError(f"BatchLuenberger needs one, got {type(self.template).__name__}")
        self.x = np.zeros((self.num, self.dim_x))
        self.y_held = np.zeros((self.num, self.dim_y))

    def _reset_fast(self, idx: Array) -> None:
        self.x[idx] = self.template.x

    def _predict_fast(self, idx: Array, U: Array) -> None:
        Phi, Gu, Gy, g = self.template._maps(np.arange(self.dim_y))
        self.x[idx] = linear_predict_batch(self.x_post[idx], Phi, Gu, U, g, Gy, self.y_held[idx])

    def _update_fast(self, idx: Array, Y: Array) -> Array:
        self.y_held[idx] = Y
        self.x_post[idx] = self.x[idx]
        return np.zeros(idx.size, dtype=bool)

    def _prior(self, b: int) -> tuple[Array, Array | None]:
        return self.x[b].copy(), None


class EstimatorArray(BatchFilter):
    """:class:`BatchFilter` of any estimator: every copy its own single estimator, in a
    Python loop (no compiled batch; the same numbers)."""

    def _reset_fast(self, idx: Array) -> None:
        for b in idx:
            est = self.factory()
            est.reset(self.x0, self.P0)
            self.slow[int(b)] = est

    def _predict_fast(self, idx: Array, U: Array) -> None:  # every copy is slow
        raise AssertionError("EstimatorArray has no fast copies")

    def _update_fast(self, idx: Array, Y: Array) -> Array:
        raise AssertionError("EstimatorArray has no fast copies")

    def _prior(self, b: int) -> tuple[Array, Array | None]:
        raise AssertionError("EstimatorArray has no fast copies")


_BATCHES: dict[type, Callable[..., BatchFilter]] = {
    SteadyStateKalman: BatchSteadyStateKalman,
    Luenberger: BatchLuenberger,
}


def register_batch_filter(estimator_type: type, batch: Callable[..., BatchFilter]) -> None:
    """Use ``batch(factory, num, x0, P0)`` for estimators of exactly ``estimator_type``."""
    if not (isinstance(estimator_type, type) and issubclass(estimator_type, Estimator)):
        raise TypeError(f"estimator_type must be an Estimator subclass, got {estimator_type!r}")
    if not callable(batch):
        raise TypeError(f"batch must be callable, got {batch!r}")
    _BATCHES[estimator_type] = batch


def batch_filter(
    factory: Callable[[], Estimator], num: int, x0: Array, P0: Array | None
) -> BatchFilter:
    """The :class:`BatchFilter` for ``num`` copies of ``factory()``'s estimator: the
    registered kind for its exact type, :class:`BatchEKF` for an EKF (not iterated) whose
    system has the fused batch protocols, else :class:`EstimatorArray`."""
    probe = factory()
    kind = type(probe)
    if kind in _BATCHES:
        return _BATCHES[kind](factory, num, x0, P0)
    if (
        kind is EKF
        and probe.iterations == 1  # the batch runs the one-step update only
        and isinstance(probe.system, FusedBatchDynamics)
        and isinstance(probe.system, FusedBatchMeasurement)
    ):
        return BatchEKF(factory, num, x0, P0)
    return EstimatorArray(factory, num, x0, P0)
