"""Ground contact: a flat plane, nodes as spheres, a Hunt-Crossley normal law and
stick-slip Coulomb friction with a tangential anchor spring (no creep).

The law itself lives in the compiled kernel (:mod:`tenseg_gym.physics.kernel`, module
docstring): this module holds its parameters. For node i, a sphere of radius R_i
(``Structure.node_radius``), with penetration p = height + R_i - r_i[up] (up = z in 3-D,
y in 2-D) and p' = -v_i[up]:

    N = max(0, p (k + c p'))                        normal force, N (never pulls)
    T = -k_t (r_t - a_t) - d_t v_t                  tangential trial force, N
    F_t = T if |T| <= mu N else mu N T / |T|        mu = mu_s stuck, mu_k slipping

A stuck node is held by the spring k_t to its anchor a_t; when |T| exceeds mu_s N it
slips, and its anchor is dragged (at each step end) so that |T| = mu_k N; it sticks
again when |T| falls to mu_k N. At rest under a tangential load below mu_s N the node
sits |T| / k_t from its anchor and does not drift: no creep. The anchors and stuck flags
are state: :meth:`TensegrityModel.initial_contact_state` makes one, the steppers update
it in place.

Resting penetration under a node load W (N): p = W / k (the damping term vanishes at
rest), e.g. 1.7 mm for 170 N on k = 1e5 N/m. The contact stiffness joins the bars in
setting the largest stable explicit step (``stability.fastest_rate`` adds it).
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass, fields

import numpy as np

from .kernel import ContactLaw


@dataclass(frozen=True)
class Ground:
    """A flat ground plane with penetration contact and stick-slip friction.

    Args (all SI):
        height: m, the plane is r[up] = height (z in 3-D, y in 2-D). Default 0.
        stiffness: k, N/m, normal penetration stiffness (> 0). Default 1e5.
        damping: c, N s/m^2, Hunt-Crossley damping: N = p (k + c p') (>= 0); the
            damping force c p p' vanishes at first touch, so N is continuous. Default 3e4.
        static_friction: mu_s (>= mu_k). Default 0.8.
        kinetic_friction: mu_k (>= 0). Default 0.6.
        tangential_stiffness: k_t, N/m, the anchor spring of a stuck node (> 0): a
            tangential load F moves a stuck node F / k_t from its anchor. Default 1e5.
        tangential_damping: d_t, N s/m, damper in parallel with it (>= 0). Default 50.
    """

    height: float = 0.0
    stiffness: float = 1.0e5
    damping: float = 3.0e4
    static_friction: float = 0.8
    kinetic_friction: float = 0.6
    tangential_stiffness: float = 1.0e5
    tangential_damping: float = 50.0

    def __post_init__(self) -> None:
        for field in fields(self):
            value = getattr(self, field.name)
            real = isinstance(value, numbers.Real) and not isinstance(value, bool)
            if not real or not np.isfinite(value):
                raise ValueError(f"Ground.{field.name} must be a finite number, got {value!r}")
            object.__setattr__(self, field.name, float(value))
        for name in ("stiffness", "tangential_stiffness"):
            if not getattr(self, name) > 0:
                raise ValueError(f"Ground.{name} must be > 0 N/m, got {getattr(self, name)!r}")
        for name, unit in (("damping", "N s/m^2"), ("tangential_damping", "N s/m")):
            if getattr(self, name) < 0:
                raise ValueError(f"Ground.{name} must be >= 0 {unit}, got {getattr(self, name)!r}")
        if self.kinetic_friction < 0:
            raise ValueError(f"Ground.kinetic_friction must be >= 0, got {self.kinetic_friction!r}")
        if self.static_friction < self.kinetic_friction:
            raise ValueError(
                f"Ground.static_friction ({self.static_friction}) must be >= kinetic_friction "
                f"({self.kinetic_friction})"
            )

    def law(self, radius: np.ndarray) -> ContactLaw:
        """The kernel's :class:`ContactLaw` for node radii ``radius`` (n,) m."""
        return ContactLaw(
            self.height,
            np.ascontiguousarray(radius, dtype=float),
            self.stiffness,
            self.damping,
            self.static_friction,
            self.kinetic_friction,
            self.tangential_stiffness,
            self.tangential_damping,
        )
