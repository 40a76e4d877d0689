"""Module paths of tenseg-gym 0.1 still import, as the new modules, with a warning."""

import json
import subprocess
import sys

from tenseg_gym._moved import MOVED

PROBE = """
import importlib, json, sys, warnings
import tenseg_gym
out = {}
for old, new in json.loads(sys.argv[1]).items():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        module = importlib.import_module(old)
    out[old] = {
        "same": module is importlib.import_module(new),
        "warnings": [str(w.message) for w in caught if w.category is DeprecationWarning],
    }
print(json.dumps(out))
"""


def test_old_module_paths_are_the_new_modules_with_a_deprecation_warning():
    # a fresh interpreter, so that no alias is in sys.modules yet
    done = subprocess.run(
        [sys.executable, "-c", PROBE, json.dumps(MOVED)], capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert set(result) == set(MOVED) and len(MOVED) == 16
    for old, new in MOVED.items():
        assert result[old]["same"], old
        assert (
            f"{old} moved to {new}; the old name goes in the next release"
            in (result[old]["warnings"])
        ), (old, result[old])
