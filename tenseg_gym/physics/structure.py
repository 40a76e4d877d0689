"""Tensegrity structures: nodes with masses joined by cables, bars and springs.

A :class:`Structure` is an immutable description of a tensegrity: node positions
(the reference configuration, metres), node masses (kg) and members. Everything is
validated on construction, and errors name the structure, the member and the field.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

MemberKind = Literal["cable", "bar", "spring"]
MEMBER_KINDS: tuple[str, ...] = ("cable", "bar", "spring")


class StructureError(ValueError):
    """A structure (or its file) is malformed; the message names what is wrong."""


@dataclass(frozen=True)
class Member:
    """One elastic member between nodes ``i`` and ``j`` (0-based indices).

    Attributes:
        i, j: node indices, ``i != j``.
        kind: ``"cable"`` is one-sided (no force while shorter than its rest length);
            ``"bar"`` and ``"spring"`` are two-sided.
        stiffness: axial stiffness mu, N/m, > 0.
        rest_length: rest length rho, m, > 0.
        damping: damping coefficient gamma, N s/m, >= 0.
        actuated: whether the rest length is a control input.
        group: the name of the group the member came from (informative only).
        max_tension: actuator limit, N, > 0 (default inf: none). NTRT's ``max_tension``:
            the motor lengthens the rest length rather than pull harder. Kept as data for
            controllers and exports; the dynamics do not apply it.
        max_speed: actuator limit on the rest-length rate, m/s, > 0 (default inf: none).
            NTRT's ``target_velocity``. Kept as data like ``max_tension``.
    """

    i: int
    j: int
    kind: MemberKind
    stiffness: float
    rest_length: float
    damping: float = 0.0
    actuated: bool = False
    group: str = ""
    max_tension: float = math.inf
    max_speed: float = math.inf

    @property
    def one_sided(self) -> bool:
        """True for cables: they push nothing when slack."""
        return self.kind == "cable"


@dataclass(frozen=True)
class Structure:
    """A tensegrity structure.

    Attributes:
        dim: 2 (planar) or 3.
        nodes: (n, dim) reference node positions in metres (read-only array).
        node_names: n unique names.
        masses: (n,) node masses in kg, > 0.
        members: tuple of :class:`Member`.
        name: a label used in error messages and plots.
        defaults: model options the structure recommends, e.g. ``{"damping": "vector"}``.
        node_radius: (n,) contact radius of each node in metres, >= 0 (the end caps that
            touch the ground; 0, the default, is a point). Only ground contact uses it.

    ``dataclasses.replace`` works on it (validation runs again) and on its members.
    """

    dim: int
    nodes: np.ndarray
    node_names: tuple[str, ...]
    masses: np.ndarray
    members: tuple[Member, ...]
    name: str = "structure"
    defaults: dict = field(default_factory=dict, compare=False)
    node_radius: np.ndarray | None = None

    def __post_init__(self) -> None:
        where = f"structure '{self.name}'"
        dim_ok = isinstance(self.dim, int | np.integer) and not isinstance(self.dim, bool)
        if not dim_ok or self.dim not in (2, 3):
            raise StructureError(f"{where}: dim must be 2 or 3 (an integer), got {self.dim!r}")
        try:
            nodes = np.array(self.nodes, dtype=float)
        except (TypeError, ValueError) as exc:
            raise StructureError(f"{where}: nodes are not numeric: {exc}") from None
        if nodes.ndim != 2 or nodes.shape[1] != self.dim:
            raise StructureError(
                f"{where}: nodes must have shape (n, {self.dim}), got {nodes.shape}"
            )
        n = nodes.shape[0]
        if n < 2:
            raise StructureError(f"{where}: needs at least 2 nodes, got {n}")
        names = tuple(str(s) for s in self.node_names)
        if len(names) != n:
            raise StructureError(f"{where}: {len(names)} node names for {n} nodes")
        if len(set(names)) != n:
            dup = sorted({s for s in names if names.count(s) > 1})
            raise StructureError(f"{where}: duplicate node names {dup}")
        for k in range(n):
            if not np.all(np.isfinite(nodes[k])):
                raise StructureError(
                    f"{where}: node '{names[k]}' position must be finite, got {nodes[k].tolist()}"
                )
        masses = np.array(self.masses, dtype=float).reshape(-1)
        if masses.shape != (n,):
            raise StructureError(f"{where}: masses must have shape ({n},), got {masses.shape}")
        for k in range(n):
            if not math.isfinite(masses[k]) or masses[k] <= 0:
                raise StructureError(
                    f"{where}: node '{names[k]}' mass must be finite and > 0 kg, got {masses[k]}"
                )
        radius = np.zeros(n) if self.node_radius is None else self.node_radius
        try:
            radius = np.array(radius, dtype=float).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise StructureError(f"{where}: node_radius is not numeric: {exc}") from None
        if radius.shape == (1,):
            radius = np.full(n, radius[0])
        if radius.shape != (n,):
            raise StructureError(
                f"{where}: node_radius must be a number or have shape ({n},), got {radius.shape}"
            )
        for k in range(n):
            if not math.isfinite(radius[k]) or radius[k] < 0:
                raise StructureError(
                    f"{where}: node '{names[k]}' radius must be finite and >= 0 m, got {radius[k]}"
                )
        members = tuple(self.members)
        if not members:
            raise StructureError(f"{where}: has no members")
        seen: dict[tuple[int, int], int] = {}
        for index, member in enumerate(members):
            _validate_member(member, index, n, names, nodes, where)
            key = (min(member.i, member.j), max(member.i, member.j))
            if key in seen:
                raise StructureError(
                    f"{where}: {_member_label(member, index, names)} duplicates member "
                    f"{seen[key]} (same node pair)"
                )
            seen[key] = index
        nodes.setflags(write=False)
        masses.setflags(write=False)
        radius.setflags(write=False)
        object.__setattr__(self, "node_radius", radius)
        object.__setattr__(self, "nodes", nodes)
        object.__setattr__(self, "node_names", names)
        object.__setattr__(self, "masses", masses)
        object.__setattr__(self, "members", members)
        object.__setattr__(self, "defaults", dict(self.defaults))
        _check_connected(self, where)

    # ------------------------------------------------------------------ views
    @property
    def n_nodes(self) -> int:
        return self.nodes.shape[0]

    @property
    def n_members(self) -> int:
        return len(self.members)

    @property
    def actuated_indices(self) -> np.ndarray:
        """(k,) indices of the actuated members, in member order."""
        return np.array([k for k, m in enumerate(self.members) if m.actuated], dtype=np.int64)

    def member_array(self, attribute: str) -> np.ndarray:
        """(m,) array of one member attribute, e.g. ``"stiffness"``."""
        return np.array([getattr(m, attribute) for m in self.members])

    def member_lengths(self, r: np.ndarray | None = None) -> np.ndarray:
        """(m,) member lengths in metres at node positions r (n, dim), default the nodes."""
        r = self.nodes if r is None else np.asarray(r, dtype=float)
        i = self.member_array("i")
        j = self.member_array("j")
        return np.linalg.norm(r[j] - r[i], axis=1)

    def member_label(self, index: int) -> str:
        """``member k (a-b, group 'g')``: how error messages name member ``index``."""
        return _member_label(self.members[index], index, self.node_names)

    def with_members(self, **changes) -> Structure:
        """A copy with every member changed by ``dataclasses.replace(member, **changes)``."""
        members = tuple(dataclasses.replace(m, **changes) for m in self.members)
        return dataclasses.replace(self, members=members)

    def __hash__(self) -> int:  # by value, consistent with __eq__
        return hash(
            (
                self.dim,
                self.node_names,
                self.members,
                self.nodes.tobytes(),
                self.masses.tobytes(),
                self.node_radius.tobytes(),
            )
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Structure):
            return NotImplemented
        return (
            self.dim == other.dim
            and self.node_names == other.node_names
            and self.members == other.members
            and np.array_equal(self.nodes, other.nodes)
            and np.array_equal(self.masses, other.masses)
            and np.array_equal(self.node_radius, other.node_radius)
        )


def _member_label(member: Member, index: int, names: tuple[str, ...]) -> str:
    def node(k: object) -> str:
        return names[k] if isinstance(k, int | np.integer) and 0 <= k < len(names) else f"#{k}"

    group = f", group '{member.group}'" if member.group else ""
    return f"member {index} ({node(member.i)}-{node(member.j)}{group})"


def _validate_member(
    member: Member, index: int, n: int, names: tuple[str, ...], nodes: np.ndarray, where: str
) -> None:
    label = _member_label(member, index, names)
    for attr in ("i", "j"):
        k = getattr(member, attr)
        if not isinstance(k, int | np.integer) or not 0 <= k < n:
            raise StructureError(f"{where}: {label}: node index {attr}={k!r} is not in 0..{n - 1}")
    if member.i == member.j:
        raise StructureError(f"{where}: {label}: self-loop (both ends on one node)")
    if member.kind not in MEMBER_KINDS:
        raise StructureError(
            f"{where}: {label}: kind must be one of {MEMBER_KINDS}, got {member.kind!r}"
        )
    for attr, minimum, strict in (
        ("stiffness", 0.0, True),
        ("rest_length", 0.0, True),
        ("damping", 0.0, False),
    ):
        value = getattr(member, attr)
        if not isinstance(value, int | float | np.floating | np.integer) or isinstance(value, bool):
            raise StructureError(f"{where}: {label}: {attr} must be a number, got {value!r}")
        if not math.isfinite(value):
            raise StructureError(f"{where}: {label}: {attr} must be finite, got {value}")
        if (strict and value <= minimum) or (not strict and value < minimum):
            rule = "> 0" if strict else ">= 0"
            raise StructureError(f"{where}: {label}: {attr} must be {rule}, got {value}")
    for attr, unit in (("max_tension", "N"), ("max_speed", "m/s")):
        value = getattr(member, attr)
        if not isinstance(value, int | float | np.floating | np.integer) or isinstance(value, bool):
            raise StructureError(f"{where}: {label}: {attr} must be a number, got {value!r}")
        if not value > 0:  # inf (no limit) is allowed, NaN is not
            raise StructureError(f"{where}: {label}: {attr} must be > 0 {unit}, got {value}")
    if not isinstance(member.actuated, bool | np.bool_):
        raise StructureError(f"{where}: {label}: actuated must be true/false")
    if np.linalg.norm(nodes[member.j] - nodes[member.i]) <= 1e-12:
        raise StructureError(f"{where}: {label}: zero length (its nodes coincide)")


def _check_connected(structure: Structure, where: str) -> None:
    """rank D = (n-1) dim iff the member graph is connected."""
    n = structure.n_nodes
    parent = list(range(n))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for m in structure.members:
        parent[find(m.i)] = find(m.j)
    roots = {find(k) for k in range(n)}
    if len(roots) > 1:
        lone = [structure.node_names[k] for k in range(n) if find(k) != find(0)]
        rank = (n - len(roots)) * structure.dim
        raise StructureError(
            f"{where}: not connected: rank D = {rank} < (n-1)*dim = {(n - 1) * structure.dim}; "
            f"nodes not reached from '{structure.node_names[0]}': {lone}"
        )
