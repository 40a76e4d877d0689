"""Structure files (this project's YAML, or NASA NTRT's read unchanged) and the built-in library.

File format (all lengths in m, masses in kg, stiffness in N/m, damping in N s/m)::

    name: prism                 # optional, default the file name
    dim: 3                      # 2 or 3
    node_mass: 0.2              # mass of every node ...
    masses: {t0: 0.3}           # ... unless given here per node (optional)
    node_radius: 0.05           # contact radius of every node in m (optional, default 0)
    radii: {t0: 0.08}           # ... unless given here per node (optional)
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

A builder may also give ``max_tension`` (N) and ``max_speed`` (m/s), actuator limits kept
on each Member (default none), and any of stiffness, damping, rest_length, max_tension,
max_speed as a list with one value per pair of its group.

Without ``prestress`` every builder gives ``rest_length``; with it none does, and the
rest lengths are found from the geometry so that the given node positions are an
equilibrium (cables in tension, bars in compression).

Files are UTF-8. A key given twice in one mapping (at any level: a top-level key, a node,
a group, a builder field) is an error naming the file, the line and the key, as is a
value of the wrong type (``dim`` the integer 2 or 3, ``masses`` a mapping, numbers where
numbers go, ...); every error is a :class:`StructureError` that starts with the file.

NASA NTRT's own structure files are read unchanged by :mod:`.ntrt` (detected, or
``format="ntrt"``). Library names: ``x-paper``, ``x``, ``prism``, ``icosahedron``, the
robots ``superball`` (NASA's SUPERball, figures of NTRT's model) and ``prism-robot`` (a
3-bar robot of realistic size) (YAML files shipped in ``tenseg_gym/physics/structures``)
and ``tower-K`` for K >= 1 stacked prism modules.
"""

from __future__ import annotations

import math
import re
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from . import ntrt
from .form_finding import self_stress
from .structure import MEMBER_KINDS, Member, Structure, StructureError

_TOP_KEYS = {
    "name",
    "dim",
    "node_mass",
    "masses",
    "node_radius",
    "radii",
    "nodes",
    "pair_groups",
    "builders",
    "prestress",
    "defaults",
}
_BUILDER_KEYS = {"kind", "stiffness", "damping", "rest_length", "actuated", "max_tension",
                 "max_speed"}  # fmt: skip
#: builder fields that may also be a list with one value per pair of the group
_PER_PAIR = ("stiffness", "damping", "rest_length", "max_tension", "max_speed")
_TOWER = re.compile(r"^tower-(\d+)$")
_MERGE_TAG = "tag:yaml.org,2002:merge"


class _StrictLoader(yaml.SafeLoader):
    """PyYAML's SafeLoader that refuses a key repeated in one mapping, at any depth.

    ``name`` is the file name that PyYAML's own error marks (syntax errors) show.
    Explicit keys may override those brought in by a merge key (``<<: *anchor``), as
    YAML allows; two explicit equal keys raise :class:`StructureError` with the file,
    both lines and the path of the mapping.
    """

    def __init__(self, stream: str, name: str) -> None:
        super().__init__(stream)
        self.name = name
        self._where: dict[int, tuple[str, ...]] = {}  # id(mapping node) -> its key path

    def construct_document(self, node: yaml.Node) -> Any:
        self._where[id(node)] = ()
        return super().construct_document(node)

    def construct_mapping(self, node: yaml.Node, deep: bool = False) -> dict:
        if isinstance(node, yaml.MappingNode):
            where = self._where.get(id(node))
            first_at: dict[Any, str] = {}
            for key_node, value_node in node.value:
                if key_node.tag == _MERGE_TAG:
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    seen = key in first_at
                except TypeError:  # unhashable: SafeConstructor raises its own error
                    continue
                mark = key_node.start_mark
                at = f"line {mark.line + 1}, column {mark.column + 1}"
                if seen:
                    if where is None:  # a mapping inside a list
                        inside = f"in the mapping of line {node.start_mark.line + 1}"
                    else:
                        inside = "under " + ".".join(where) if where else "at the top level"
                    raise StructureError(
                        f"{self.name}: {at}: duplicate key {str(key)!r} {inside} "
                        f"(first given at {first_at[key]}); each key may appear once"
                    )
                first_at[key] = at
                if where is not None:
                    self._where[id(value_node)] = (*where, str(key))
        return super().construct_mapping(node, deep=deep)


