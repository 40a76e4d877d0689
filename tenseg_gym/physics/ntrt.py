"""NASA NTRT structure files (``src/yamlbuilder``'s YAML), read unchanged into a Structure.

NTRT (the NASA Tensegrity Robotics Toolkit, C++ on Bullet) describes a structure by
``nodes``, ``pair_groups``, ``builders``, ``substructures`` and ``bond_groups``. This
module follows its reader, ``TensegrityModel.cpp``, rule by rule:

- Tags: a pair group key such as ``prism rod`` gives its pairs the tags ``prism`` and
  ``rod``; a node's tags are its name. A builder key is a tag search: it matches a pair
  (a node, for spheres) that has all its tags, minus the tags of the structure holding
  the pair (a child's name). Builders from every file go into one shared list, children's
  first, then the file's own, after NTRT's defaults (``rod``: tgRodInfo, ``string``:
  tgBasicActuatorInfo, ``box``, ``sphere``); the last added that matches wins, rigid
  builders (rods, boxes, spheres) before cables. A pair no builder matches is not built.
- ``substructures``: ``name`` or the series ``a/b/c``, each with ``path`` (relative to
  the file), ``rotation`` (``axis``, ``angle`` in degrees, ``reference``, default the
  child's centroid), ``scale`` (about the child's centroid), ``offset`` (times the index
  in the series) and ``translation``. Every child is built first, then every rotation,
  then per child scale, offset and translation, as NTRT does. An entry without ``path``
  transforms children made by another entry.
- ``bond_groups``: ``tag: {a/b/.../node_node: pairs}`` (or the two levels swapped) joins
  consecutive children; node paths may be dotted (``hip.inner_top``); such pairs also get
  the tags ``a``, ``b`` and ``a/b``. ``node_edge`` moves child b so that its nodes sit on
  the edges of a, removes the old edge and node-node cables and joins edge-node-edge.
- Text: NTRT reads with yaml-cpp, which accepts a tab after a key (``top:<TAB>[0, 10, 0]``;
  PyYAML refuses it) and reads a ``%`` at the start of a line as a directive that closes
  the document: yaml-cpp's ``LoadFile`` keeps the first document, so lines from there on
  are not read (their builders do not apply; the defaults do). Both are done here.

What maps to what in the node-mass model (units: the file's length unit times ``scale``
in m; masses in kg from densities in kg per file-unit cubed, as NTRT computes them):

- Rod (tgRodInfo): a stiff two-sided bar (kind ``bar``) at its geometric length, of
  stiffness ``rod_stiffness`` (default 100 times the stiffest cable, N/m) and a damping
  that gives its axial mode a damping ratio of 0.1 (or ``rod_damping``, N s/m); its mass
  density * pi r^2 * length is lumped half at each end. Box (tgBoxInfo): approximated like
  a rod, mass density * length * 2 width * 2 height (NTRT's half-extents).
- Rigid bodies that share a node (NTRT compounds them into one body, e.g. a tetrahedral
  vertebra: four rods from one centre) are kept rigid by stiff bars (group ``rigid``)
  between a frame of four of their nodes and from every other node to that frame; a
  cable between two nodes of one rigid body does nothing in NTRT and is dropped.
- Sphere (tgSphereInfo, on a node): its mass density * 4/3 pi r^3 goes to the node and r
  becomes the node's contact radius (``Structure.node_radius``).
- Cables (tgBasicActuatorInfo, tgBasicContactCableInfo, tgKinematicActuatorInfo,
  tgKinematicContactCableInfo): one-sided actuated cables with NTRT's ``stiffness`` and
  ``damping``; rest length L - pretension / stiffness at the file's geometry;
  ``max_tension`` and ``target_velocity`` kept as ``Member.max_tension`` / ``max_speed``
  (NTRT's defaults, 1000 and 100, when the file gives none). Every NTRT cable is an
  actuator, so every cable is ``actuated``.
- Coordinates: NTRT is y-up; positions are turned to z-up by (x, y, z) -> (x, -z, y) (a
  proper rotation) and multiplied by ``scale``; pretension, max_tension and
  target_velocity scale with it, stiffness and damping do not (kg/s^2 and kg/s do not
  depend on the length unit).
- Nodes are identified by position, as NTRT's connectors are: coincident nodes become one.

What is lost: a rod is two point masses joined by a spring, not a rigid body: its inertia
about its own axis and the inertia of its mass spread along its length (m L^2 / 12 about
the centre, versus m L^2 / 4 for the two end masses) are not the same; rod radius enters
only the mass (no collision shape; the contact radius of a rod end is 0 unless a sphere
sits there); friction, rolling friction and restitution of rods, boxes and spheres are
not used (ground contact is not part of this import); a box's width and height only set
its mass; contact cables do not wrap around rods; kinematic actuators' motor radius,
friction and inertia, ``history``, ``min_actual_length``, ``min_rest_length``,
``rotation`` and the move-to-edge flags are read and ignored. A body of density 0 (fixed
in Bullet) cannot be represented and is refused, as is a cable end on no rigid body
(NTRT warns and then crashes on it).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .structure import Member, Structure, StructureError

ROOT_KEYS = ("nodes", "pair_groups", "builders", "substructures", "bond_groups")
_CHILD_KEYS = ("path", "rotation", "translation", "scale", "offset")
# NTRT's defaults (TensegrityModel.h)
_ROD = {"radius": 0.5, "density": 1.0, "friction": 1.0, "roll_friction": 0.0, "restitution": 0.2}
_BOX = {
    "width": 1.0,
    "height": 1.0,
    "density": 1.0,
    "friction": 1.0,
    "roll_friction": 0.0,
    "restitution": 0.2,
}
_SPHERE = dict(_ROD)
_CABLE = {
    "stiffness": 1000.0,
    "damping": 10.0,
    "pretension": 0.0,
    "history": 0.0,
    "max_tension": 1000.0,
    "target_velocity": 100.0,
    "min_actual_length": 0.1,
    "min_rest_length": 0.1,
    "rotation": 0.0,
}
_CABLE_FLAGS = {"moveCablePointAToEdge", "moveCablePointBToEdge"}
_KINEMATIC = {
    **_CABLE,
    "radius": 1.0,
    "motor_friction": 0.0,
    "motor_inertia": 1.0,
    "back_drivable": 0.0,
}
_CLASSES: dict[str, tuple[str, dict]] = {
    "tgRodInfo": ("rod", _ROD),
    "tgBoxInfo": ("box", _BOX),
    "tgSphereInfo": ("sphere", _SPHERE),
    "tgBasicActuatorInfo": ("cable", _CABLE),
    "tgBasicContactCableInfo": ("cable", _CABLE),
    "tgKinematicActuatorInfo": ("cable", _KINEMATIC),
    "tgKinematicContactCableInfo": ("cable", _KINEMATIC),
}
ROD_STIFFNESS_RATIO = 100.0
ROD_DAMPING_RATIO = 0.1
_Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


# ------------------------------------------------------------------ the text
def yaml_cpp_text(text: str) -> str:
    """The part of ``text`` that yaml-cpp reads, in a form PyYAML accepts.

    A tab after other characters on a line becomes a space (yaml-cpp takes it as a
    separator); a line starting with ``%`` after the first content line ends the text
    (yaml-cpp reads it as a directive that closes the first, and only loaded, document).
    """
    out = []
    seen_content = False
    for line in text.split("\n"):
        if line.startswith("%"):
            if seen_content:
                break
            continue  # a directive before the document: yaml-cpp skips unknown ones
        stripped = line.lstrip(" \t")
        if stripped and not stripped.startswith("#"):
            seen_content = True
        indent = line[: len(line) - len(stripped)]
        out.append(indent + stripped.replace("\t", " "))
    return "\n".join(out)


def looks_like_ntrt(data: Any) -> bool:
    """True for a parsed mapping whose keys are NTRT's and that has no ``dim``."""
    return isinstance(data, dict) and bool(data) and {str(k) for k in data} <= set(ROOT_KEYS)


