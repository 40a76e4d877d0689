"""Sensors: what a tensegrity robot can measure, with its noise.

A sensor maps node positions and velocities to a reading y (p,) and gives the
Jacobians dy/dr, dy/dv, so that estimators can use it in minimal coordinates.
``value`` accepts leading batch axes: r, v (..., n, dim) -> y (..., p).

* :class:`NodeDistanceSensor` -- the paper's y = C1 delta + C2 delta_dot (eq. 17): chosen
  node pairs and components of delta_ij = r_j - r_i (and optionally their rates).
  Linear. Default: delta_12, both components, as in the paper's Section VI.
* :class:`CableLengthSensor` -- the length |delta_ij| of each cable (or chosen members):
  nonlinear.
* :class:`NodePositionSensor` -- node positions from motion capture: sees the centre of
  mass, which internal sensors cannot.

Noise is white Gaussian with standard deviation ``noise_std`` (m, or m/s for rates),
a scalar or one value per reading; ``R = diag(noise_std**2)``.

Physical range: ``reading_bound(model)`` (p,) is the largest |reading| a sensor can
physically give, in its units, derived from the structure's size L (the largest distance
between two nodes of the reference configuration): ``READING_BOUND_FACTOR`` L (10 L) for
node-distance components and member lengths (no member stretches to ten times the
structure), ``READING_BOUND_FACTOR`` L omega for their rates (omega the fastest member
frequency, sqrt(2 max stiffness / min mass)), ``POSITION_BOUND_FACTOR`` L (1000 L) for
absolute positions (the structure may travel). The estimators built for a tensegrity
(``build_estimator``) reject readings beyond it as dropouts and count them.

Resolved node and member indices (and constant Jacobians) are cached per model
(weakly, so a sensor does not keep a model alive); changing a sensor's attributes
after construction invalidates the cache.
"""

from __future__ import annotations

import warnings
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from typing import Any
from weakref import WeakKeyDictionary

import numpy as np

from ..physics.kernel import member_lengths_batch
from ..physics.model import TensegrityModel

NodeRef = int | str

#: node-distance components and member lengths beyond this many structure sizes are not
#: physical readings (see the module docstring)
READING_BOUND_FACTOR = 10.0
#: absolute positions beyond this many structure sizes from the origin are not physical
POSITION_BOUND_FACTOR = 1000.0


