"""The ground contact sensor: which end caps (nodes) touch the ground, and what an
estimator can make of it.

:class:`ContactSensor` watches chosen nodes (default all). The switch of node i reads
"in contact" when its sphere touches the ground plane (``model.in_contact``: penetration
height + R_i - r_i[up] > 0), each reading flipped (a false contact or a missed one) with
probability ``flip_probability`` at every sample. Two ways to report it (``mode``):

* ``"aided"`` (default; contact-aided estimation, the idea of the contact-aided
  invariant EKF of Tong et al., RA-L 2025, for 3-bar robots): a node reported in contact
  gives ``dim`` pseudo-measurements, each claimed to be 0:

  - its height residual r_i[up] - (ground height + R_i), m (noise ``height_std``);
  - its tangential velocity v_i[0] (and v_i[1] in 3-D), m/s (noise ``velocity_std``):
    a stuck contact does not slide.

  The reading is exactly 0.0 for a node the switch reports in contact and NaN (a
  dropout, as every estimator treats it) for one it reports free; the measurement
  function h (:meth:`ContactSensor.value`) is the true height residual and tangential
  velocity of the estimate, linear in (r, v) with a constant analytic Jacobian, and
  R = diag(height_std^2, velocity_std^2, ...) states how far the claim "it rests on the
  ground and does not slide" may be off: a resting node sinks by its load over the
  contact stiffness (0.7 mm for SUPERball's three supporting nodes, 69 N each on
  1e5 N/m), a stuck one only trembles, a slipping one breaks the claim (rolling, not at
  rest). With gravity this makes the height and the tilt of the structure observable
  (the supporting nodes fix the plane it rests on); the heading and the horizontal
  position stay unobservable (a stuck node pins its horizontal velocity, not its place).
* ``"flag"``: one reading per node, 1.0 in contact, 0.0 not (after flips): the raw
  switch, e.g. for an agent's observation. Its Jacobian is zero: a filter gains nothing
  from it (K = P H^T S^-1 = 0; R = 0.25 per reading, the variance of a fair switch, keeps
  S invertible).

Noise is the switch's flips; no white noise is added to the readings (the suite reads
the block itself: ``reads_itself``, :meth:`ContactSensor.read_block`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..physics.model import TensegrityModel
from .sensors import (
    POSITION_BOUND_FACTOR,
    READING_BOUND_FACTOR,
    Sensor,
    _indices,
    fastest_frequency,
    structure_size,
)

MODES = ("aided", "flag")


def _non_negative(value, what: str, unit: str) -> float:
    real = isinstance(value, int | float) and not isinstance(value, bool)
    if not (real and np.isfinite(value) and value >= 0):
        raise ValueError(f"{what} must be a finite number >= 0 {unit}, got {value!r}")
    return float(value)


class ContactSensor(Sensor):
    """Ground contact switches on chosen nodes (module docstring).

    Args:
        nodes: node indices to watch (default every node).
        mode: ``"aided"`` (pseudo-measurements, default) or ``"flag"`` (0/1 switches).
        flip_probability: probability in [0, 1) that a switch reads wrong at a sample.
        height_std: m, the stated noise of the height pseudo-measurement (aided).
            Default 2 mm (chosen: about three times SUPERball's resting penetration).
        velocity_std: m/s, the stated noise of the tangential velocity pseudo-measurements
            (aided). Default 0.02 m/s (chosen).

    Readings: aided, per node (height residual, v_x[, v_y]) (dim per node); flag, one per
    node.
    """

    name = "contact"
    constant_jacobian = True
    #: the suite takes this sensor's block from :meth:`read_block` (no white noise)
    reads_itself = True

    def __init__(
        self,
        nodes: Sequence[int] | None = None,
        mode: str = "aided",
        flip_probability: float = 0.0,
        height_std: float = 0.002,
        velocity_std: float = 0.02,
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"ContactSensor mode must be one of {MODES}, got {mode!r}")
        flip = _non_negative(flip_probability, "flip_probability", "")
        if flip >= 1.0:
            raise ValueError(f"flip_probability must be < 1, got {flip_probability!r}")
        self.mode = mode
        self.flip_probability = flip
        self.height_std = _non_negative(height_std, "height_std", "m")
        self.velocity_std = _non_negative(velocity_std, "velocity_std", "m/s")
        if mode == "aided" and (self.height_std == 0 or self.velocity_std == 0):
            raise ValueError("an aided ContactSensor needs height_std and velocity_std > 0")
        super().__init__(0.0)
        self.nodes = None if nodes is None else _indices(nodes, "nodes")

    def _config(self) -> tuple:
        return (self.nodes, self.mode)

    def _nodes(self, model: TensegrityModel) -> np.ndarray:
        return self._cached(model, "nodes", lambda: self._build_nodes(model))

    def _build_nodes(self, model: TensegrityModel) -> np.ndarray:
        if model.ground is None:
            raise ValueError(f"{self.name}: the model has no ground to touch")
        if self.nodes is None:
            return np.arange(model.n_nodes)
        chosen = np.array(self.nodes, dtype=int)
        if chosen.size == 0 or np.any((chosen < 0) | (chosen >= model.n_nodes)):
            raise ValueError(
                f"{self.name}: nodes must be a non-empty list of indices in "
                f"0..{model.n_nodes - 1}, got {list(self.nodes)}"
            )
        return chosen

    def _per_node(self, model: TensegrityModel) -> int:
        return model.dim if self.mode == "aided" else 1

    def dim(self, model: TensegrityModel) -> int:
        return len(self._nodes(model)) * self._per_node(model)

    def std(self, model: TensegrityModel) -> np.ndarray:
        """(p,) the stated noise of each reading (module docstring): what R is made of."""
        nodes = self._nodes(model)
        if self.mode == "flag":
            return np.full(nodes.size, 0.5)
        per = [self.height_std] + [self.velocity_std] * (model.dim - 1)
        return np.tile(per, nodes.size)

    def in_contact(self, model: TensegrityModel, r: np.ndarray) -> np.ndarray:
        """(..., q) bool: whether each watched node touches the ground in r (..., n, dim)."""
        nodes = self._nodes(model)
        r = np.asarray(r, dtype=float)
        depth = model.ground.height + model.structure.node_radius[nodes] - r[..., nodes, -1]
        return depth > 0.0

    def value(self, model, r, v):
        """Noise-free reading (..., p): flag, the switches (0/1); aided, the measurement
        function of the pseudo-measurements (height residual m, tangential velocity m/s)."""
        nodes = self._nodes(model)
        r, v = np.asarray(r, dtype=float), np.asarray(v, dtype=float)
        if self.mode == "flag":
            return self.in_contact(model, r).astype(float)
        height = r[..., nodes, -1] - (model.ground.height + model.structure.node_radius[nodes])
        out = np.concatenate([height[..., None], v[..., nodes, :-1]], axis=-1)
        return out.reshape(*out.shape[:-2], -1)

    def jacobian(self, model, r, v):
        nodes = self._nodes(model)
        p, dim = self.dim(model), model.dim
        d_pos = np.zeros((p, model.n_nodes, dim))
        d_vel = np.zeros_like(d_pos)
        if self.mode == "flag":
            return d_pos, d_vel
        for q, node in enumerate(nodes):
            d_pos[q * dim, node, dim - 1] = 1.0
            for a in range(dim - 1):
                d_vel[q * dim + 1 + a, node, a] = 1.0
        return d_pos, d_vel

    def reading_bound(self, model: TensegrityModel) -> np.ndarray:
        """flag: 1; aided: 1000 L for heights, 10 L omega for velocities (as positions and
        rates of the other sensors)."""
        if self.mode == "flag":
            return np.ones(self.dim(model))
        size = structure_size(model)
        per = [POSITION_BOUND_FACTOR * size]
        per += [READING_BOUND_FACTOR * size * fastest_frequency(model)] * (model.dim - 1)
        return np.tile(per, len(self._nodes(model)))

    def read_block(
        self, model: TensegrityModel, r: np.ndarray, v: np.ndarray, uniform: np.ndarray
    ) -> np.ndarray:
        """(B, p) the readings of B configurations r, v (B, n, dim): the switches (flipped
        where ``uniform`` (B, q) < flip_probability, q the watched nodes), as 0/1 (flag)
        or as pseudo-readings 0.0 / NaN (aided; module docstring)."""
        touching = self.in_contact(model, r)
        flags = touching ^ (np.asarray(uniform)[..., : touching.shape[-1]] < self.flip_probability)
        if self.mode == "flag":
            return flags.astype(float)
        block = np.where(flags, 0.0, np.nan)
        return np.repeat(block, model.dim, axis=-1)

    def __repr__(self) -> str:
        return (
            f"ContactSensor(nodes={self.nodes}, mode={self.mode!r}, "
            f"flip_probability={self.flip_probability}, height_std={self.height_std}, "
            f"velocity_std={self.velocity_std})"
        )