def _load_yaml(raw: bytes, name: str) -> Any:
    """Parse the bytes of a structure file ``name``: UTF-8, YAML, no repeated keys."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        column = exc.start - (raw.rfind(b"\n", 0, exc.start) + 1) + 1
        raise StructureError(
            f"{name}: not UTF-8 text: byte 0x{raw[exc.start]:02x} at line {line}, column "
            f"{column} ({exc.reason}); save the file as UTF-8"
        ) from None
    loader = _StrictLoader(text, name)
    try:
        return loader.get_single_data()
    except yaml.YAMLError as exc:
        raise StructureError(f"{name}: not valid YAML: {exc}") from None
    finally:
        loader.dispose()


def library_names() -> list[str]:
    """Names accepted by :func:`load_structure` (``tower-K`` stands for any K >= 1)."""
    files = resources.files("tenseg_gym.physics") / "structures"
    names = sorted(p.name[: -len(".yaml")] for p in files.iterdir() if p.name.endswith(".yaml"))
    return [*names, "tower-K"]


def _read_bytes(path: Path) -> bytes:
    """The bytes of structure file ``path``; a missing or unreadable file is a StructureError."""
    if not path.is_file():
        raise StructureError(f"{path}: no such structure file")
    try:
        return path.read_bytes()
    except OSError as exc:
        raise StructureError(f"{path}: cannot read the file: {exc.strerror}") from None


def _read_ntrt_file(path: Path) -> Any:
    """One NTRT file parsed as yaml-cpp reads it (:func:`ntrt.yaml_cpp_text`), keys unique."""
    raw = _read_bytes(path)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        return _load_yaml(raw, str(path))  # its error names the byte
    return _load_yaml(ntrt.yaml_cpp_text(text).encode("utf-8"), str(path))


def load_structure(
    name_or_path: str | Path,
    format: str | None = None,  # noqa: A002 (the word users know)
    scale: float = 1.0,
    rod_stiffness: float | None = None,
    rod_damping: float | None = None,
) -> Structure:
    """Load a library structure by name (see :func:`library_names`) or a file by path.

    format: ``None`` (detect), ``"tenseg"`` (this project's YAML) or ``"ntrt"`` (a NASA
        NTRT structure file, read unchanged: :mod:`tenseg_gym.physics.ntrt`). A file is
        NTRT's when its top-level keys are all NTRT's (nodes, pair_groups, builders,
        substructures, bond_groups) and it has no ``dim``.
    scale, rod_stiffness, rod_damping: NTRT files only (see :func:`ntrt.load_ntrt`):
        metres per file length unit, and the stiffness (N/m) and damping (N s/m) of the
        bars that model NTRT's rigid rods.
    """
    if format not in (None, "tenseg", "ntrt"):
        raise StructureError(f"format must be None, 'tenseg' or 'ntrt', got {format!r}")
    ntrt_options = {"scale": scale, "rod_stiffness": rod_stiffness, "rod_damping": rod_damping}
    text = str(name_or_path)
    library_file = resources.files("tenseg_gym.physics") / "structures" / f"{text}.yaml"
    if (_TOWER.match(text) or library_file.is_file()) and (
        format == "ntrt" or (scale, rod_stiffness, rod_damping) != (1.0, None, None)
    ):
        raise StructureError(
            f"{text!r} is a library structure: format='ntrt', scale, rod_stiffness and "
            "rod_damping apply to NTRT files only"
        )
    match = _TOWER.match(text)
    if match:
        modules = int(match.group(1))
        if modules < 1:
            raise StructureError(f"tower-K needs K >= 1, got {text!r}")
        return structure_from_dict(tower_spec(modules), source=text)
    if library_file.is_file():
        data = _load_yaml(library_file.read_bytes(), f"{text}.yaml")
        return structure_from_dict(data, source=text)
    path = Path(text)
    if path.suffix in (".yaml", ".yml") or path.exists() or format == "ntrt":
        raw = _read_bytes(path)
        if format is None:
            try:
                format = "ntrt" if ntrt.looks_like_ntrt(_read_ntrt_file(path)) else "tenseg"
            except StructureError:
                format = "tenseg"  # not readable as NTRT: the project reader says why
        if format == "ntrt":
            return ntrt.load_ntrt(path, _read_ntrt_file, **ntrt_options)
        if (scale, rod_stiffness, rod_damping) != (1.0, None, None):
            raise StructureError(
                f"{path}: scale, rod_stiffness and rod_damping apply to NTRT files only"
            )
        return structure_from_dict(_load_yaml(raw, str(path)), source=str(path))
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
    unknown = {str(k) for k in data} - _TOP_KEYS
    if unknown:
        raise StructureError(f"unknown keys {sorted(unknown)}; allowed {sorted(_TOP_KEYS)}")
    for key in ("dim", "nodes", "pair_groups", "builders"):
        if key not in data:
            raise StructureError(f"missing key '{key}'")
    dim = data["dim"]
    if isinstance(dim, bool) or not isinstance(dim, int | np.integer) or dim not in (2, 3):
        raise StructureError(f"dim must be 2 or 3 (an integer), got {dim!r}")
    name = data.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise StructureError(f"name must be a non-empty string, got {name!r}")
    nodes_in = _mapping(data["nodes"], "nodes", "name: [coordinates]", required=True)
    if not nodes_in:
        raise StructureError("nodes must be a non-empty mapping name: [coordinates]")
    names = [_name(k, "node") for k in nodes_in]
    positions = []
    for label, xyz in zip(names, nodes_in.values(), strict=True):
        if not isinstance(xyz, list | tuple) or len(xyz) != dim:
            raise StructureError(f"node '{label}' needs {dim} coordinates, got {xyz!r}")
        positions.append([_number(c, f"node '{label}' coordinate") for c in xyz])
    nodes = np.array(positions, dtype=float)
    index = {label: k for k, label in enumerate(names)}

    masses = np.full(len(names), _number(data.get("node_mass", 1.0), "node_mass"))
    for node, mass in _mapping(data.get("masses"), "masses", "{node: kg}").items():
        label = _name(node, "masses: node")
        if label not in index:
            raise StructureError(f"masses: unknown node '{label}'; nodes are {names}")
        masses[index[label]] = _number(mass, f"mass of node '{label}'")

    radius = np.full(len(names), _number(data.get("node_radius", 0.0), "node_radius"))
    for node, value in _mapping(data.get("radii"), "radii", "{node: m}").items():
        label = _name(node, "radii: node")
        if label not in index:
            raise StructureError(f"radii: unknown node '{label}'; nodes are {names}")
        radius[index[label]] = _number(value, f"radius of node '{label}'")

    groups = _mapping(data["pair_groups"], "pair_groups", "group: [[node, node], ...]", True)
    builders = _mapping(data["builders"], "builders", "group: {kind: ..., ...}", True)
    groups = {_name(k, "pair_groups: group"): v for k, v in groups.items()}
    builders = {_name(k, "builders: group"): v for k, v in builders.items()}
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
        for key in _PER_PAIR:
            if isinstance(builder.get(key), list) and len(builder[key]) != len(pair_list):
                raise StructureError(
                    f"builders '{group}': {key} lists {len(builder[key])} values for "
                    f"{len(pair_list)} pairs"
                )
        for position, pair in enumerate(pair_list):
            if not isinstance(pair, list | tuple) or len(pair) != 2:
                raise StructureError(f"group '{group}': pair {pair!r} is not [node, node]")
            ends = [_name(end, f"group '{group}': pair {pair!r}: node") for end in pair]
            for end in ends:
                if end not in index:
                    raise StructureError(
                        f"group '{group}': pair {list(pair)} names unknown node '{end}'"
                    )
            pairs.append((index[ends[0]], index[ends[1]]))
            params.append(
                {k: (v[position] if k in _PER_PAIR and isinstance(v, list) else v)
                 for k, v in builder.items()}
            )  # fmt: skip
            group_names.append(group)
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
            max_tension=p["max_tension"],
            max_speed=p["max_speed"],
        )
        for (i, j), p, rho, g in zip(pairs, params, rest, group_names, strict=True)
    )
    defaults = _mapping(data.get("defaults"), "defaults", "e.g. {damping: axial}")
    allowed = {"damping": ("axial", "vector"), "pairs": ("all", "members"),
               "ordering": ("node-major", "axis-major")}  # fmt: skip
    for key, value in defaults.items():
        if key not in allowed:
            raise StructureError(f"defaults: unknown key '{key}'; allowed {sorted(allowed)}")
        if not isinstance(value, str) or value not in allowed[key]:
            raise StructureError(f"defaults: {key} must be one of {allowed[key]}, got {value!r}")
    return Structure(
        dim=dim,
        nodes=nodes,
        node_names=tuple(names),
        masses=masses,
        members=members,
        name=name,
        defaults=dict(defaults),
        node_radius=radius,
    )


def _mapping(value: Any, what: str, form: str, required: bool = False) -> dict:
    """``value`` if it is a mapping; an absent optional one (None, an empty ``key:``) is {}."""
    if value is None and not required:
        return {}
    if not isinstance(value, dict):
        raise StructureError(
            f"{what} must be a mapping {form}, got {type(value).__name__} {value!r}"
        )
    return value


def _name(value: Any, what: str) -> str:
    """A node or group name: a string or a whole number (YAML reads ``1`` as an int)."""
    if isinstance(value, bool) or not isinstance(value, str | int | np.integer):
        raise StructureError(
            f"{what} name must be a string or a whole number, got {value!r} "
            "(quote it: YAML reads yes/no/on/off as booleans and ~ as null)"
        )
    return str(value)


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


def _numbers(value: Any, what: str) -> float | list[float]:
    """A number, or a list of numbers (one per pair of the group); inf only as a default."""
    if isinstance(value, float) and value == math.inf:
        return value
    if isinstance(value, list):
        return [_number(v, f"{what}[{k}]") for k, v in enumerate(value)]
    return _number(value, what)


def _builder(group: str, spec: Any, with_rest_length: bool) -> dict:
    where = f"builders '{group}'"
    if not isinstance(spec, dict):
        raise StructureError(f"{where}: expected a mapping of parameters, got {spec!r}")
    unknown = {str(k) for k in spec} - _BUILDER_KEYS
    if unknown:
        raise StructureError(f"{where}: unknown fields {sorted(unknown)}")
    kind = spec.get("kind")
    if not isinstance(kind, str) or kind not in MEMBER_KINDS:
        raise StructureError(f"{where}: kind must be one of {MEMBER_KINDS}, got {kind!r}")
    if "stiffness" not in spec:
        raise StructureError(f"{where}: missing field 'stiffness'")
    out = {
        "kind": kind,
        "stiffness": _numbers(spec["stiffness"], f"{where}: stiffness"),
        "damping": _numbers(spec.get("damping", 0.0), f"{where}: damping"),
        "actuated": spec.get("actuated", False),
        "max_tension": _numbers(spec.get("max_tension", math.inf), f"{where}: max_tension"),
        "max_speed": _numbers(spec.get("max_speed", math.inf), f"{where}: max_speed"),
    }
    if not isinstance(out["actuated"], bool):
        raise StructureError(f"{where}: actuated must be true or false, got {out['actuated']!r}")
    if with_rest_length:
        if "rest_length" not in spec:
            raise StructureError(f"{where}: missing field 'rest_length' (or give 'prestress')")
        out["rest_length"] = _numbers(spec["rest_length"], f"{where}: rest_length")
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
        raise StructureError(
            f"prestress must be a mapping of exactly 'group' and 'force_density', got {prestress!r}"
        )
    order = list(dict.fromkeys(group_names))
    reference = _name(prestress["group"], "prestress: group")
    if reference not in order:
        raise StructureError(f"prestress: unknown group '{reference}'; groups are {order}")
    target = _number(prestress["force_density"], "prestress: force_density")
    if target <= 0:
        raise StructureError(f"prestress: force_density must be > 0 N/m, got {target}")
    pair_array = np.array(pairs)
    group_of_member = np.array([order.index(g) for g in group_names])
    for k, (i, j) in enumerate(pairs):
        if np.linalg.norm(nodes[j] - nodes[i]) <= 1e-12:
            raise StructureError(f"group '{group_names[k]}': pair {k} has zero length")
    weights = self_stress(nodes, pair_array, group_of_member)
    if abs(weights[order.index(reference)]) <= 1e-8 * np.abs(weights).max():
        raise StructureError(
            f"prestress: the self-stress carries no force in group '{reference}'; "
            "choose another prestress.group"
        )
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