def structure_size(model: TensegrityModel) -> float:
    """The largest distance (m) between two nodes of the reference configuration."""
    nodes = model.structure.nodes
    # row blocks of the distance matrix: O(n^2) time, O(n) memory per block
    block = max(1, 2**20 // len(nodes))
    return max(
        float(np.linalg.norm(nodes[k : k + block, None, :] - nodes[None, :, :], axis=-1).max())
        for k in range(0, len(nodes), block)
    )


def fastest_frequency(model: TensegrityModel) -> float:
    """An upper bound (rad/s) on any member's oscillation frequency:
    sqrt(2 max stiffness / min mass)."""
    return float(np.sqrt(2.0 * model.stiffness.max() / model.masses.min()))


def _indices(values: Sequence, what: str) -> tuple[int, ...]:
    """Whole-number indices (no repeats), or a ValueError naming ``what``."""
    if isinstance(values, str) or not isinstance(values, Sequence | np.ndarray):
        raise ValueError(f"{what} must be a list of whole numbers, got {values!r}")
    out = []
    for value in values:
        if isinstance(value, bool) or not isinstance(value, int | np.integer):
            raise ValueError(f"{what} must be whole numbers, got {value!r}")
        out.append(int(value))
    if len(set(out)) != len(out):
        raise ValueError(f"{what} must not repeat, got {out}")
    return tuple(out)


def _node_index(model: TensegrityModel, node: NodeRef, what: str) -> int:
    names = model.structure.node_names
    if isinstance(node, str):
        if node not in names:
            raise ValueError(f"{what}: unknown node {node!r}; nodes are {list(names)}")
        return names.index(node)
    if not isinstance(node, int | np.integer) or not 0 <= node < len(names):
        raise ValueError(f"{what}: node index {node!r} is not in 0..{len(names) - 1}")
    return int(node)


class Sensor(ABC):
    """Base class: subclasses define ``dim``, ``value`` and ``jacobian``."""

    #: True when the reading depends on the centre of mass (absolute positions).
    sees_com: bool = False
    #: True when dy/dr and dy/dv do not depend on the configuration (linear sensors).
    constant_jacobian: bool = False
    name: str = "sensor"

    def __init__(self, noise_std: float | Sequence[float] = 0.01) -> None:
        std = np.asarray(noise_std, dtype=float)
        if std.ndim > 1 or not np.all(np.isfinite(std)) or np.any(std < 0):
            raise ValueError(f"noise_std must be finite and >= 0, got {noise_std!r}")
        self.noise_std = std
        self._cache: WeakKeyDictionary = WeakKeyDictionary()

    def _config(self) -> tuple:
        """The attributes that ``_resolve`` depends on (the cache key besides the model)."""
        return ()

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state.pop("_cache", None)  # weak references do not pickle; rebuilt on demand
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._cache = WeakKeyDictionary()

    def _cached(self, model: TensegrityModel, what: str, build) -> Any:
        """``build()`` once per (model, configuration, what)."""
        if "_cache" not in self.__dict__:  # a subclass that skipped Sensor.__init__
            self._cache = WeakKeyDictionary()
        entry = self._cache.get(model)
        config = self._config()
        if entry is None or entry[0] != config:
            entry = (config, {})
            self._cache[model] = entry
        store = entry[1]
        if what not in store:
            store[what] = build()
        return store[what]

    @abstractmethod
    def dim(self, model: TensegrityModel) -> int:
        """Number of readings p."""

    @abstractmethod
    def value(self, model: TensegrityModel, r: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Noise-free reading (..., p) from r, v (..., n, dim)."""

    @abstractmethod
    def jacobian(
        self, model: TensegrityModel, r: np.ndarray, v: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(dy/dr, dy/dv), each (p, n, dim), at one configuration r, v (n, dim)."""

    def std(self, model: TensegrityModel) -> np.ndarray:
        """(p,) noise standard deviations."""
        p = self.dim(model)
        std = np.broadcast_to(self.noise_std, (p,)) if self.noise_std.ndim == 0 else self.noise_std
        if std.shape != (p,):
            raise ValueError(f"{self.name}: noise_std has {std.shape[0]} values for {p} readings")
        return np.array(std, dtype=float)

    def length_ends(self, model: TensegrityModel) -> tuple[np.ndarray, np.ndarray] | None:
        """(i, j) node indices (p,) if reading k is the distance |r_j[k] - r_i[k]| (m),
        letting a discrete system evaluate it compiled; None for other sensors."""
        return None

    def reading_bound(self, model: TensegrityModel) -> np.ndarray:
        """(p,) largest physically possible |reading|, in the sensor's units (module
        docstring). This base version bounds nothing (inf); the sensors here override it,
        and so should a new sensor."""
        return np.full(self.dim(model), np.inf)

    def offset_std(self, model: TensegrityModel) -> np.ndarray:
        """(p,) standard deviation of a constant per-episode offset of each reading, in the
        sensor's units (a gyroscope's bias); zeros (none) for this base version."""
        return np.zeros(self.dim(model))

    def R(self, model: TensegrityModel) -> np.ndarray:
        """(p, p) measurement noise covariance."""
        return np.diag(self.std(model) ** 2)

    def measure(
        self,
        model: TensegrityModel,
        r: np.ndarray,
        v: np.ndarray,
        rng: np.random.Generator | None = None,
    ) -> np.ndarray:
        """A noisy reading (..., p); without ``rng`` the noise-free value."""
        y = self.value(model, r, v)
        if rng is None:
            return y
        return y + self.std(model) * rng.standard_normal(y.shape)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(noise_std={self.noise_std.tolist()})"


class NodeDistanceSensor(Sensor):
    """Components of node-distance vectors delta_ij (and optionally their rates).

    Args:
        pairs: node pairs (names or 0-based indices), or ``"all"`` for every pair
            (i < j). Default ``[(0, 1)]``: the paper's delta_12.
        components: axes to read (0 = x, 1 = y, 2 = z), default all.
        rates: also read d/dt delta_ij (the C2 part of eq. 17).
        noise_std: m (and m/s for rates).

    Readings are ordered pair by pair, component by component, positions first, then
    rates. ``C1, C2`` give the same readings as y = C1 delta + C2 delta_dot in a model's
    own delta (see :meth:`matrices`).
    """

    name = "node-distance"
    constant_jacobian = True

    def __init__(
        self,
        pairs: Sequence[tuple[NodeRef, NodeRef]] | str = ((0, 1),),
        components: Sequence[int] | None = None,
        rates: bool = False,
        noise_std: float | Sequence[float] = 0.01,
    ) -> None:
        super().__init__(noise_std)
        if isinstance(pairs, str) and pairs != "all":
            raise ValueError(f"pairs must be a list of node pairs or 'all', got {pairs!r}")
        if not isinstance(pairs, str):
            if not isinstance(pairs, Sequence | np.ndarray) or len(pairs) == 0:
                raise ValueError(f"pairs must be a non-empty list of node pairs, got {pairs!r}")
            for pair in pairs:
                if isinstance(pair, str) or not isinstance(pair, Sequence | np.ndarray):
                    raise ValueError(f"pair {pair!r} is not (node, node)")
            keys = [tuple(pair) for pair in pairs]
            if len(set(keys)) != len(keys):
                raise ValueError(f"pairs must not repeat, got {keys}")
        self.pairs = pairs
        self.components = None if components is None else _indices(components, "components")
        self.rates = bool(rates)

    def _config(self) -> tuple:
        pairs = self.pairs if isinstance(self.pairs, str) else tuple(map(tuple, self.pairs))
        return (pairs, self.components, self.rates)

    def _resolve(self, model: TensegrityModel) -> tuple[np.ndarray, np.ndarray]:
        return self._cached(model, "resolve", lambda: self._build_resolve(model))

    def _build_resolve(self, model: TensegrityModel) -> tuple[np.ndarray, np.ndarray]:
        n, dim = model.n_nodes, model.dim
        if isinstance(self.pairs, str):
            index = np.array([(i, j) for i in range(n) for j in range(i + 1, n)])
        else:
            index = []
            for pair in self.pairs:
                if len(pair) != 2:
                    raise ValueError(f"{self.name}: pair {pair!r} is not (node, node)")
                i = _node_index(model, pair[0], self.name)
                j = _node_index(model, pair[1], self.name)
                if i == j:
                    raise ValueError(f"{self.name}: pair {pair!r} joins a node to itself")
                index.append((i, j))
            index = np.array(index)
        comps = np.arange(dim) if self.components is None else np.array(self.components)
        if np.any((comps < 0) | (comps >= dim)) or len(set(comps.tolist())) != len(comps):
            raise ValueError(f"{self.name}: components must be distinct axes in 0..{dim - 1}")
        return index, comps

    def dim(self, model: TensegrityModel) -> int:
        index, comps = self._resolve(model)
        return len(index) * len(comps) * (2 if self.rates else 1)

    def value(self, model: TensegrityModel, r: np.ndarray, v: np.ndarray) -> np.ndarray:
        index, comps = self._resolve(model)
        r, v = np.asarray(r, dtype=float), np.asarray(v, dtype=float)
        delta = (r[..., index[:, 1], :] - r[..., index[:, 0], :])[..., comps]
        y = delta.reshape(*delta.shape[:-2], -1)
        if self.rates:
            rate = (v[..., index[:, 1], :] - v[..., index[:, 0], :])[..., comps]
            y = np.concatenate([y, rate.reshape(*rate.shape[:-2], -1)], axis=-1)
        return y

    def reading_bound(self, model: TensegrityModel) -> np.ndarray:
        """10 L (m) for every component, 10 L omega (m/s) for every rate (module docstring)."""
        index, comps = self._resolve(model)
        size = READING_BOUND_FACTOR * structure_size(model)
        bound = np.full(len(index) * len(comps), size)
        if self.rates:
            bound = np.concatenate([bound, bound * fastest_frequency(model)])
        return bound

    def jacobian(self, model, r, v):
        d_pos, d_vel = self._cached(model, "jacobian", lambda: self._build_jacobian(model))
        return d_pos.copy(), d_vel.copy()

    def _build_jacobian(self, model):
        index, comps = self._resolve(model)
        rows = len(index) * len(comps)
        d_pos = np.zeros((rows, model.n_nodes, model.dim))
        for p, (i, j) in enumerate(index):
            for c, axis in enumerate(comps):
                d_pos[p * len(comps) + c, j, axis] = 1.0
                d_pos[p * len(comps) + c, i, axis] = -1.0
        if not self.rates:
            return d_pos, np.zeros_like(d_pos)
        zeros = np.zeros_like(d_pos)
        return np.concatenate([d_pos, zeros]), np.concatenate([zeros, d_pos])

    def matrices(self, model: TensegrityModel) -> tuple[np.ndarray, np.ndarray]:
        """(C1, C2), each (p, len(delta)), for this sensor in ``model``'s delta.

        Raises ValueError when a pair is not among the model's pairs.
        """
        d_pos, d_vel = self.jacobian(model, None, None)
        flat = model.n_nodes * model.dim
        jr = np.array([model.flatten(row) for row in d_pos]).reshape(-1, flat)
        jv = np.array([model.flatten(row) for row in d_vel]).reshape(-1, flat)
        # dy/dr = C1 D: for a translation-invariant reading, jr = jr P_rel with P_rel the
        # exact map r -> r - r_C = position_map N^T D (no cutoff-dependent pseudo-inverse)
        from_delta = model.position_map @ model.N.T
        C1, C2 = jr @ from_delta, jv @ from_delta
        if not (np.allclose(C1 @ model.D, jr) and np.allclose(C2 @ model.D, jv)):
            raise ValueError(f"{self.name}: readings are not rows of this model's delta")
        return C1, C2


class CableLengthSensor(Sensor):
    """Member lengths |delta_ij| in m: every cable by default, or the given members.

    Args:
        members: member indices (member order of the structure), default the cables.
        noise_std: m.
    """

    name = "cable-length"

    def __init__(
        self, members: Sequence[int] | None = None, noise_std: float | Sequence[float] = 0.005
    ) -> None:
        super().__init__(noise_std)
        self.members = None if members is None else _indices(members, "members")

    def _config(self) -> tuple:
        return (self.members,)

    def _resolve(self, model: TensegrityModel) -> np.ndarray:
        return self._cached(model, "resolve", lambda: self._build_resolve(model))

    def _build_resolve(self, model: TensegrityModel) -> np.ndarray:
        if self.members is None:
            chosen = np.flatnonzero(model.one_sided)
            if chosen.size == 0:
                chosen = np.arange(model.n_members)  # no cables (e.g. x-paper): every member
            return chosen
        chosen = np.array(self.members)
        if np.any((chosen < 0) | (chosen >= model.n_members)):
            raise ValueError(f"{self.name}: member indices must be in 0..{model.n_members - 1}")
        return chosen

    def dim(self, model: TensegrityModel) -> int:
        return len(self._resolve(model))

    def value(self, model, r, v):
        ends_i, ends_j = self._ends(model)
        r = np.asarray(r, dtype=float)
        shape = (model.n_nodes, model.dim)
        if r.ndim < 2 or r.shape[-2:] != shape:
            expected = f"(..., {shape[0]}, {shape[1]})"
            raise ValueError(f"{self.name}: r must have shape {expected}, got {r.shape}")
        flat = np.ascontiguousarray(r.reshape((-1, *shape)))
        out = np.empty((flat.shape[0], ends_i.shape[0]))
        member_lengths_batch(flat, ends_i, ends_j, out)
        return out.reshape((*r.shape[:-2], ends_i.shape[0]))

    def reading_bound(self, model: TensegrityModel) -> np.ndarray:
        """10 L (m) for every length (module docstring)."""
        return np.full(self.dim(model), READING_BOUND_FACTOR * structure_size(model))

    def length_ends(self, model: TensegrityModel) -> tuple[np.ndarray, np.ndarray] | None:
        if type(self).value is not CableLengthSensor.value:
            return None  # a subclass that reads something else: no compiled shortcut
        return self._ends(model)

    def _ends(self, model: TensegrityModel) -> tuple[np.ndarray, np.ndarray]:
        chosen = self._resolve(model)
        return self._cached(model, "ends", lambda: (model.pi[chosen], model.pj[chosen]))

    def jacobian(self, model, r, v):
        chosen = self._resolve(model)
        ends = self._ends(model)
        r = np.asarray(r, dtype=float)
        delta = r[ends[1]] - r[ends[0]]
        length = np.sqrt(np.einsum("ka,ka->k", delta, delta))
        if np.any(length == 0):
            k = int(chosen[np.flatnonzero(length == 0)[0]])
            raise ValueError(f"{self.name}: member {k} has zero length: no derivative")
        unit = delta / length[:, None]
        d_pos = np.zeros((len(chosen), model.n_nodes, model.dim))
        rows = np.arange(len(chosen))
        # np.add.at: a member may not join a node to itself, but stay safe under repeats
        np.add.at(d_pos, (rows, ends[1]), unit)
        np.add.at(d_pos, (rows, ends[0]), -unit)
        return d_pos, np.zeros_like(d_pos)


class NodePositionSensor(Sensor):
    """Absolute node positions (motion capture), node by node, in m.

    Args:
        nodes: node names or indices, default all.
        noise_std: m.
    """

    name = "node-position"
    sees_com = True
    constant_jacobian = True

    def __init__(
        self, nodes: Sequence[NodeRef] | None = None, noise_std: float | Sequence[float] = 0.002
    ) -> None:
        super().__init__(noise_std)
        self.nodes = None if nodes is None else tuple(nodes)

    def _config(self) -> tuple:
        return (self.nodes,)

    def _resolve(self, model: TensegrityModel) -> np.ndarray:
        return self._cached(model, "resolve", lambda: self._build_resolve(model))

    def _build_resolve(self, model: TensegrityModel) -> np.ndarray:
        if self.nodes is None:
            return np.arange(model.n_nodes)
        return np.array([_node_index(model, k, self.name) for k in self.nodes])

    def dim(self, model: TensegrityModel) -> int:
        return len(self._resolve(model)) * model.dim

    def reading_bound(self, model: TensegrityModel) -> np.ndarray:
        """1000 L (m) for every coordinate (module docstring)."""
        return np.full(self.dim(model), POSITION_BOUND_FACTOR * structure_size(model))

    def value(self, model, r, v):
        chosen = self._resolve(model)
        picked = np.asarray(r, dtype=float)[..., chosen, :]
        return picked.reshape(*picked.shape[:-2], -1)

    def jacobian(self, model, r, v):
        d_pos, d_vel = self._cached(model, "jacobian", lambda: self._build_jacobian(model))
        return d_pos.copy(), d_vel.copy()

    def _build_jacobian(self, model):
        chosen = self._resolve(model)
        d_pos = np.zeros((len(chosen) * model.dim, model.n_nodes, model.dim))
        for row, k in enumerate(chosen):
            for a in range(model.dim):
                d_pos[row * model.dim + a, k, a] = 1.0
        return d_pos, np.zeros_like(d_pos)


#: The one vocabulary of sensor names: what ``tenseg bench --sensors``,
#: ``gym.make(..., sensor=)`` and :func:`make_sensor` accept (``tenseg bench --help``
#: lists it).
SENSOR_NAMES: dict[str, str] = {
    "delta12": "the paper's node-distance vector delta_12 = r_2 - r_1, every component (m)",
    "all-distances": "every component of every node-distance vector delta_ij (m)",
    "cable-lengths": "the length of every cable; of every member when there is none (m)",
    "node-positions": "absolute node positions, motion capture (m); x gains the centre of mass",
}
#: name -> the sensor class (or a function building a suite) and the constructor arguments
#: the name stands for; ``tenseg_gym.sensing.suite`` adds the suites "imu" and "imu+uwb"
SENSORS: dict[str, tuple[Callable[..., Sensor], dict[str, Any]]] = {
    "delta12": (NodeDistanceSensor, {}),
    "all-distances": (NodeDistanceSensor, {"pairs": "all"}),
    "cable-lengths": (CableLengthSensor, {}),
    "node-positions": (NodePositionSensor, {}),
}
#: names of tenseg-gym 0.1, accepted for one release with a DeprecationWarning
_OLD_NAMES = {
    "node-distance": "delta12",
    "cable-length": "cable-lengths",
    "node-position": "node-positions",
}


def make_sensor(spec: str | Sensor, noise_std: float | None = None, **kwargs: Any) -> Sensor:
    """The sensor called ``spec`` (a key of :data:`SENSOR_NAMES`), or ``spec`` itself.

    ``noise_std`` (sensor units; default the class's) and ``kwargs`` go to the sensor's
    constructor (e.g. ``members=`` for cable lengths). Raises ValueError naming the
    valid names for an unknown one.
    """
    if isinstance(spec, Sensor):
        if noise_std is not None or kwargs:
            raise ValueError("noise_std and sensor options apply to a sensor given by name")
        return spec
    if spec in _OLD_NAMES:
        warnings.warn(
            f"sensor name {spec!r} is now {_OLD_NAMES[spec]!r}", DeprecationWarning, stacklevel=2
        )
        spec = _OLD_NAMES[spec]
    if spec not in SENSORS:
        raise ValueError(f"unknown sensor {spec!r}; choose one of: {', '.join(SENSOR_NAMES)}")
    cls, defaults = SENSORS[spec]
    options = {**defaults, **kwargs}
    if noise_std is not None:
        options["noise_std"] = noise_std
    return cls(**options)
