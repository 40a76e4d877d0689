"""tenseg-gym: tensegrity structures in node-distance coordinates, for estimation and RL.

Public API: :class:`Structure`, :class:`Member`, :func:`load_structure`,
:class:`TensegrityModel`, :func:`simulate`, :class:`Trajectory`.
"""

from .library import library_names, load_structure, structure_from_dict
from .model import Linearization, TensegrityModel
from .registration import ENV_IDS, register_envs
from .simulate import Trajectory, simulate
from .structure import Member, Structure, StructureError

__all__ = [
    "ENV_IDS",
    "Linearization",
    "Member",
    "Structure",
    "StructureError",
    "TensegrityModel",
    "Trajectory",
    "library_names",
    "load_structure",
    "simulate",
    "structure_from_dict",
]
__version__ = "0.1.0"

register_envs()
