"""Ultra-wideband ranging: distances from chosen nodes to fixed anchors in the world.

:class:`RangeSensor` reads |r_i - a_k| (m) for every chosen node i and anchor k (node by
node, anchor by anchor), with white noise and, optionally, non-line-of-sight outliers:
with probability ``outlier_rate`` per reading, the range is lengthened by a uniform
excess in [0, ``outlier_excess``] m (a reflected path is never shorter than the direct
one). Anchors are world points, so the readings see the absolute position and
orientation of the structure (``sees_com = True``): with enough anchors (4 not in a
plane, in 3-D) the pose is observable.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..physics.model import TensegrityModel
from .sensors import POSITION_BOUND_FACTOR, NodeRef, Sensor, _node_index, structure_size


def default_anchors(model: TensegrityModel, count: int = 4) -> np.ndarray:
    """(count, dim) anchor positions (m) about the reference configuration, 2 structure
    sizes from its centre: a regular tetrahedron's corners in 3-D (count 4), points on a
    circle in 2-D, so that they are not in one plane (3-D) or on one line (2-D)."""
    nodes = model.structure.nodes
    centre = nodes.mean(axis=0)
    reach = 2.0 * structure_size(model)
    if model.dim == 3 and count == 4:
        corners = np.array(
            [[1.0, 1.0, 1.0], [1.0, -1.0, -1.0], [-1.0, 1.0, -1.0], [-1.0, -1.0, 1.0]]
        )
        return centre + reach * corners / np.sqrt(3.0)
    angles = 2.0 * np.pi * np.arange(count) / count
    ring = np.zeros((count, model.dim))
    ring[:, 0], ring[:, 1] = np.cos(angles), np.sin(angles)
    if model.dim == 3:
        ring[:, 2] = np.where(np.arange(count) % 2 == 0, 0.5, -0.5)
    return centre + reach * ring


class RangeSensor(Sensor):
    """Distances (m) from chosen nodes to fixed anchors (module docstring).

    Args:
        nodes: node names or indices, default all.
        anchors: (k, dim) anchor positions in world coordinates (m), default
            :func:`default_anchors` (4 anchors).
        noise_std: m.
        outlier_rate: probability in [0, 1) that a reading is a non-line-of-sight outlier.
        outlier_excess: m, the largest extra path length of an outlier.
    """

    name = "range"
    sees_com = True

    def __init__(
        self,
        nodes: Sequence[NodeRef] | None = None,
        anchors: np.ndarray | None = None,
        noise_std: float | Sequence[float] = 0.02,
        outlier_rate: float = 0.0,
        outlier_excess: float = 1.0,
    ) -> None:
        super().__init__(noise_std)
        self.nodes = None if nodes is None else tuple(nodes)
        if anchors is not None:
            anchors = np.array(anchors, dtype=float)
            if anchors.ndim != 2 or anchors.shape[0] == 0 or not np.isfinite(anchors).all():
                raise ValueError(
                    f"anchors must be a finite (k, dim) array, got shape {anchors.shape}"
                )
        self.anchors = anchors
        for name, value, top in (
            ("outlier_rate", outlier_rate, 1.0),
            ("outlier_excess", outlier_excess, np.inf),
        ):
            if not (isinstance(value, int | float) and np.isfinite(value) and 0 <= value < top):
                raise ValueError(f"{name} must be a number in [0, {top}), got {value!r}")
        self.outlier_rate = float(outlier_rate)
        self.outlier_excess = float(outlier_excess)

    def _config(self) -> tuple:
        return (self.nodes, None if self.anchors is None else self.anchors.tobytes())

    def _resolve(self, model: TensegrityModel) -> tuple[np.ndarray, np.ndarray]:
        return self._cached(model, "resolve", lambda: self._build_resolve(model))

    def _build_resolve(self, model: TensegrityModel) -> tuple[np.ndarray, np.ndarray]:
        nodes = (
            np.arange(model.n_nodes)
            if self.nodes is None
            else np.array([_node_index(model, k, self.name) for k in self.nodes])
        )
        anchors = default_anchors(model) if self.anchors is None else self.anchors
        if anchors.shape[1] != model.dim:
            raise ValueError(
                f"{self.name}: anchors are {anchors.shape[1]}-D, the structure {model.dim}-D"
            )
        return nodes, anchors

    def dim(self, model: TensegrityModel) -> int:
        nodes, anchors = self._resolve(model)
        return len(nodes) * len(anchors)

    def value(self, model, r, v):
        nodes, anchors = self._resolve(model)
        picked = np.asarray(r, dtype=float)[..., nodes, None, :] - anchors  # (..., i, k, dim)
        out = np.linalg.norm(picked, axis=-1)
        return out.reshape(*out.shape[:-2], -1)

    def jacobian(self, model, r, v):
        nodes, anchors = self._resolve(model)
        r = np.asarray(r, dtype=float)
        diff = r[nodes, None, :] - anchors  # (i, k, dim)
        dist = np.linalg.norm(diff, axis=-1)
        if np.any(dist == 0):
            raise ValueError(f"{self.name}: a node sits on an anchor: no derivative")
        unit = diff / dist[..., None]
        d_pos = np.zeros((len(nodes) * len(anchors), model.n_nodes, model.dim))
        for a, node in enumerate(nodes):
            for k in range(len(anchors)):
                d_pos[a * len(anchors) + k, node] = unit[a, k]
        return d_pos, np.zeros_like(d_pos)

    def reading_bound(self, model: TensegrityModel) -> np.ndarray:
        """1000 L (m), as absolute positions (``sensors`` module docstring)."""
        return np.full(self.dim(model), POSITION_BOUND_FACTOR * structure_size(model))

    def measure(self, model, r, v, rng=None):
        """Noisy readings (..., p) with outliers (module docstring); noise-free without rng."""
        y = self.value(model, r, v)
        if rng is None:
            return y
        y = y + self.std(model) * rng.standard_normal(y.shape)
        if self.outlier_rate > 0:
            y = self.add_outliers(y, rng.random(y.shape), rng.random(y.shape))
        return y

    def add_outliers(self, y: np.ndarray, hit: np.ndarray, excess: np.ndarray) -> np.ndarray:
        """y (..., p) m with the outliers of two uniform draws in [0, 1) of y's shape: a
        reading whose ``hit`` is below ``outlier_rate`` is lengthened by ``excess *
        outlier_excess`` m (module docstring)."""
        return y + (hit < self.outlier_rate) * self.outlier_excess * excess