# ------------------------------------------------------------------ the tree
_DECLARED = iter(range(2**62))  # declaration order of nodes (the Structure's node order)


@dataclass(eq=False)
class _Node:
    name: str  # dotted path from the top structure
    tags: frozenset[str]
    pos: np.ndarray  # (3,) in the file's frame and unit
    order: int = field(default_factory=lambda: next(_DECLARED))


@dataclass(eq=False)
class _Pair:
    a: _Node
    b: _Node
    tags: frozenset[str]
    label: str  # the pair group or bond tag string


@dataclass(eq=False)
class _Tree:
    name: str
    tags: frozenset[str]
    file: str
    nodes: list[_Node] = field(default_factory=list)
    pairs: list[_Pair] = field(default_factory=list)
    children: list[_Tree] = field(default_factory=list)

    def walk(self):
        """This structure and its descendants, breadth first (NTRT's search order)."""
        queue = [self]
        while queue:
            tree = queue.pop(0)
            yield tree
            queue.extend(tree.children)

    def all_nodes(self) -> list[_Node]:
        return [node for tree in self.walk() for node in tree.nodes]

    def centroid(self) -> np.ndarray:
        nodes = self.all_nodes()
        if not nodes:
            raise StructureError(f"{self.file}: substructure '{self.name}' has no nodes")
        return np.mean([n.pos for n in nodes], axis=0)

    def transform(self, matrix: np.ndarray, about: np.ndarray, shift: np.ndarray) -> None:
        for node in self.all_nodes():
            node.pos = about + matrix @ (node.pos - about) + shift

    def find_node(self, tags: str) -> _Node:
        wanted = _tags(tags)
        for tree in self.walk():
            for node in tree.nodes:
                if wanted <= node.tags:
                    return node
        raise StructureError(f"{self.file}: node not found: '{tags}'")

    def find_child(self, tags: str) -> _Tree:
        wanted = _tags(tags)
        for tree in list(self.walk())[1:]:
            if wanted <= tree.tags:
                return tree
        raise StructureError(f"{self.file}: child structure not found: '{tags}'")

    def get_node(self, path: str) -> _Node:
        parts = path.split(".")
        tree = self
        for part in parts[:-1]:
            tree = tree.find_child(part)
        return tree.find_node(parts[-1])

    def find_pair(self, a: _Node, b: _Node) -> tuple[_Tree, _Pair] | None:
        for tree in self.walk():
            for pair in tree.pairs:
                if {id(pair.a), id(pair.b)} == {id(a), id(b)} or _same_ends(pair, a, b):
                    return tree, pair
        return None

    def remove_pair(self, pair: _Pair) -> None:
        for tree in self.walk():
            tree.pairs = [p for p in tree.pairs if not _same_ends(p, pair.a, pair.b)]


