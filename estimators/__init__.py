"""Generic state estimation: Luenberger observer, steady-state Kalman, EKF, UKF, and the
posterior Cramér-Rao bound (``pcrb``) that no estimator can beat.

The package knows no tensegrity: it works on any :class:`LinearSystem` or
:class:`NonlinearSystem`. See ``estimators.base`` for the predict/update/step
conventions and ``estimators.registry`` for what each named estimator needs.

Importing the package first makes numba's on-disk cache of its compiled kernels safe to
depend on (``estimators._numba_cache``): no writable cache location means compiling in
every process with one :class:`NumbaCacheWarning`, a damaged cache entry is recompiled.
"""

from ._numba_cache import NumbaCacheWarning
from .base import Estimator
from .design import design_matrix, discrete_observer_gain, observer_gain
from .ekf import EKF
from .kalman import SteadyStateKalman, filter_gain_from_prior
from .luenberger import Luenberger
from .metrics import anees, anees_band, is_diverged, nees, nis, rmse
from .observability import ModeObservability, ObservabilityResult, observability
from .pcrb import PCRBResult, pcrb
from .registry import available_estimators, make_estimator, register_estimator
from .systems import (
    BatchedDynamics,
    BatchedMeasurement,
    BoundedMeasurement,
    CallableSystem,
    FusedDynamics,
    FusedMeasurement,
    LinearizableSystem,
    LinearModel,
    LinearSystem,
    NonlinearSystem,
    as_nonlinear,
    discretize,
    van_loan,
    zoh,
)
from .ukf import UKF

__all__ = [
    "EKF",
    "UKF",
    "BatchedDynamics",
    "BatchedMeasurement",
    "BoundedMeasurement",
    "CallableSystem",
    "FusedDynamics",
    "FusedMeasurement",
    "LinearizableSystem",
    "Estimator",
    "LinearModel",
    "LinearSystem",
    "Luenberger",
    "ModeObservability",
    "NonlinearSystem",
    "NumbaCacheWarning",
    "ObservabilityResult",
    "PCRBResult",
    "SteadyStateKalman",
    "anees",
    "anees_band",
    "as_nonlinear",
    "available_estimators",
    "design_matrix",
    "discrete_observer_gain",
    "discretize",
    "filter_gain_from_prior",
    "is_diverged",
    "make_estimator",
    "nees",
    "nis",
    "observability",
    "observer_gain",
    "pcrb",
    "register_estimator",
    "rmse",
    "van_loan",
    "zoh",
]
