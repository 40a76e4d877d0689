"""Old module paths of tenseg-gym 0.1 (before the sub-packages), kept for one release.

``import tenseg_gym.sensors`` (and the like) still works: a meta-path finder loads the
new module under the old name, with a DeprecationWarning. Nothing is imported until an
old name is asked for.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import warnings

#: old module -> new module
MOVED = {
    "tenseg_gym.structure": "tenseg_gym.physics.structure",
    "tenseg_gym.library": "tenseg_gym.physics.library",
    "tenseg_gym.form_finding": "tenseg_gym.physics.form_finding",
    "tenseg_gym.coordinates": "tenseg_gym.physics.coordinates",
    "tenseg_gym.kernel": "tenseg_gym.physics.kernel",
    "tenseg_gym.model": "tenseg_gym.physics.model",
    "tenseg_gym.simulate": "tenseg_gym.physics.simulate",
    "tenseg_gym.equilibrium": "tenseg_gym.physics.equilibrium",
    "tenseg_gym.sensors": "tenseg_gym.sensing.sensors",
    "tenseg_gym.discrete": "tenseg_gym.sensing.system",
    "tenseg_gym.rollout": "tenseg_gym.sensing.rollout",
    "tenseg_gym.frames": "tenseg_gym.sensing.frames",
    "tenseg_gym.registration": "tenseg_gym.envs.registration",
    "tenseg_gym.wrappers": "tenseg_gym.envs.wrappers",
    "tenseg_gym.paper": "tenseg_gym.studies.paper",
    "tenseg_gym.bench": "tenseg_gym.studies.bench",
}


class _AliasLoader(importlib.abc.Loader):
    def __init__(self, new_name: str) -> None:
        self.new_name = new_name

    def create_module(self, spec):
        warnings.warn(
            f"{spec.name} moved to {self.new_name}; the old name goes in the next release",
            DeprecationWarning,
            stacklevel=2,
        )
        module = importlib.import_module(self.new_name)
        sys.modules[spec.name] = module
        return module

    def exec_module(self, module) -> None:
        """The new module is already executed."""


class _MovedModuleFinder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname, path=None, target=None):
        if fullname not in MOVED:
            return None
        return importlib.util.spec_from_loader(fullname, _AliasLoader(MOVED[fullname]))


def install_moved_module_aliases() -> None:
    """Put the finder on ``sys.meta_path`` (once)."""
    if not any(isinstance(finder, _MovedModuleFinder) for finder in sys.meta_path):
        sys.meta_path.append(_MovedModuleFinder())
