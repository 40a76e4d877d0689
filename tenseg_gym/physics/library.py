"""Structure files (YAML, close to NTRT's) and the built-in structure library.

File format (all lengths in m, masses in kg, stiffness in N/m, damping in N s/m)::

    name: prism                 # optional, default the file name
    dim: 3                      # 2 or 3
    node_mass: 0.2              # mass of every node ...
    masses: {t0: 0.3}           # ... unless given here per node (optional)
    nodes:                      # named nodes
      b0: [1.0, 0.0, 0.0]
      t0: [-0.866, 0.5, 1.0]
    pair_groups:                # groups of node pairs, one member per pair
      bar: [[b0, t0], ...]
      vertical: [[b0, t2], ...]
    builders:                   # parameters per group
      bar: {kind: bar, stiffness: 2000, damping: 2.0}
      vertical: {kind: cable, stiffness: 100, damping: 0.5, actuated: true}
    prestress:                  # optional: rest lengths by the force-density method
      group: vertical           # the reference group ...
      force_density: 20.0       # ... gets this tension per unit length (N/m)
    defaults: {damping: axial}  # optional TensegrityModel options

Without ``prestress`` every builder gives ``rest_length``; with it none does, and the
rest lengths are found from the geometry so that the given node positions are an
equilibrium (cables in tension, bars in compression).

Library names: ``x-paper``, ``x``, ``prism``, ``icosahedron`` (YAML files shipped in
``tenseg_gym/physics/structures``) and ``tower-K`` for K >= 1 stacked prism modules.
"""

from __future__ import annotations

import math
import re
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .form_finding import self_stress
from .structure import MEMBER_KINDS, Member, Structure, StructureError

_TOP_KEYS = {
    "name",
    "dim",
    "node_mass",
    "masses",
    "nodes",
    "pair_groups",
    "builders",
    "prestress",
    "defaults",
}
_BUILDER_KEYS = {"kind", "stiffness", "damping", "rest_length", "actuated"}
_TOWER = re.compile(r"^tower-(\d+)$")


def library_names() -> list[str]:
    """Names accepted by :func:`load_structure` (``tower-K`` stands for any K >= 1)."""
    files = resources.files("tenseg_gym.physics") / "structures"
    names = sorted(p.name[: -len(".yaml")] for p in files.iterdir() if p.name.endswith(".yaml"))
    return [*names, "tower-K"]


def load_structure(name_or_path: str | Path) -> Structure:
    """Load a library structure by name (see :func:`library_names`) or a YAML file by path."""
    text = str(name_or_path)
    match = _TOWER.match(text)
    if match:
        modules = int(match.group(1))
        if modules < 1:
            raise StructureError(f"tower-K needs K >= 1, got {text!r}")
        return structure_from_dict(tower_spec(modules), source=text)
    library_file = resources.files("tenseg_gym.physics") / "structures" / f"{text}.yaml"
    if library_file.is_file():
        return structure_from_dict(yaml.safe_load(library_file.read_text()), source=text)
    path = Path(text)
    if path.suffix in (".yaml", ".yml") or path.exists():
        if not path.is_file():
            raise StructureError(f"{path}: no such structure file")
        try:
            data = yaml.safe_load(path.read_text())
        except yaml.YAMLError as exc:
            raise StructureError(f"{path}: not valid YAML: {exc}") from None
        return structure_from_dict(data, source=str(path))
    raise StructureError(
        f"unknown structure {text!r}: use a YAML file path or one of {library_names()}"
    )


def structure_from_dict(data: Any, source: str = "<dict>") -> Structure:
    """Build a Structure from the parsed file format above; errors start with ``source``."""
    try:
        return _parse(data, source)
    except StructureError as exc:
        message = str(exc)
        raise StructureError(
            message if message.startswith(source) else f"{source}: {message}"
        ) from None


