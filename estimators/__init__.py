"""Generic state estimation: Luenberger observer, steady-state Kalman, EKF (and the
iterated EKF, ``EKF(iterations=k)``), UKF, and the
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
from .ekf import EKF, IEKF_ITERATIONS
from .kalman import SteadyStateKalman, filter_gain_from_prior
from .luenberger import Luenberger
from .metrics import (
    INVARIANT_RTOL,
    anees,
    anees_band,
    invariant_nees,
    is_diverged,
    mapped_nees,
    nees,
    nis,
    rmse,
)
from .observability import ModeObservability, ObservabilityResult, observability
from .offsets import OffsetAugmented
from .pcrb import PCRBResult, pcrb
from .quotient_ekf import QuotientEKF, Symmetry
from .registry import available_estimators, make_estimator, register_estimator
from .second_order_quotient import InvariantMoments, SecondOrderQuotientEKF
from .smoother import SmootherLog, smooth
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
    "IEKF_ITERATIONS",
    "INVARIANT_RTOL",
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
    "OffsetAugmented",
    "InvariantMoments",
    "SecondOrderQuotientEKF",
    "PCRBResult",
    "QuotientEKF",
    "SmootherLog",
    "SteadyStateKalman",
    "Symmetry",
    "anees",
    "anees_band",
    "as_nonlinear",
    "available_estimators",
    "design_matrix",
    "discrete_observer_gain",
    "discretize",
    "filter_gain_from_prior",
    "invariant_nees",
    "is_diverged",
    "mapped_nees",
    "make_estimator",
    "nees",
    "nis",
    "observability",
    "observer_gain",
    "pcrb",
    "register_estimator",
    "rmse",
    "smooth",
    "van_loan",
    "zoh",
]