def _same_ends(pair: _Pair, a: _Node, b: _Node) -> bool:
    p, q = pair.a.pos, pair.b.pos
    return (np.array_equal(p, a.pos) and np.array_equal(q, b.pos)) or (
        np.array_equal(p, b.pos) and np.array_equal(q, a.pos)
    )


def _tags(text: str) -> frozenset[str]:
    return frozenset(text.split())


@dataclass
class _Builder:
    tags: frozenset[str]
    key: str
    cls: str
    kind: str  # rod | box | sphere | cable
    params: dict
    file: str

    @property
    def rigid(self) -> bool:
        return self.kind != "cable"


def _defaults() -> list[_Builder]:
    return [
        _Builder(_tags(key), key, cls, _CLASSES[cls][0], dict(_CLASSES[cls][1]), "NTRT defaults")
        for key, cls in (
            ("rod", "tgRodInfo"),
            ("string", "tgBasicActuatorInfo"),
            ("box", "tgBoxInfo"),
            ("sphere", "tgSphereInfo"),
        )
    ]


# ------------------------------------------------------------------ reading
Reader = Callable[[Path], Any]


class _Reader:
    """Builds the NTRT structure tree of one top-level file (and its substructures)."""

    def __init__(self, read: Reader) -> None:
        self.read = read
        self.builders = _defaults()
        self.depth = 0

    def build(self, tree: _Tree, path: Path, prefix: str) -> None:
        where = str(path)
        self.depth += 1
        if self.depth > 32:
            raise StructureError(f"{where}: substructures nested more than 32 deep (a cycle?)")
        data = self.read(path)
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise StructureError(f"{where}: an NTRT file must hold a mapping, got {data!r}")
        for key in data:
            if str(key) not in ROOT_KEYS:
                raise StructureError(
                    f"{where}: contains invalid key: {key} (NTRT allows {list(ROOT_KEYS)})"
                )
        self.add_children(tree, path, prefix, data.get("substructures"))
        self.add_builders(where, data.get("builders"))
        for name, xyz in _mapping(data.get("nodes"), where, "nodes").items():
            name = str(name)
            full = f"{prefix}{name}"
            tree.nodes.append(_Node(full, _tags(name), _vector(xyz, where, f"node '{name}'")))
        for tags, pairs in _mapping(data.get("pair_groups"), where, "pair_groups").items():
            for pair in _pairs(pairs, where, f"pair group '{tags}'"):
                a, b = (self.node(tree, tree, end, where) for end in pair)
                self.add_pair(tree, a, b, str(tags), _tags(str(tags)), where)
        self.add_bonds(tree, where, data.get("bond_groups"))
        self.depth -= 1

    # --------------------------------------------------------------- pieces
    def node(self, tree: _Tree, within: _Tree, path: Any, where: str) -> _Node:
        try:
            return within.get_node(str(path))
        except StructureError:
            scope = f" in child '{within.name}'" if within is not tree else ""
            raise StructureError(f"{where}: node not found{scope}: '{path}'") from None

    def add_pair(self, tree, a: _Node, b: _Node, label: str, tags, where: str) -> None:
        for pair in tree.pairs:  # NTRT's tgPair == is ordered: b-a may follow a-b
            if np.array_equal(pair.a.pos, a.pos) and np.array_equal(pair.b.pos, b.pos):
                raise StructureError(
                    f"{where}: a pair matching {a.name}-{b.name} already exists in this "
                    "structure (NTRT refuses it too)"
                )
        tree.pairs.append(_Pair(a, b, frozenset(tags), label))

    def add_builders(self, where: str, builders: Any) -> None:
        for key, spec in _mapping(builders, where, "builders").items():
            key = str(key)
            if not isinstance(spec, dict) or "class" not in spec:
                raise StructureError(f"{where}: builder class not supplied for tag: {key}")
            unknown = {str(k) for k in spec} - {"class", "parameters"}
            if unknown:
                raise StructureError(
                    f"{where}: builder '{key}': unknown keys {sorted(unknown)} "
                    "(NTRT reads class and parameters)"
                )
            cls = str(spec["class"])
            if cls not in _CLASSES:
                raise StructureError(
                    f"{where}: builder '{key}': unsupported builder class: {cls} "
                    f"(NTRT's yamlbuilder knows {sorted(_CLASSES)})"
                )
            kind, defaults = _CLASSES[cls]
            params = dict(defaults)
            for name, value in _mapping(spec.get("parameters"), where, f"builder '{key}'").items():
                name = str(name)
                if name in _CABLE_FLAGS and defaults is _CABLE:
                    continue  # booleans that only move cable ends onto rod surfaces
                if name not in defaults:
                    raise StructureError(
                        f"{where}: builder '{key}': unsupported {cls} parameter: {name}"
                    )
                unlimited = name in ("max_tension", "target_velocity") and value == math.inf
                params[name] = (
                    math.inf if unlimited else _number(value, where, f"builder '{key}': {name}")
                )
            self.builders.append(_Builder(_tags(key), key, cls, kind, params, where))

    def add_children(self, tree: _Tree, path: Path, prefix: str, children: Any) -> None:
        where = str(path)
        entries = []
        for combo, attributes in _mapping(children, where, "substructures").items():
            attributes = _mapping(attributes, where, f"substructure '{combo}'")
            for key in attributes:
                if str(key) not in _CHILD_KEYS:
                    raise StructureError(
                        f"{where}: substructure '{combo}' contains invalid key: {key} "
                        f"(NTRT allows {list(_CHILD_KEYS)})"
                    )
            entries.append((str(combo).split("/"), attributes))
        for names, attributes in entries:  # 1. every child
            if attributes.get("path") is None:
                continue
            child_path = Path(str(attributes["path"]))
            if not child_path.is_absolute():
                child_path = path.parent / child_path
            if not child_path.is_file():
                raise StructureError(
                    f"{where}: substructure '{'/'.join(names)}': no such file {child_path}"
                )
            for name in names:
                child = _Tree(name, _tags(name), str(child_path))
                self.build(child, child_path, f"{prefix}{name}.")
                tree.children.append(child)
        for names, attributes in entries:  # 2. every rotation
            rotation = attributes.get("rotation")
            if rotation is None:
                continue
            rotation = _mapping(rotation, where, "rotation")
            if "axis" not in rotation or "angle" not in rotation:
                continue  # NTRT applies a rotation only with both
            axis = _vector(rotation["axis"], where, "rotation axis")
            angle = math.radians(_number(rotation["angle"], where, "rotation angle"))
            matrix = _rotation(axis, angle, where)
            for name in names:
                child = self.child(tree, name, where)
                reference = rotation.get("reference")
                about = (
                    child.centroid()
                    if reference is None
                    else _vector(reference, where, "rotation reference")
                )
                child.transform(matrix, about, np.zeros(3))
        for names, attributes in entries:  # 3. scale, offset, translation per child
            for index, name in enumerate(names):
                child = self.child(tree, name, where)
                if attributes.get("scale") is not None:
                    factor = _number(attributes["scale"], where, "scale")
                    if factor <= 0:
                        raise StructureError(f"{where}: scale must be > 0, got {factor}")
                    child.transform(factor * np.eye(3), child.centroid(), np.zeros(3))
                shift = np.zeros(3)
                if attributes.get("offset") is not None:
                    shift += index * _vector(attributes["offset"], where, "offset")
                if attributes.get("translation") is not None:
                    shift += _vector(attributes["translation"], where, "translation")
                child.transform(np.eye(3), np.zeros(3), shift)

    def child(self, tree: _Tree, name: str, where: str) -> _Tree:
        try:
            return tree.find_child(name)
        except StructureError:
            raise StructureError(f"{where}: child structure not found: '{name}'") from None

    def add_bonds(self, tree: _Tree, where: str, bond_groups: Any) -> None:
        for first, content in _mapping(bond_groups, where, "bond_groups").items():
            first = str(first)
            for second, pairs in _mapping(content, where, f"bond group '{first}'").items():
                second = str(second)
                if ("/" in first) == ("/" in second):
                    raise StructureError(
                        f"{where}: bond group '{first}': invalid nesting of "
                        f"{'bonds' if '/' in first else 'tags'}: {second}"
                    )
                bonds, tags = (first, second) if "/" in first else (second, first)
                if pairs is None:
                    continue
                *names, bond_type = bonds.split("/")
                if len(names) < 2:
                    raise StructureError(
                        f"{where}: bond '{bonds}': a bond group must name 2 or more structures "
                        "and a bond type"
                    )
                for one, two in zip(names[:-1], names[1:], strict=True):
                    if bond_type == "node_node":
                        self.node_node(tree, where, tags, pairs, one, two)
                    elif bond_type == "node_edge":
                        self.node_edge(tree, where, tags, pairs, one, two)
                    else:
                        raise StructureError(
                            f"{where}: bond '{bonds}': unsupported bond type: {bond_type} "
                            "(NTRT knows node_node and node_edge)"
                        )

    def node_node(self, tree, where, tags, pairs, one: str, two: str) -> None:
        first, second = self.child(tree, one, where), self.child(tree, two, where)
        label = f"{tags}"
        all_tags = _tags(f"{tags} {one} {two} {one}/{two}")
        for pair in _pairs(pairs, where, f"bond '{one}/{two}'"):
            a = self.node(tree, first, pair[0], where)
            b = self.node(tree, second, pair[1], where)
            self.add_pair(tree, a, b, label, all_tags, where)

    def node_edge(self, tree, where, tags, pairs, one: str, two: str) -> None:
        pairs = _pairs(pairs, where, f"node_edge bond '{one}/{two}'")
        if len(pairs) < 3:
            raise StructureError(
                f"{where}: node_edge bonds must specify at least 3 node_edge pairs "
                f"('{one}/{two}' has {len(pairs)})"
            )
        first, second = self.child(tree, one, where), self.child(tree, two, where)
        refs1: list[np.ndarray] = []
        refs2: list[np.ndarray] = []
        ligands: list[_Node] = []
        receptors: list[tuple[_Node, _Node]] = []
        for end1, end2 in pairs:
            end1, end2 = str(end1), str(end2)
            if ("/" in end1) == ("/" in end2):
                raise StructureError(f"{where}: invalid node_edge bond: {end1}, {end2}")
            for child, end, refs in ((first, end1, refs1), (second, end2, refs2)):
                if "/" in end:
                    p, q = end.split("/", 1)
                    a, b = self.node(tree, child, p, where), self.node(tree, child, q, where)
                    receptors.append((a, b))
                    refs.append((a.pos + b.pos) / 2)
                else:
                    node = self.node(tree, child, end, where)
                    ligands.append(node)
                    refs.append(node.pos.copy())
        _rotate_and_translate(second, refs1, refs2)
        for k, ligand in enumerate(ligands):
            a, b = receptors[k]
            self.remove(tree, first, second, a, b, edge=True, where=where)
            for other in ligands:
                self.remove(tree, first, second, ligand, other, edge=False, where=where)
            self.add_pair(tree, a, ligand, tags, _tags(tags), where)
            self.add_pair(tree, ligand, b, tags, _tags(tags), where)

    def remove(self, tree, first, second, a, b, edge: bool, where: str) -> None:
        for child in (first, second):
            found = child.find_pair(a, b)
            if found is None:
                continue
            _, pair = found
            if any(bd.rigid and bd.tags <= pair.tags for bd in self.builders):
                if edge:
                    raise StructureError(f"{where}: edges in node_edge bonds cannot be rods")
                continue
            child.remove_pair(pair)


