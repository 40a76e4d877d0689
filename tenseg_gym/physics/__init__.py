"""Physics: structures (library, YAML files, force-density prestress), node-distance
coordinates, the compiled kernel, the model and its linearisation, simulation and
equilibria. Knows nothing of sensors, estimators or environments (of ``estimators`` it
uses only the guard of numba's cache, ``estimators._numba_cache``)."""

from .contact import Ground
from .equilibrium import find_equilibrium
from .library import library_names, load_structure, structure_from_dict
from .model import Linearization, TensegrityModel
from .simulate import Trajectory, simulate
from .structure import Member, Structure, StructureError

__all__ = [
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
