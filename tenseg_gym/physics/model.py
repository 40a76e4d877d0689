"""The tensegrity model in node-distance and minimal coordinates, and its linearisation.

Dynamics (eq. 2): H r'' = D^T f(delta, delta_dot, rho) + F_ext + H g, with f the
member law of :mod:`tenseg_gym.kernel`. In minimal coordinates (eq. 11-14, corrected):

    z = N^T delta,   z'' = N^T D H^-1 (D^T f + F_ext),   M r_C'' = sum F_ext + M g

with N an orthonormal basis of col(D). By default N is the canonical (Loewdin) basis
N = D T (T^T D^T D T)^(-1/2), T the coordinates of every node relative to node 0: the
orthonormal matrix closest to D T, unique, so z is the same on every machine. The
paper's ``scipy.linalg.orth(D)`` (``basis="orth"``) is unique only up to rotations
inside groups of equal singular values and changes with the BLAS kernel. The state
is x = [z, z_dot] (2 n_z,), n_z = (n-1) dim; the centre of mass r_C is the part of r
that delta cannot see.

Controls u (k,) are changes of the rest lengths (m) of the k actuated members, in
member order; u = 0 is the structure's own rest lengths. Every rest length must stay
positive: a u with rest + u <= 0 is refused (ValueError naming the member).
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import numpy as np
import scipy.sparse

from . import kernel, philox
from .contact import Ground
from .coordinates import (
    Basis,
    Ordering,
    Pairs,
    column_space_basis,
    flat_index,
    flatten,
    node_distance_matrix,
    pair_list,
    relative_coordinates,
    sparse_node_distance_matrix,
    unflatten,
)
from .structure import Structure

Damping = Literal["axial", "vector"]

#: the dense maps of a model, built on first use (see ``TensegrityModel.map_cost``)
DENSE_MAPS = (
    "D",
    "N",
    "position_map",
    "z_map",
    "member_to_node",
    "member_map",
    "dynamics_map",
    "force_map",
)
#: pairs="all" is refused above this many nodes: its n(n-1)/2 pairs make D and N
#: quadratic in nodes (at 300 nodes a dense N already takes ~1 GB)
ALL_PAIRS_MAX_NODES = 300


@dataclass(frozen=True)
class Linearization:
    """x' ~ A x + B u + c near (x0, u0), in minimal coordinates x = [z, z_dot].

    A (2 n_z, 2 n_z), B (2 n_z, k), c (2 n_z,) with c = F(x0, u0) - A x0 - B u0 (the
    discrepancy at the linearisation point, non-zero away from equilibrium).
    """

    A: np.ndarray
    B: np.ndarray
    c: np.ndarray
    x0: np.ndarray
    u0: np.ndarray
    model: TensegrityModel

    def output_matrix(self, C1: np.ndarray, C2: np.ndarray | None = None) -> np.ndarray:
        """C = [C1 N, C2 N] for y = C1 delta + C2 delta_dot (eq. 17-21)."""
        return self.model.output_matrix(C1, C2)


@dataclass(frozen=True, eq=False)
class ForceNoise:
    """Node-force noise to draw where the forces are used: the model's external forces
    plus N(0, std^2) N on every node, axis and substep, copy b's numbers from Philox
    stream :data:`~tenseg_gym.physics.philox.FORCES` under its key ``keys[b]`` ((B, 2)
    uint64) at control step ``steps[b]`` ((B,) int): the forces of
    :meth:`TensegrityModel.noisy_forces` (and of ``sensing.process_forces``), which
    :meth:`TensegrityModel.step_batch` can draw in its own threads."""

    keys: np.ndarray
    steps: np.ndarray
    std: float

    def __post_init__(self) -> None:
        std = self.std
        if isinstance(std, bool) or not isinstance(std, numbers.Real) or not std >= 0:
            raise ValueError(f"ForceNoise std must be a real number >= 0 (N), got {std!r}")
        if not np.isfinite(std):
            raise ValueError(f"ForceNoise std must be finite, got {std!r}")


class TensegrityModel:
    """Dynamics of a :class:`Structure` in node-distance coordinates.

    Args:
        structure: the structure.
        pairs: ``"all"`` (the paper: every node pair) or ``"members"`` (sparse).
        ordering: ``"node-major"`` (eq. 5-7) or ``"axis-major"`` (eq. 8-10).
        damping: ``"axial"`` (only the length rate is damped; conserves angular momentum)
            or ``"vector"`` (the paper's eq. 4: the whole relative velocity is damped,
            which also damps rigid rotation, so angular momentum decays). Default: the
            structure's ``defaults["damping"]``, else ``"axial"``.
        gravity: None (off); a scalar g >= 0, the magnitude in m/s^2 of gravity pulling
            along -z (3-D) / -y (2-D), so 9.81 pulls down; or a (dim,) vector in m/s^2,
            e.g. (0, 0, -9.81). A negative scalar is refused (it would pull up).
        external_forces: None or (n, dim) constant node forces in N.
        ground: None (free space) or a :class:`~tenseg_gym.physics.contact.Ground`: the
            plane r[up] = height under the nodes, each a sphere of radius
            ``structure.node_radius[i]``. With ground the motion depends on the absolute
            pose and on the contact state (anchors, stuck flags), see
            :meth:`initial_contact_state`.
        basis: ``"canonical"`` (default, Loewdin, reproducible) or ``"orth"`` (the paper's
            ``orth(D)``, BLAS-dependent); see the module docstring. Results that depend on
            the basis: anything in z coordinates (x, P, an error curve from e(0) given in
            z); results that do not: eigenvalues, node positions, member lengths.

    Attributes (all in the chosen ordering): ``D`` (P*dim, n*dim) and ``D_sparse`` (the
    same, scipy.sparse CSR), ``N`` (P*dim, n_z), ``position_map`` (n*dim, n_z) from z to
    node positions relative to the centre of mass, ``z_map`` (n_z, n*dim),
    ``member_map`` (m*dim, n_z) from z to member vectors (member-major), ``force_map``
    (n_z, m*dim) from member forces to z''.

    Cost: construction is linear in members (the kernel's member arrays only); stepping,
    forces, energy and sensor readings use nothing more. The maps above are built on first
    access (linearisation, minimal coordinates, the estimators' systems) and are dense:
    O(n^2) memory each and O(n^3) time for N (an eigendecomposition). :meth:`map_cost`
    gives the bytes before anything is built. ``pairs="all"`` has n(n-1)/2 pairs, quadratic
    in nodes, and is refused above ``ALL_PAIRS_MAX_NODES`` nodes.
    """

    def __init__(
        self,
        structure: Structure,
        pairs: Pairs = "all",
        ordering: Ordering = "node-major",
        damping: Damping | None = None,
        gravity: float | np.ndarray | None = None,
        external_forces: np.ndarray | None = None,
        basis: Basis = "canonical",
        ground: Ground | None = None,
    ) -> None:
        if not isinstance(structure, Structure):
            raise TypeError(f"structure must be a Structure, got {type(structure).__name__}")
        damping = damping or structure.defaults.get("damping", "axial")
        if damping not in ("axial", "vector"):
            raise ValueError(f"damping must be 'axial' or 'vector', got {damping!r}")
        if ordering not in ("node-major", "axis-major"):
            raise ValueError(f"ordering must be 'node-major' or 'axis-major', got {ordering!r}")
        self.structure = structure
        self.pairs_mode: Pairs = pairs
        self.ordering: Ordering = ordering
        self.damping: Damping = damping
        self.basis: Basis = basis
        n, dim = structure.n_nodes, structure.dim
        self.n_nodes, self.dim, self.n_members = n, dim, structure.n_members
        self.n_z = (n - 1) * dim
        self.state_dim = 2 * self.n_z

        # kernel arrays (member order)
        self.pi = structure.member_array("i").astype(np.int64)
        self.pj = structure.member_array("j").astype(np.int64)
        self.stiffness = structure.member_array("stiffness").astype(float)
        self.rest_length = structure.member_array("rest_length").astype(float)
        self.damping_coefficient = structure.member_array("damping").astype(float)
        self.one_sided = np.array([m.one_sided for m in structure.members], dtype=np.bool_)
        self.axial = damping == "axial"
        #: the member parameters of the kernel (the same arrays as pi, pj, stiffness, ...)
        self.law = kernel.MemberLaw(
            pi=self.pi,
            pj=self.pj,
            stiffness=self.stiffness,
            damping=self.damping_coefficient,
            one_sided=self.one_sided,
            axial=self.axial,
        )
        self.actuated = structure.actuated_indices
        self.n_controls = len(self.actuated)
        self.masses = structure.masses.astype(float)
        self.inv_mass = 1.0 / self.masses
        self.gravity = _gravity_vector(gravity, dim)
        self.external_forces = _external(external_forces, n, dim)
        if ground is not None and not isinstance(ground, Ground):
            raise TypeError(f"ground must be a Ground or None, got {type(ground).__name__}")
        self.ground = ground
        #: the kernel's contact parameters (None without ground: see the kernel docstring)
        self.contact = None if ground is None else ground.law(structure.node_radius)
        self._options = dict(
            pairs=pairs, ordering=ordering, damping=damping, gravity=gravity,
            external_forces=external_forces, basis=basis,
        )  # fmt: skip
        self._idle_states: dict[int, np.ndarray] = {}

        # node-distance coordinates and minimal coordinates: built on first use (below)
        if basis not in ("canonical", "orth"):
            raise ValueError(f"basis must be 'canonical' or 'orth', got {basis!r}")
        if pairs not in ("all", "members"):
            raise ValueError(f"pairs must be 'all' or 'members', got {pairs!r}")
        if pairs == "all" and n > ALL_PAIRS_MAX_NODES:
            count = n * (n - 1) // 2
            raise ValueError(
                f"pairs='all' on {n} nodes means {count} node pairs: the paper's D is quadratic "
                f"in nodes (dense N would take {count * dim * self.n_z * 8 / 1e9:.1f} GB); it is "
                f"refused above {ALL_PAIRS_MAX_NODES} nodes: use pairs='members' (linear in "
                "members)"
            )

    # ------------------------------------------------- maps, built on first use
    # Stepping, forces, energy and sensor readings need none of these; linearisation,
    # minimal coordinates and the estimators do. Each is computed once, on first access,
    # by the same operations as an eager build (so the same numbers bit for bit).
    @cached_property
    def pairs(self) -> np.ndarray:
        """(P, 2) node index pairs of delta: P = m (``"members"``) or n(n-1)/2 (``"all"``)."""
        member_pairs = np.stack([self.pi, self.pj], axis=1)
        return pair_list(self.n_nodes, member_pairs, self.pairs_mode)

    @cached_property
    def D_sparse(self) -> scipy.sparse.csr_array:
        """D (P*dim, n*dim) as a sparse matrix: 2 P dim non-zeros, O(P) time and memory."""
        return sparse_node_distance_matrix(self.n_nodes, self.dim, self.pairs, self.ordering)

    @cached_property
    def D(self) -> np.ndarray:
        """D (P*dim, n*dim), dense: O(P n) memory (``D_sparse`` is linear in P)."""
        return node_distance_matrix(self.n_nodes, self.dim, self.pairs, self.ordering)

    @cached_property
    def N(self) -> np.ndarray:
        """N (P*dim, n_z), an orthonormal basis of col(D). Dense: O(P n) memory and
        O(n^3) time (an eigendecomposition of the (n_z, n_z) Gram matrix); see
        :meth:`map_cost`."""
        relative = relative_coordinates(self.n_nodes, self.dim, self.ordering)
        return column_space_basis(self.D, relative, self.basis)

    @cached_property
    def position_map(self) -> np.ndarray:
        """(n*dim, n_z) from z to node positions relative to the centre of mass. Dense."""
        # r relative to the centre of mass from z, exactly (no pseudo-inverse): for
        # r = T s + translation, z = N^T D T s with N^T D T invertible, so s = (N^T D T)^-1 z
        n, dim, ordering = self.n_nodes, self.dim, self.ordering
        relative = relative_coordinates(n, dim, ordering)
        weights = np.kron(self.masses / self.masses.sum(), np.ones(dim))
        weights = flatten(unflatten(weights, dim, "node-major"), ordering)
        translation = flatten(np.broadcast_to(np.eye(dim), (n, dim, dim)).swapaxes(0, 1), ordering)
        centre = np.eye(n * dim) - translation.T @ (translation * weights)
        s_from_z = np.linalg.solve(self.N.T @ self.D @ relative, np.eye(self.n_z))
        return centre @ relative @ s_from_z

    @cached_property
    def z_map(self) -> np.ndarray:
        """(n_z, n*dim) z from node-major flat positions: the one z-map (N^T D, columns
        reordered). Dense."""
        node_major = flat_index(self.n_nodes, self.dim, self.ordering).ravel()
        return np.ascontiguousarray((self.N.T @ self.D)[:, node_major])

    @cached_property
    def member_to_node(self) -> np.ndarray:
        """(n*dim, m*dim) member forces (member-major) to node forces (ordered); its
        transpose maps r to member vectors. Dense."""
        n, dim = self.n_nodes, self.dim
        index = flat_index(n, dim, self.ordering)
        out = np.zeros((n * dim, self.n_members * dim))
        for k in range(self.n_members):
            for a in range(dim):
                out[index[self.pj[k], a], k * dim + a] += 1.0
                out[index[self.pi[k], a], k * dim + a] -= 1.0
        return out

    @cached_property
    def member_map(self) -> np.ndarray:
        """(m*dim, n_z) from z to member vectors (member-major). Dense."""
        return self.member_to_node.T @ self.position_map

    @cached_property
    def dynamics_map(self) -> np.ndarray:
        """N^T D H^-1, (n_z, n*dim). Dense."""
        inv_mass_flat = flatten(np.repeat(self.inv_mass[:, None], self.dim, axis=1), self.ordering)
        return self.N.T @ self.D * inv_mass_flat

    @cached_property
    def force_map(self) -> np.ndarray:
        """(n_z, m*dim) from member forces to z''. Dense."""
        return self.dynamics_map @ self.member_to_node

    def built_maps(self) -> tuple[str, ...]:
        """Names of the dense maps built so far (``DENSE_MAPS`` order)."""
        return tuple(name for name in DENSE_MAPS if name in self.__dict__)

    def map_cost(self, unbuilt_only: bool = False) -> dict[str, float]:
        """Bytes of the dense maps (computed before any is built), by name, and their
        ``"total"``: what linearisation or an estimator on this model will allocate.
        ``unbuilt_only``: leave out the maps already built (:meth:`built_maps`).

        The maps are dense, so they grow as (rows x columns) with rows and columns
        linear in nodes and members: tower-1000 (3003 nodes, 9003 members, n_z = 9006)
        needs 1.95 GB for each of D, N, member_to_node, member_map and force_map and
        0.65 GB for each of position_map, z_map and dynamics_map, 11.7 GB in all, and N
        costs an O(n_z^3) eigendecomposition (minutes there). Sizes are of the full maps
        whether or not some are built already, unless ``unbuilt_only``.
        """
        n = self.n_nodes
        rows = self.dim * (self.n_members if self.pairs_mode == "members" else n * (n - 1) // 2)
        flat, n_z, member_flat = self.n_nodes * self.dim, self.n_z, self.n_members * self.dim
        sizes = {
            "D": rows * flat,
            "N": rows * n_z,
            "position_map": flat * n_z,
            "z_map": n_z * flat,
            "member_to_node": flat * member_flat,
            "member_map": member_flat * n_z,
            "dynamics_map": n_z * flat,
            "force_map": n_z * member_flat,
        }
        skip = self.built_maps() if unbuilt_only else ()
        out = {name: 8.0 * size for name, size in sizes.items() if name not in skip}
        out["total"] = sum(out.values())
        return out

    # ----------------------------------------------------------- coordinates
    def flatten(self, r: np.ndarray) -> np.ndarray:
        """(n, dim) -> (n*dim,) in this model's ordering."""
        return flatten(self._positions(r, "r"), self.ordering)

    def unflatten(self, vector: np.ndarray) -> np.ndarray:
        """(n*dim,) in this model's ordering -> (n, dim)."""
        return unflatten(np.asarray(vector, dtype=float), self.dim, self.ordering)

    def delta(self, r: np.ndarray) -> np.ndarray:
        """Node-distance coordinates delta = D r, (P*dim,) in m."""
        return self.D @ self.flatten(r)

    def z(self, r: np.ndarray) -> np.ndarray:
        """Minimal coordinates z = N^T delta = N^T D r, (n_z,) in m (``z_map`` on r)."""
        return self.z_map @ self._positions(r, "r").ravel()

    def com(self, r: np.ndarray) -> np.ndarray:
        """Centre of mass (..., dim) of node positions r (..., n, dim) (or of velocities: its
        velocity); leading batch axes are kept. TypeError for complex r
        (:func:`centre_of_mass`, which converts it)."""
        r = np.asarray(r)
        if r.shape[-2:] != (self.n_nodes, self.dim):
            raise ValueError(f"r must have shape (..., {self.n_nodes}, {self.dim}), got {r.shape}")
        return centre_of_mass(r, self.masses)

    def state(self, r: np.ndarray, v: np.ndarray | None = None) -> np.ndarray:
        """x = [z, z_dot] (2 n_z,) from node positions and velocities (n, dim)."""
        v = np.zeros_like(self._positions(r, "r")) if v is None else v
        return np.concatenate([self.z(r), self.z(v)])

    def node_positions(self, z: np.ndarray, com: np.ndarray | None = None) -> np.ndarray:
        """(n, dim) node positions from z (n_z,), with centre of mass ``com`` (default 0)."""
        z = self._vector(z, self.n_z, "z")
        r = self.unflatten(self.position_map @ z)
        return r if com is None else r + np.asarray(com, dtype=float)

    def positions_from_state(
        self, x: np.ndarray, com: np.ndarray | None = None, com_velocity: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(r, v), each (n, dim), from x = [z, z_dot] and the centre of mass motion."""
        x = self._vector(x, self.state_dim, "x")
        r = self.node_positions(x[: self.n_z], com)
        v = self.node_positions(x[self.n_z :], com_velocity)
        return r, v

    def output_matrix(self, C1: np.ndarray, C2: np.ndarray | None = None) -> np.ndarray:
        """C = [C1 N, C2 N] (p, 2 n_z) for y = C1 delta + C2 delta_dot (eq. 17-21)."""
        C1 = np.atleast_2d(np.asarray(C1, dtype=float))
        rows = len(self.pairs) * self.dim
        if C1.shape[1] != rows:
            raise ValueError(f"C1 must have {rows} columns (len(delta)), got shape {C1.shape}")
        C2 = np.zeros_like(C1) if C2 is None else np.atleast_2d(np.asarray(C2, dtype=float))
        if C2.shape != C1.shape:
            raise ValueError(f"C2 must have the shape of C1 {C1.shape}, got {C2.shape}")
        return np.hstack([C1 @ self.N, C2 @ self.N])

    # --------------------------------------------------------------- physics
    def rest_lengths(self, u: np.ndarray | None = None) -> np.ndarray:
        """(m,) rest lengths in m under control u (k,) (rest-length changes of actuated members)."""
        rest = self.rest_length.copy()
        if u is not None:
            rest[self.actuated] += self.check_control(u)
        return rest

    def check_control(self, u: np.ndarray) -> np.ndarray:
        """u as a (k,) float array (m); a clear ValueError for a wrong shape, NaN/inf, or a
        change that leaves an actuated member a rest length <= 0 (naming the member)."""
        u = np.asarray(u, dtype=float)
        if u.shape != (self.n_controls,):
            raise ValueError(
                f"control u must have shape ({self.n_controls},) (one rest-length change per "
                f"actuated member), got {u.shape}"
            )
        if not np.all(np.isfinite(u)):
            raise ValueError(f"control u must be finite, got {u}")
        rest = self.rest_length[self.actuated] + u
        if not np.all(rest > 0):
            k = int(np.flatnonzero(~(rest > 0))[0])
            member = int(self.actuated[k])
            raise ValueError(
                f"control u[{k}] = {u[k]:.4g} m leaves {self.structure.member_label(member)} "
                f"a rest length of {rest[k]:.4g} m; rest lengths must stay > 0, so "
                f"u[{k}] > {-self.rest_length[member]:.4g} m"
            )
        return u

    def batch_rest_lengths(self, u: np.ndarray | None, batch: int) -> np.ndarray:
        """(batch, m) rest lengths in m: the structure's, plus u on the actuated members.

        u: None (u = 0), (k,) one control for every copy, or (batch, k) one per copy;
        rest-length changes in m, not checked (see :meth:`check_control`).
        """
        shape = (batch, self.n_members)
        if u is None:
            return np.broadcast_to(self.rest_length, shape).copy()
        k = self.n_controls
        envs_rows = (  # the envs' (B, k) float64 rows go to the kernel as they are
            type(u) is np.ndarray
            and u.dtype == np.float64
            and u.shape == (batch, k)
            and u.flags.c_contiguous
        )
        if not envs_rows:
            if np.iscomplexobj(u):
                raise TypeError(f"u must be real rest-length changes in m, got {u!r}")
            try:  # a scalar, (k,) or (1, k): the same changes for every copy, as NumPy broadcasts
                u = np.ascontiguousarray(
                    np.broadcast_to(np.asarray(u, dtype=np.float64), (batch, k))
                )
            except ValueError:
                raise ValueError(
                    f"u must have shape ({k},) or ({batch}, {k}), got {np.shape(u)}"
                ) from None
        rest = np.empty(shape)
        kernel.rest_lengths_batch(self.rest_length, self.actuated, u, rest)
        return rest

    def noisy_forces(self, noise: ForceNoise, substeps: int) -> np.ndarray:
        """(B, substeps, n, dim) node forces in N: the model's external forces plus
        ``noise`` (:class:`ForceNoise`), drawn in one compiled call for the B copies."""
        return self._drawn_forces(self._force_noise_arrays(noise, substeps), substeps)

    def _drawn_forces(self, arrays: tuple, substeps: int) -> np.ndarray:
        """The forces of :meth:`noisy_forces` from :meth:`_force_noise_arrays`' arrays."""
        keys, steps, offset, scale = arrays
        out = np.empty((keys.shape[0], offset.shape[0]))
        philox.scaled_normals_batch(keys, steps, philox.FORCES, offset, scale, out)
        return out.reshape(keys.shape[0], substeps, self.n_nodes, self.dim)

    def _force_noise_arrays(
        self, noise: ForceNoise, substeps: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(keys (B, 2) uint64, steps (B,) int64, offset (substeps n dim,), scale (1,)):
        the arrays of the compiled draws of ``noise``."""
        keys = np.ascontiguousarray(noise.keys, dtype=np.uint64).reshape(-1, 2)
        steps = np.ascontiguousarray(noise.steps, dtype=np.int64).reshape(-1)
        if steps.shape[0] != keys.shape[0]:
            raise ValueError(
                f"ForceNoise needs one step per key, got {steps.shape[0]} steps for "
                f"{keys.shape[0]} keys"
            )
        offset = np.empty((substeps, self.n_nodes, self.dim))
        offset[...] = self.external_forces  # (n, dim) on every substep
        return keys, steps, offset.reshape(-1), np.array([float(noise.std)])

    def step_batch(
        self,
        r: np.ndarray,
        v: np.ndarray,
        u: np.ndarray | None,
        dt: float,
        *,
        substeps: int = 1,
        forces: np.ndarray | ForceNoise | None = None,
        integrator: Literal["rk4", "symplectic-euler"] = "rk4",
        parallel: bool = False,
        contact_state: np.ndarray | None = None,
    ) -> None:
        """Advance B copies in place by ``substeps`` compiled steps of ``dt`` s each.

        The one path from controls to the batched kernel (rollouts, the environments'
        task, the estimators' batched f). Args:
            r, v: (B, n, dim) node positions (m) and velocities (m/s), C-contiguous
                float64, overwritten with the state after the steps.
            u: rest-length changes in m held over the steps: None (u = 0), (k,) for
                every copy or (B, k) per copy; not checked (see :meth:`check_control`).
            forces: (B, substeps, n, dim) node forces in N, row s held over substep s
                (the model's external forces plus any noise); default the model's
                external forces. A :class:`ForceNoise` draws them here instead, the
                numbers of :meth:`noisy_forces` (with ``parallel``, in the kernel's
                threads, each before its copies' steps:
                ``kernel.step_batch_parallel`` with keys).
            integrator: ``"rk4"`` or ``"symplectic-euler"``.
            parallel: spread the copies over threads (``kernel.step_batch_parallel``);
                the numbers are the same either way.
            contact_state: (B, n, dim + 1) contact states (:meth:`initial_contact_state`),
                C-contiguous float64, advanced in place; with ground and None, each copy
                starts from ``initial_contact_state`` of its r (and the result is lost).
                Ignored without ground.
        """
        batch = r.shape[0]
        if r.shape != (batch, self.n_nodes, self.dim) or v.shape != r.shape:
            raise ValueError(
                f"r and v must have shape (B, {self.n_nodes}, {self.dim}), got {r.shape} "
                f"and {v.shape}"
            )
        method = kernel.METHODS.get(integrator)
        if method is None:
            raise ValueError(
                f"integrator must be one of {tuple(kernel.METHODS)}, got {integrator!r}"
            )
        shape = (batch, substeps, self.n_nodes, self.dim)
        draws: tuple = ()  # the parallel kernel's draw arguments (keys, steps, offset, scale)
        if isinstance(forces, ForceNoise):
            arrays = self._force_noise_arrays(forces, substeps)
            if arrays[0].shape[0] != batch:
                raise ValueError(f"ForceNoise has {arrays[0].shape[0]} keys for {batch} copies")
            if parallel:  # drawn in the kernel's threads, into this buffer
                draws, forces = arrays, np.empty(shape)
            else:
                forces = self._drawn_forces(arrays, substeps)
        if forces is None:
            forces = np.ascontiguousarray(np.broadcast_to(self.external_forces, shape))
        elif forces.shape != shape:
            raise ValueError(f"forces must have shape {shape}, got {forces.shape}")
        rest = self.batch_rest_lengths(u, batch)
        cstate = self._batch_contact_state(r, contact_state)
        stepper = kernel.step_batch_parallel if parallel else kernel.step_batch
        stepper(
            r, v, substeps, float(dt), method, self.law, rest, self.inv_mass, forces, self.gravity,
            self.contact, cstate, *draws,
        )  # fmt: skip

    def _batch_contact_state(self, r: np.ndarray, contact_state: np.ndarray | None) -> np.ndarray:
        """The (B, n, dim + 1) contact state array the batched kernel gets."""
        batch = r.shape[0]
        shape = (batch, self.n_nodes, self.dim + 1)
        if self.ground is None:  # never read: one zero array per batch size
            idle = self._idle_states.get(batch)
            if idle is None:
                idle = self._idle_states[batch] = np.zeros(shape)
            return idle
        if contact_state is None:
            return np.stack([self.initial_contact_state(rb) for rb in r])
        if (
            contact_state.shape != shape
            or contact_state.dtype != np.float64
            or not contact_state.flags.c_contiguous
        ):
            raise ValueError(
                f"contact_state must be a C-contiguous float64 array of shape {shape}, got "
                f"{contact_state.dtype} {contact_state.shape}"
            )
        return contact_state

    # ---------------------------------------------------------------- ground
    def with_ground(self, ground: Ground | None) -> TensegrityModel:
        """A model like this one (same options) on ``ground``."""
        return TensegrityModel(self.structure, ground=ground, **self._options)

    def initial_contact_state(self, r: np.ndarray) -> np.ndarray:
        """(n, dim + 1) contact state at node positions r (n, dim): every anchor at its
        node's tangential position, nodes in contact stuck (flag 1.0), the others free.

        Without ground: zeros (the kernel does not read it).
        """
        r = np.ascontiguousarray(self._positions(r, "r"))
        state = np.zeros((self.n_nodes, self.dim + 1))
        if self.ground is not None:
            kernel.contact_state_at(r, self.contact, state)
        return state

    def penetration(self, r: np.ndarray) -> np.ndarray:
        """(n,) depth in m of each node sphere below the ground plane (<= 0: no contact;
        -inf without ground)."""
        r = self._positions(r, "r")
        if self.ground is None:
            return np.full(self.n_nodes, -np.inf)
        return self.ground.height + self.structure.node_radius - r[:, -1]

    def in_contact(self, r: np.ndarray) -> np.ndarray:
        """(n,) bool: which node spheres touch the ground (penetration > 0)."""
        return self.penetration(r) > 0.0

    def contact_forces(
        self, r: np.ndarray, v: np.ndarray | None = None, contact_state: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(normal (n,) N, tangential (n, dim - 1) N): the ground's force on each node at
        (r, v) (v default 0) with ``contact_state`` (default :meth:`initial_contact_state`)."""
        r = np.ascontiguousarray(self._positions(r, "r"))
        v = np.zeros_like(r) if v is None else np.ascontiguousarray(self._positions(v, "v"))
        state = self._contact_state(r, contact_state)
        forces = kernel.contact_forces(r, v, self.contact, state)
        return forces[:, -1].copy(), forces[:, :-1].copy()

    def _contact_state(self, r: np.ndarray, contact_state: np.ndarray | None) -> np.ndarray:
        if contact_state is None:
            return self.initial_contact_state(r)
        state = np.ascontiguousarray(contact_state, dtype=float)
        if state.shape != (self.n_nodes, self.dim + 1) or not np.all(np.isfinite(state)):
            raise ValueError(
                f"contact_state must be finite with shape ({self.n_nodes}, {self.dim + 1}) "
                f"(anchors, stuck flag), got {state.shape}"
            )
        return state

    def member_vectors(self, r: np.ndarray) -> np.ndarray:
        """(m, dim) member vectors delta_ij = r_j - r_i."""
        r = self._positions(r, "r")
        return r[self.pj] - r[self.pi]

    def member_forces(
        self, r: np.ndarray, v: np.ndarray | None = None, u: np.ndarray | None = None
    ) -> np.ndarray:
        """(m, dim) member forces f (on the j end), N."""
        r = self._positions(r, "r")
        v = np.zeros_like(r) if v is None else self._positions(v, "v")
        return kernel.member_forces(
            r[self.pj] - r[self.pi], v[self.pj] - v[self.pi], self.law, self.rest_lengths(u)
        )

    def accelerations(
        self,
        r: np.ndarray,
        v: np.ndarray | None = None,
        u: np.ndarray | None = None,
        contact_state: np.ndarray | None = None,
    ) -> np.ndarray:
        """Node accelerations (n, dim) in m/s^2 (eq. 2 with gravity, external forces and
        the ground, whose state defaults to :meth:`initial_contact_state` of r)."""
        r = np.ascontiguousarray(self._positions(r, "r"))
        v = np.zeros_like(r) if v is None else np.ascontiguousarray(self._positions(v, "v"))
        state = self._contact_state(r, contact_state)
        out = np.empty_like(r)
        kernel.accelerations(
            r,
            v,
            self.law,
            self.rest_lengths(u),
            self.inv_mass,
            self.external_forces,
            self.gravity,
            self.contact,
            state,
            out,
        )
        return out

    def minimal_derivative(self, x: np.ndarray, u: np.ndarray | None = None) -> np.ndarray:
        """x' = F(x, u) = [z_dot, z''] (2 n_z,) in minimal coordinates (eq. 14)."""
        x = self._vector(x, self.state_dim, "x")
        z, z_dot = x[: self.n_z], x[self.n_z :]
        delta = (self.member_map @ z).reshape(self.n_members, self.dim)
        rate = (self.member_map @ z_dot).reshape(self.n_members, self.dim)
        f = kernel.member_forces(delta, rate, self.law, self.rest_lengths(u))
        z_ddot = self.force_map @ f.ravel() + self.dynamics_map @ self.flatten(self.external_forces)
        return np.concatenate([z_dot, z_ddot])

    def com_acceleration(self) -> np.ndarray:
        """(dim,) centre-of-mass acceleration: sum of external forces / M + g (free space:
        without the ground's reaction)."""
        if self.ground is not None:
            raise ValueError("com_acceleration is the free-space one; with ground it depends on r")
        return self.external_forces.sum(axis=0) / self.masses.sum() + self.gravity

    def acceleration_jacobians(
        self,
        r: np.ndarray,
        v: np.ndarray | None = None,
        u: np.ndarray | None = None,
        contact_state: np.ndarray | None = None,
        contact: bool = True,
    ) -> tuple[np.ndarray, np.ndarray]:
        """(d a / d r, d a / d v), each (n, dim, n, dim) in 1/s^2 and 1/s: the exact
        derivatives of :meth:`accelerations` at node positions r, velocities v (default 0),
        rest-length change u: the members' forces and, with ground and ``contact``, the
        contact forces at ``contact_state`` ((n, dim + 1), default the fresh one of r:
        anchors at the nodes, touching nodes stuck) with its anchors, flags and contact
        set held (``kernel.contact_acceleration_jacobians``)."""
        r = np.ascontiguousarray(self._positions(r, "r"))
        v = np.zeros_like(r) if v is None else np.ascontiguousarray(self._positions(v, "v"))
        n, dim = self.n_nodes, self.dim
        pi, pj = self.pi, self.pj
        jd, jv, _ = kernel.member_jacobians(
            r[pj] - r[pi], v[pj] - v[pi], self.law, self.rest_lengths(u)
        )
        da_dr = np.zeros((n, dim, n, dim))
        da_dv = np.zeros_like(da_dr)
        for m in range(self.n_members):
            a, c = pi[m], pj[m]
            for node, sign in ((c, 1.0), (a, -1.0)):
                scale = sign * self.inv_mass[node]
                da_dr[node, :, c] += scale * jd[m]
                da_dr[node, :, a] -= scale * jd[m]
                da_dv[node, :, c] += scale * jv[m]
                da_dv[node, :, a] -= scale * jv[m]
        if self.contact is None or not contact:
            return da_dr, da_dv
        state = self._contact_state(r, contact_state)
        cr, cv = kernel.contact_acceleration_jacobians(
            r, v, self.contact, state, self.inv_mass, False
        )
        return da_dr + cr.reshape(n, dim, n, dim), da_dv + cv.reshape(n, dim, n, dim)

    def linearize(
        self, r: np.ndarray, v: np.ndarray | None = None, u: np.ndarray | None = None
    ) -> Linearization:
        """Analytic linearisation at node positions r, velocities v (default 0), control u.

        A = [[0, I], [N^T D H^-1 D^T (df/d delta) N, N^T D H^-1 D^T (df/d delta_dot) N]]
        (eq. 16 corrected), B = [0; N^T D H^-1 D^T df/d rho], c = F(x0, u0) - A x0 - B u0.
        """
        r = self._positions(r, "r")
        v = np.zeros_like(r) if v is None else self._positions(v, "v")
        u0 = np.zeros(self.n_controls) if u is None else self.check_control(u)
        jd, jv, jr = kernel.member_jacobians(
            r[self.pj] - r[self.pi], v[self.pj] - v[self.pi], self.law, self.rest_lengths(u0)
        )
        x0 = self.state(r, v)
        n_z = self.n_z
        A = np.zeros((2 * n_z, 2 * n_z))
        A[:n_z, n_z:] = np.eye(n_z)
        A[n_z:, :n_z] = self._through_members(jd) @ self.member_map
        A[n_z:, n_z:] = self._through_members(jv) @ self.member_map
        B = np.zeros((2 * n_z, self.n_controls))
        force_map = self.force_map.reshape(n_z, self.n_members, self.dim)
        B[n_z:] = np.einsum("zka,ka->zk", force_map, jr)[:, self.actuated]
        c = self.minimal_derivative(x0, u0) - A @ x0 - B @ u0
        return Linearization(A=A, B=B, c=c, x0=x0, u0=u0, model=self)

    def _through_members(self, blocks: np.ndarray) -> np.ndarray:
        """force_map @ blockdiag(blocks): (n_z, m*dim) for per-member (m, dim, dim) blocks."""
        force_map = self.force_map.reshape(self.n_z, self.n_members, self.dim)
        return np.einsum("zka,kab->zkb", force_map, blocks).reshape(self.n_z, -1)

    # ------------------------------------------------------------ invariants
    def energy(
        self,
        r: np.ndarray,
        v: np.ndarray,
        u: np.ndarray | None = None,
        contact_state: np.ndarray | None = None,
    ) -> float:
        """Total mechanical energy in J: kinetic + elastic (slack cables store none) +
        gravitational (-sum m_i g . r_i, zero at the origin) + the ground's springs
        (0.5 k p^2 per penetrating node, 0.5 k_t |r_t - a_t|^2 per node in contact, with
        the anchors of ``contact_state``, default :meth:`initial_contact_state`: none).

        Damping, contact damping and slip only remove energy, so along a motion this
        never rises beyond the integrator's error.
        """
        r, v = self._positions(r, "r"), self._positions(v, "v")
        length = np.linalg.norm(self.member_vectors(r), axis=1)
        stretch = length - self.rest_lengths(u)
        stretch = np.where(self.one_sided & (stretch < 0), 0.0, stretch)
        kinetic = 0.5 * np.sum(self.masses[:, None] * v**2)
        total = kinetic + 0.5 * np.sum(self.stiffness * stretch**2)
        total -= float(np.sum(self.masses * (r @ self.gravity)))
        if self.ground is not None:
            state = self._contact_state(r, contact_state)
            depth = self.penetration(r)
            touching = depth > 0
            total += 0.5 * self.ground.stiffness * np.sum(depth[touching] ** 2)
            slide = r[touching, :-1] - state[touching, :-2]
            total += 0.5 * self.ground.tangential_stiffness * np.sum(slide**2)
        return float(total)

    def linear_momentum(self, v: np.ndarray) -> np.ndarray:
        """(dim,) total linear momentum in kg m/s."""
        return self.masses @ self._positions(v, "v")

    def angular_momentum(self, r: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Angular momentum about the origin: (1,) in 2-D (z component), (3,) in 3-D."""
        r, v = self._positions(r, "r"), self._positions(v, "v")
        if self.dim == 2:
            return np.array([np.sum(self.masses * (r[:, 0] * v[:, 1] - r[:, 1] * v[:, 0]))])
        return np.sum(self.masses[:, None] * np.cross(r, v), axis=0)

    # ------------------------------------------------------------- checking
    def _positions(self, r: np.ndarray, what: str) -> np.ndarray:
        r = np.asarray(r, dtype=float)
        if r.shape != (self.n_nodes, self.dim):
            raise ValueError(f"{what} must have shape ({self.n_nodes}, {self.dim}), got {r.shape}")
        if not np.all(np.isfinite(r)):
            raise ValueError(f"{what} must be finite")
        return r

    @staticmethod
    def _vector(x: np.ndarray, size: int, what: str) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.shape != (size,):
            raise ValueError(f"{what} must have shape ({size},), got {x.shape}")
        return x

    def __repr__(self) -> str:
        return (
            f"TensegrityModel({self.structure.name!r}, pairs={self.pairs_mode!r}, "
            f"ordering={self.ordering!r}, damping={self.damping!r}, basis={self.basis!r})"
        )


def centre_of_mass(r: np.ndarray, masses: np.ndarray) -> np.ndarray:
    """Mass-weighted mean (..., dim) of node positions r (..., n, dim) with masses (n,) kg:
    the one centre-of-mass formula (velocities give its velocity).

    sum_i (m_i / sum m) r_i, the terms added over the nodes in order
    (:func:`~tenseg_gym.physics.kernel.weighted_node_sums`, one compiled pass): the
    numbers of ``np.einsum("n,...na->...a", m / m.sum(), r)`` for C-ordered r with 2 or
    3 axes (every model's; einsum's own order differs for other layouts and dim 1,
    these numbers do not depend on the layout). TypeError for complex r."""
    if np.iscomplexobj(r):
        raise TypeError("r must be real positions (or velocities), got complex values")
    r = np.asarray(r, dtype=np.float64)
    if r.ndim < 2 or r.shape[-2] != masses.shape[0]:
        raise ValueError(f"r must have shape (..., {masses.shape[0]}, dim), got {r.shape}")
    n, dim = r.shape[-2:]
    rows = np.ascontiguousarray(r).reshape(-1, n, dim)
    out = np.empty((rows.shape[0], dim))
    kernel.weighted_node_sums(rows, masses / masses.sum(), out)
    return out.reshape(r.shape[:-2] + (dim,))


def _gravity_vector(gravity: float | np.ndarray | None, dim: int) -> np.ndarray:
    if gravity is None:
        return np.zeros(dim)
    if isinstance(gravity, bool):
        raise TypeError("gravity must be None, a magnitude in m/s^2 or a vector, got a bool")
    if np.ndim(gravity) == 0:
        value = float(gravity)
        if value < 0:
            axis = "(0, 0, -9.81)" if dim == 3 else "(0, -9.81)"
            raise ValueError(
                f"gravity={value:g}: a scalar is a magnitude pulling along -{'zy'[3 - dim]}; "
                f"write gravity={-value:g} or gravity={axis.replace('9.81', f'{-value:g}')}"
            )
        out = np.zeros(dim)
        out[-1] = -value
    else:
        out = np.asarray(gravity, dtype=float)
        if out.shape != (dim,):
            raise ValueError(f"gravity must be a float or shape ({dim},), got {out.shape}")
    if not np.all(np.isfinite(out)):
        raise ValueError("gravity must be finite")
    return out


def _external(forces: np.ndarray | None, n: int, dim: int) -> np.ndarray:
    if forces is None:
        return np.zeros((n, dim))
    forces = np.ascontiguousarray(forces, dtype=float)
    if forces.shape != (n, dim) or not np.all(np.isfinite(forces)):
        raise ValueError(
            f"external_forces must be finite with shape ({n}, {dim}), got {forces.shape}"
        )
    return forces