def _rotate_and_translate(second: _Tree, refs1: list, refs2: list) -> None:
    """NTRT's TensegrityModel::rotateAndTranslate (node_edge bonds), step by step."""
    c1 = np.mean(refs1, axis=0)
    c2 = np.mean(refs2, axis=0)
    n1 = _unit(np.cross(refs1[1] - refs1[0], refs1[2] - refs1[0]))
    n2 = _unit(np.cross(refs2[1] - refs2[0], refs2[2] - refs2[0]))
    fallback = _unit(refs2[1] - refs2[0])
    align = _between(n2, n1, fallback)
    second.transform(align, c2, np.zeros(3))
    ref0 = c2 + align @ (refs2[0] - c2)
    second.transform(np.eye(3), np.zeros(3), c1 - c2)
    ref0 = ref0 + (c1 - c2)
    second.transform(_between(ref0 - c1, refs1[0] - c1, n1), c1, np.zeros(3))


def _unit(v: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(v)
    return v / norm if norm > 0 else v


def _rotation(axis: np.ndarray, angle: float, where: str = "") -> np.ndarray:
    """Rotation matrix about ``axis`` by ``angle`` rad (Rodrigues)."""
    norm = np.linalg.norm(axis)
    if norm == 0:
        raise StructureError(f"{where}: rotation axis must not be zero")
    k = axis / norm
    cross = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * cross + (1 - math.cos(angle)) * cross @ cross


def _between(a: np.ndarray, b: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """tgUtil::getQuaternionBetween(a, b, fallback) as a matrix."""
    a, b = _unit(a), _unit(b)
    if np.allclose(a, b, atol=1e-12):
        return np.eye(3)
    if np.allclose(a, -b, atol=1e-12):
        if np.any(fallback != 0):
            return _rotation(fallback, math.pi)
        if a[0] == 0.0:
            return _rotation(np.array([1.0, 0.0, 0.0]), math.pi)
        other = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        return _rotation(np.cross(a, a + other), math.pi)
    return _rotation(np.cross(a, b), math.acos(float(np.clip(a @ b, -1.0, 1.0))))


# ------------------------------------------------------------------ values
def _mapping(value: Any, where: str, what: str) -> dict:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise StructureError(f"{where}: {what} must be a mapping, got {value!r}")
    return value


def _number(value: Any, where: str, what: str) -> float:
    if isinstance(value, str):
        try:
            value = float(value)
        except ValueError:
            pass
    if isinstance(value, bool):
        value = float(value)  # yaml-cpp's as<double> reads true/false as 1/0
    if not isinstance(value, int | float) or not math.isfinite(value):
        raise StructureError(f"{where}: {what} must be a finite number, got {value!r}")
    return float(value)


def _vector(value: Any, where: str, what: str) -> np.ndarray:
    if not isinstance(value, list | tuple) or len(value) < 3:
        raise StructureError(f"{where}: {what} needs [x, y, z], got {value!r}")
    return np.array([_number(c, where, what) for c in value[:3]])


def _pairs(value: Any, where: str, what: str) -> list:
    if value is None:
        return []
    if not isinstance(value, list) or any(
        not isinstance(p, list | tuple) or len(p) < 2 for p in value
    ):
        raise StructureError(f"{where}: {what} must be a list of [node, node] pairs")
    return [(p[0], p[1]) for p in value]


# ------------------------------------------------------------------ the model
def load_ntrt(
    path: str | Path,
    read: Reader,
    scale: float = 1.0,
    rod_stiffness: float | None = None,
    rod_damping: float | None = None,
    name: str | None = None,
) -> Structure:
    """Structure of the NTRT file ``path`` (see the module docstring for the mapping).

    read: ``read(path) -> parsed YAML`` of one file (the caller's strict YAML reader,
        given the text after :func:`yaml_cpp_text`).
    scale: metres per file length unit (e.g. 0.1 for NTRT's decimetre worlds).
    rod_stiffness: N/m of every rod and rigid-body bar; default 100 x the stiffest cable.
    rod_damping: N s/m of those bars; default a damping ratio of 0.1 per bar.
    Every error is a :class:`StructureError` naming the file and the feature.
    """
    path = Path(path)
    where = str(path)
    if not (isinstance(scale, int | float) and math.isfinite(scale) and scale > 0):
        raise StructureError(f"{where}: scale must be a finite number > 0, got {scale!r}")
    reader = _Reader(read)
    top = _Tree("", frozenset(), where)
    reader.build(top, path, "")
    return _assemble(top, reader.builders, where, scale, rod_stiffness, rod_damping, name)


def _bracing(r: np.ndarray, nodes: list[int]) -> list[tuple[int, int]]:
    """Bars that make the nodes of one rigid body rigid: all pairs of a frame of up to 4
    nodes spanning the body (the first node, the farthest from it, the farthest from that
    line, the farthest from that plane), then every other node to the 4 frame nodes (3
    determine it; 4 keep it stiff when 3 are nearly collinear with it). 4N - 10 bars for
    N >= 4 nodes instead of N (N - 1) / 2. A body whose nodes are all collinear (or, with
    more than 3 nodes, coplanar) keeps its out-of-line (out-of-plane) flex, as any bar
    frame of such points does."""
    if len(nodes) < 2:
        return []
    p = r[nodes]
    frame = [0]
    frame.append(int(np.argmax(np.linalg.norm(p - p[0], axis=1))))
    axis = _unit(p[frame[1]] - p[0])
    off_line = (p - p[0]) - np.outer((p - p[0]) @ axis, axis)
    size = max(float(np.linalg.norm(p[frame[1]] - p[0])), 1e-300)
    if len(nodes) > 2 and np.linalg.norm(off_line, axis=1).max() > 1e-9 * size:
        frame.append(int(np.argmax(np.linalg.norm(off_line, axis=1))))
        normal = _unit(np.cross(p[frame[1]] - p[0], p[frame[2]] - p[0]))
        height = np.abs((p - p[0]) @ normal)
        if len(nodes) > 3 and height.max() > 1e-9 * size:
            frame.append(int(np.argmax(height)))
    pairs = {(min(a, b), max(a, b)) for a in frame for b in frame if a != b}
    for k in range(len(nodes)):
        if k not in frame:
            pairs.update((min(k, f), max(k, f)) for f in frame)
    return [(nodes[a], nodes[b]) for a, b in sorted(pairs)]


def _match(builders: list[_Builder], tags: frozenset[str], owner: frozenset[str], rigid: bool):
    for builder in reversed(builders):
        if builder.rigid == rigid and (builder.tags - owner) <= tags:
            return builder
    return None


def _assemble(top, builders, where, scale, rod_stiffness, rod_damping, name) -> Structure:
    rigids: list[tuple[_Pair, _Builder]] = []
    cables: list[tuple[_Pair, _Builder]] = []
    spheres: list[tuple[_Node, _Builder]] = []
    sphere_builders = [b for b in builders if b.kind == "sphere"]
    pair_builders = [b for b in builders if b.kind != "sphere"]
    for tree in top.walk():
        for node in tree.nodes:
            builder = _match(sphere_builders, node.tags, tree.tags, rigid=True)
            if builder is not None:
                spheres.append((node, builder))
        for pair in tree.pairs:
            builder = _match(pair_builders, pair.tags, tree.tags, rigid=True)
            if builder is not None:
                rigids.append((pair, builder))
                continue
            builder = _match(builders, pair.tags, tree.tags, rigid=False)
            if builder is not None:
                cables.append((pair, builder))
    if not rigids and not spheres:
        tags = sorted({" ".join(sorted(p.tags)) for t in top.walk() for p in t.pairs})
        raise StructureError(
            f"{where}: no rod, box or sphere is built: no rigid builder matches the pair tags "
            f"{tags} (a structure needs rigid bodies to carry mass)"
        )
    # nodes by position, in the order the files declare them
    used: list[_Node] = [n for p, _ in rigids for n in (p.a, p.b)]
    used += [n for n, _ in spheres] + [n for p, _ in cables for n in (p.a, p.b)]
    used = sorted({id(n): n for n in used}.values(), key=lambda n: n.order)
    positions: list[np.ndarray] = []
    names: list[str] = []
    index_of: dict[int, int] = {}
    extent = max(float(np.ptp([n.pos for n in used], axis=0).max()), 1e-300)
    for node in used:
        if id(node) in index_of:
            continue
        for k, pos in enumerate(positions):
            if np.linalg.norm(pos - node.pos) <= 1e-9 * extent:
                index_of[id(node)] = k
                break
        else:
            index_of[id(node)] = len(positions)
            positions.append(node.pos)
            names.append(node.name)
    n = len(positions)
    mass = np.zeros(n)
    radius = np.zeros(n)
    parent = list(range(n))  # rigid bodies that share a node: one compound

    def find(k: int) -> int:
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    bars: list[tuple[int, int, str]] = []
    has_rigid = np.zeros(n, dtype=bool)
    for pair, builder in rigids:
        i, j = index_of[id(pair.a)], index_of[id(pair.b)]
        length = float(np.linalg.norm(pair.a.pos - pair.b.pos))
        if i == j:
            raise StructureError(
                f"{where}: {builder.cls} '{pair.label}' {pair.a.name}-{pair.b.name} has zero length"
            )
        p = builder.params
        if builder.kind == "rod":
            body = p["density"] * math.pi * p["radius"] ** 2 * length
        else:  # box: NTRT's width and height are half-extents
            body = p["density"] * length * (2 * p["width"]) * (2 * p["height"])
        if not body > 0:
            raise StructureError(
                f"{where}: {builder.cls} '{builder.key}' (builder in {builder.file}) has zero "
                f"mass (density {p['density']}): a fixed body in NTRT, which this node-mass "
                "model cannot hold"
            )
        mass[i] += body / 2
        mass[j] += body / 2
        has_rigid[[i, j]] = True
        parent[find(i)] = find(j)
        bars.append((i, j, pair.label))
    for node, builder in spheres:
        k = index_of[id(node)]
        p = builder.params
        body = p["density"] * 4.0 / 3.0 * math.pi * p["radius"] ** 3
        if not body > 0:
            raise StructureError(
                f"{where}: tgSphereInfo '{builder.key}' at node '{node.name}' has zero "
                "mass: a fixed body in NTRT, which this node-mass model cannot hold"
            )
        mass[k] += body
        radius[k] = max(radius[k], p["radius"] * scale)
        has_rigid[k] = True
    members_cables = []
    for pair, builder in cables:
        i, j = index_of[id(pair.a)], index_of[id(pair.b)]
        for end, k in ((pair.a, i), (pair.b, j)):
            if not has_rigid[k]:
                raise StructureError(
                    f"{where}: cable '{pair.label}' {pair.a.name}-{pair.b.name}: node "
                    f"'{end.name}' is on no rod, box or sphere (NTRT finds no rigid body to "
                    "attach it to and crashes)"
                )
        if i == j or find(i) == find(j):
            continue  # inside one rigid body: no effect in NTRT
        members_cables.append((i, j, pair, builder))
    stiffest = max((b.params["stiffness"] for _, _, _, b in members_cables), default=1000.0)
    k_bar = ROD_STIFFNESS_RATIO * stiffest if rod_stiffness is None else float(rod_stiffness)
    r = np.array(positions) @ _Y_UP_TO_Z_UP.T * scale
    members: list[Member] = []
    seen: dict[tuple[int, int], int] = {}

    def bar(i: int, j: int, group: str) -> None:
        key = (min(i, j), max(i, j))
        if key in seen:
            return
        reduced = mass[i] * mass[j] / (mass[i] + mass[j])
        gamma = (
            2 * ROD_DAMPING_RATIO * math.sqrt(k_bar * reduced)
            if rod_damping is None
            else float(rod_damping)
        )
        seen[key] = len(members)
        members.append(
            Member(i, j, "bar", k_bar, float(np.linalg.norm(r[j] - r[i])), gamma, group=group)
        )

    for i, j, label in bars:
        bar(i, j, label)
    compounds: dict[int, list[int]] = {}
    for k in range(n):
        if has_rigid[k]:
            compounds.setdefault(find(k), []).append(k)
    for nodes in compounds.values():
        for a, b in _bracing(r, nodes):
            bar(a, b, "rigid")
    cable_members: dict[str, list[Member]] = {}
    for i, j, pair, builder in members_cables:
        p = builder.params
        key = (min(i, j), max(i, j))
        where_cable = (
            f"{where}: cable '{pair.label}' {pair.a.name}-{pair.b.name} (builder "
            f"'{builder.key}' in {builder.file})"
        )
        if key in seen:
            raise StructureError(
                f"{where_cable}: a second member on the same two nodes (NTRT would build two "
                "parallel cables; this model holds one member per node pair)"
            )
        length = float(np.linalg.norm(r[j] - r[i]))
        rest = length - p["pretension"] * scale / p["stiffness"]
        if p["stiffness"] <= 0 or p["damping"] < 0:
            raise StructureError(f"{where_cable}: stiffness must be > 0 and damping >= 0")
        if rest <= 0:
            raise StructureError(
                f"{where_cable}: pretension {p['pretension']} shortens the rest length past "
                "zero (NTRT: 'Pretension causes string to shorten past rest length!')"
            )
        for limit in ("max_tension", "target_velocity"):
            if p[limit] <= 0:
                raise StructureError(f"{where_cable}: {limit} must be > 0, got {p[limit]}")
        seen[key] = -1
        cable_members.setdefault(pair.label, []).append(
            Member(
                i,
                j,
                "cable",
                p["stiffness"],
                rest,
                p["damping"],
                actuated=True,
                group=pair.label,
                max_tension=p["max_tension"] * scale,
                max_speed=p["target_velocity"] * scale,
            )
        )
    for group in cable_members.values():  # groups contiguous, in order of first use
        members.extend(group)
    label = name or re.sub(r"\W+", "-", Path(where).stem).strip("-") or "ntrt"
    try:
        return Structure(
            dim=3,
            nodes=r,
            node_names=tuple(names),
            masses=mass,
            members=tuple(members),
            name=label,
            defaults={"damping": "axial", "pairs": "members"},
            node_radius=radius,
        )
    except StructureError as exc:
        raise StructureError(f"{where}: {exc}") from None
