"""tenseg-gym: tensegrity structures in node-distance coordinates, for estimation and RL.

Public API: :class:`Structure`, :class:`Member`, :func:`load_structure`,
:class:`TensegrityModel`, :class:`Ground`, :func:`simulate`, :class:`Trajectory`,
:func:`find_equilibrium` (from :mod:`.physics`); sensors and
:class:`~.sensing.TensegritySystem` live in :mod:`.sensing`, the environments in
:mod:`.envs`, the paper's study and the benchmark in :mod:`.studies`. Layers, lowest
first: ``estimators`` (a separate package) <- ``physics`` <- ``sensing`` <- ``envs`` <-
``studies`` <- ``cli``; nothing imports upward.

The first import, ``estimators._numba_cache``, makes numba's on-disk cache of the compiled
kernels safe to depend on before any kernel is defined: with no writable cache location
they are compiled in every process (one ``estimators.NumbaCacheWarning``), and a damaged
cache entry is recompiled instead of raising. The first compilation in a process (a cold
cache: a new install or changed sources) is announced on stderr, once, with the kernel
being compiled on a terminal (``tenseg warmup`` compiles them all up front).
"""

import estimators._numba_cache  # noqa: F401  (before any @njit(cache=True) below)

from ._moved import install_moved_module_aliases
from .envs.registration import ENV_IDS, ROLL_ENV_IDS, register_envs
from .physics import (
    Ground,
    Linearization,
    Member,
    Structure,
    StructureError,
    TensegrityModel,
    Trajectory,
    find_equilibrium,
    library_names,
    load_structure,
    simulate,
    structure_from_dict,
)

estimators._numba_cache.announce_compilation(
    "tenseg-gym: compiling kernels, first run only, about 2 min (cached on disk afterwards; "
    "`tenseg warmup` compiles all of them up front)",
    ("tenseg_gym", "estimators"),
)

__all__ = [
    "ENV_IDS",
    "ROLL_ENV_IDS",
    "Ground",
    "Linearization",
    "Member",
    "Structure",
    "StructureError",
    "TensegrityModel",
    "Trajectory",
    "find_equilibrium",
    "library_names",
    "load_structure",
    "simulate",
    "structure_from_dict",
]
__version__ = "0.1.0"

register_envs()
install_moved_module_aliases()