def _parse(data: Any, source: str) -> Structure:
    if not isinstance(data, dict):
        raise StructureError("the file must hold a mapping with nodes, pair_groups, builders")
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise StructureError(f"unknown keys {sorted(unknown)}; allowed {sorted(_TOP_KEYS)}")
    for key in ("dim", "nodes", "pair_groups", "builders"):
        if key not in data:
            raise StructureError(f"missing key '{key}'")
    dim = data["dim"]
    if dim not in (2, 3):
        raise StructureError(f"dim must be 2 or 3, got {dim!r}")
    nodes_in = data["nodes"]
    if not isinstance(nodes_in, dict) or not nodes_in:
        raise StructureError("nodes must be a non-empty mapping name: [coordinates]")
    names = [str(k) for k in nodes_in]
    positions = []
    for name, xyz in nodes_in.items():
        if not isinstance(xyz, list | tuple) or len(xyz) != dim:
            raise StructureError(f"node '{name}' needs {dim} coordinates, got {xyz!r}")
        positions.append([_number(c, f"node '{name}' coordinate") for c in xyz])
    nodes = np.array(positions, dtype=float)
    index = {name: k for k, name in enumerate(names)}

    masses = np.full(len(names), _number(data.get("node_mass", 1.0), "node_mass"))
    for name, mass in (data.get("masses") or {}).items():
        if str(name) not in index:
            raise StructureError(f"masses: unknown node '{name}'; nodes are {names}")
        masses[index[str(name)]] = _number(mass, f"mass of node '{name}'")

    groups = data["pair_groups"]
    builders = data["builders"]
    if not isinstance(groups, dict) or not isinstance(builders, dict):
        raise StructureError("pair_groups and builders must be mappings keyed by group name")
    prestress = data.get("prestress")
    pairs: list[tuple[int, int]] = []
    params: list[dict] = []
    group_names: list[str] = []
    for group, pair_list in groups.items():
        if group not in builders:
            raise StructureError(f"group '{group}' has no entry in builders")
        builder = _builder(group, builders[group], with_rest_length=prestress is None)
        if not isinstance(pair_list, list):
            raise StructureError(f"group '{group}': expected a list of [node, node] pairs")
        for pair in pair_list:
            if not isinstance(pair, list | tuple) or len(pair) != 2:
                raise StructureError(f"group '{group}': pair {pair!r} is not [node, node]")
            for end in pair:
                if str(end) not in index:
                    raise StructureError(
                        f"group '{group}': pair {list(pair)} names unknown node '{end}'"
                    )
            pairs.append((index[str(pair[0])], index[str(pair[1])]))
            params.append(builder)
            group_names.append(str(group))
    extra = set(builders) - set(groups)
    if extra:
        raise StructureError(f"builders {sorted(extra)} have no pair group")

    rest = [p.get("rest_length") for p in params]
    if prestress is not None:
        rest = _prestressed_rest_lengths(nodes, pairs, params, group_names, prestress)
    members = tuple(
        Member(
            i=i,
            j=j,
            kind=p["kind"],
            stiffness=p["stiffness"],
            rest_length=float(rho),
            damping=p["damping"],
            actuated=p["actuated"],
            group=g,
        )
        for (i, j), p, rho, g in zip(pairs, params, rest, group_names, strict=True)
    )
    defaults = data.get("defaults") or {}
    allowed = {"damping": ("axial", "vector"), "pairs": ("all", "members"),
               "ordering": ("node-major", "axis-major")}  # fmt: skip
    if not isinstance(defaults, dict):
        raise StructureError("defaults must be a mapping, e.g. {damping: axial}")
    for key, value in defaults.items():
        if key not in allowed:
            raise StructureError(f"defaults: unknown key '{key}'; allowed {sorted(allowed)}")
        if value not in allowed[key]:
            raise StructureError(f"defaults: {key} must be one of {allowed[key]}, got {value!r}")
    return Structure(
        dim=dim,
        nodes=nodes,
        node_names=tuple(names),
        masses=masses,
        members=members,
        name=str(data.get("name", Path(source).stem)),
        defaults=dict(defaults),
    )


def _number(value: Any, what: str) -> float:
    if isinstance(value, str):  # YAML 1.1 reads 1e-3 (no dot) as a string
        try:
            value = float(value)
        except ValueError:
            pass
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise StructureError(f"{what} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise StructureError(f"{what} must be finite, got {value}")
    return float(value)


def _builder(group: str, spec: Any, with_rest_length: bool) -> dict:
    where = f"builders '{group}'"
    if not isinstance(spec, dict):
        raise StructureError(f"{where}: expected a mapping of parameters")
    unknown = set(spec) - _BUILDER_KEYS
    if unknown:
        raise StructureError(f"{where}: unknown fields {sorted(unknown)}")
    kind = spec.get("kind")
    if kind not in MEMBER_KINDS:
        raise StructureError(f"{where}: kind must be one of {MEMBER_KINDS}, got {kind!r}")
    if "stiffness" not in spec:
        raise StructureError(f"{where}: missing field 'stiffness'")
    out = {
        "kind": kind,
        "stiffness": _number(spec["stiffness"], f"{where}: stiffness"),
        "damping": _number(spec.get("damping", 0.0), f"{where}: damping"),
        "actuated": spec.get("actuated", False),
    }
    if not isinstance(out["actuated"], bool):
        raise StructureError(f"{where}: actuated must be true or false")
    if with_rest_length:
        if "rest_length" not in spec:
            raise StructureError(f"{where}: missing field 'rest_length' (or give 'prestress')")
        out["rest_length"] = _number(spec["rest_length"], f"{where}: rest_length")
    elif "rest_length" in spec:
        raise StructureError(f"{where}: rest_length is set by 'prestress'; remove one of them")
    return out


def _prestressed_rest_lengths(
    nodes: np.ndarray,
    pairs: list[tuple[int, int]],
    params: list[dict],
    group_names: list[str],
    prestress: Any,
) -> np.ndarray:
    if not isinstance(prestress, dict) or set(prestress) != {"group", "force_density"}:
        raise StructureError("prestress needs exactly 'group' and 'force_density'")
    order = list(dict.fromkeys(group_names))
    reference = prestress["group"]
    if reference not in order:
        raise StructureError(f"prestress: unknown group '{reference}'; groups are {order}")
    target = _number(prestress["force_density"], "prestress: force_density")
    pair_array = np.array(pairs)
    group_of_member = np.array([order.index(g) for g in group_names])
    for k, (i, j) in enumerate(pairs):
        if np.linalg.norm(nodes[j] - nodes[i]) <= 1e-12:
            raise StructureError(f"group '{group_names[k]}': pair {k} has zero length")
    weights = self_stress(nodes, pair_array, group_of_member)
    weights = weights * (target / weights[order.index(reference)])
    q = weights[group_of_member]
    lengths = np.linalg.norm(nodes[pair_array[:, 1]] - nodes[pair_array[:, 0]], axis=1)
    stiffness = np.array([p["stiffness"] for p in params])
    for k, p in enumerate(params):
        label = f"group '{group_names[k]}'"
        if p["kind"] == "cable" and q[k] <= 0:
            raise StructureError(f"{label}: the self-stress puts a cable in compression")
        if p["kind"] == "bar" and q[k] >= 0:
            raise StructureError(f"{label}: the self-stress puts a bar in tension")
        if q[k] >= stiffness[k]:
            raise StructureError(
                f"{label}: force density {q[k]:.4g} N/m >= stiffness {stiffness[k]:.4g} N/m "
                "gives a non-positive rest length; lower prestress.force_density"
            )
    return lengths * (1.0 - q / stiffness)


def tower_spec(modules: int, radius: float = 0.5, height: float = 0.8) -> dict:
    """File-format dict of a tower of ``modules`` stacked 3-bar prisms (class 2).

    Ring k (k = 0..modules) has three nodes at height k * height on a circle of
    ``radius``, turned by k * 150 degrees, the twist at which a 3-prism admits a
    self-stress. Module k joins ring k to ring k + 1 by three bars and three cables.
    """
    twist = np.deg2rad(150.0)
    nodes = {}
    for k in range(modules + 1):
        for i in range(3):
            angle = 2 * np.pi * i / 3 + k * twist
            nodes[f"n{k}_{i}"] = [
                float(radius * np.cos(angle)),
                float(radius * np.sin(angle)),
                float(k * height),
            ]
    bars, verticals, ends, inner = [], [], [], []
    for k in range(modules):
        for i in range(3):
            bars.append([f"n{k}_{i}", f"n{k + 1}_{i}"])
            verticals.append([f"n{k}_{i}", f"n{k + 1}_{(i + 2) % 3}"])
    for k in range(modules + 1):
        ring = [[f"n{k}_{i}", f"n{k}_{(i + 1) % 3}"] for i in range(3)]
        (ends if k in (0, modules) else inner).extend(ring)
    groups = {"bar": bars, "vertical": verticals, "end_ring": ends}
    if inner:
        groups["inner_ring"] = inner
    cable = {"kind": "cable", "stiffness": 200.0, "damping": 0.5}
    return {
        "name": f"tower-{modules}",
        "dim": 3,
        "node_mass": 0.2,
        "nodes": nodes,
        "pair_groups": groups,
        "builders": {
            "bar": {"kind": "bar", "stiffness": 2000.0, "damping": 2.0},
            "vertical": {**cable, "actuated": True},
            "end_ring": dict(cable),
            **({"inner_ring": dict(cable)} if inner else {}),
        },
        "prestress": {"group": "vertical", "force_density": 20.0},
    }
