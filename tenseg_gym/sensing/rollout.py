"""Noisy ground truth for a :class:`TensegritySystem`: the plant the estimators watch.

The truth is stepped in node positions by the compiled kernel, with random node
forces (process noise) drawn for every physics substep and sensor noise on every
reading, exactly as the environments do it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..physics.model import ForceNoise
from ..physics.philox import draw_key
from .suite import as_suite
from .system import TensegritySystem


@dataclass(frozen=True)
class Rollout:
    """``x`` (T+1, dim_x) true states, ``y`` (T+1, dim_y) noisy readings, ``r``, ``v``
    (T+1, n, dim) node positions and velocities, ``u`` (T, dim_u) controls; row k of
    ``y`` is read at the state of row k."""

    x: np.ndarray
    y: np.ndarray
    r: np.ndarray
    v: np.ndarray
    u: np.ndarray
    #: (T+1, n, dim + 1) the ground contact state after each step (row 0: the fresh
    #: state of r0), carried from step to step as the envs carry it; None without ground
    contact_state: np.ndarray | None = None


def process_forces(system: TensegritySystem, keys: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """(B, substeps, n, dim) node forces in N for one sample step of B copies: the model's
    own external forces plus N(0, process_force_std^2) noise.

    Copy b draws from the counter-based generator (:mod:`tenseg_gym.physics.philox`)
    under its key ``keys[b]`` ((B, 2) uint64) at sample step ``steps[b]`` ((B,) int), in
    one compiled call for the batch; its forces depend on nothing else.
    """
    model = system.model
    keys = np.asarray(keys, dtype=np.uint64).reshape(-1, 2)
    if system.process_force_std == 0:
        shape = (keys.shape[0], system.substeps, model.n_nodes, model.dim)
        return np.broadcast_to(model.external_forces, shape).copy()
    return model.noisy_forces(force_noise(system, keys, steps), system.substeps)


def force_noise(system: TensegritySystem, keys: np.ndarray, steps: np.ndarray) -> ForceNoise:
    """The node-force noise of :func:`process_forces` as a ``ForceNoise``, for
    ``TensegrityModel.step_batch`` to draw in the kernel's threads (the same numbers)."""
    return ForceNoise(keys, steps, system.process_force_std)


def rollout(
    system: TensegritySystem,
    r0: np.ndarray,
    v0: np.ndarray,
    n_steps: int,
    rng: np.random.Generator,
    controls: np.ndarray | None = None,
) -> Rollout:
    """Simulate ``n_steps`` sample steps from (r0, v0) (n, dim) with noise from ``rng``
    (the node forces from a key drawn from it, as an env episode draws them).

    controls: None (zeros) or (n_steps, dim_u) rest-length changes in m.
    """
    model = system.model
    u = np.zeros((n_steps, system.dim_u)) if controls is None else np.asarray(controls, float)
    if u.shape != (n_steps, system.dim_u):
        raise ValueError(f"controls must have shape ({n_steps}, {system.dim_u}), got {u.shape}")
    r = np.ascontiguousarray(model._positions(r0, "r0"))[None].copy()
    v = np.ascontiguousarray(model._positions(v0, "v0"))[None].copy()
    rs, vs = [r[0].copy()], [v[0].copy()]
    contact = None
    if model.ground is not None:  # carried over the steps (anchors, stuck flags)
        contact = model.initial_contact_state(r[0])[None].copy()
        cs = [contact[0].copy()]
    key = draw_key(rng)[None]
    for k in range(n_steps):
        forces = process_forces(system, key, np.array([k]))
        model.step_batch(
            r, v, model.check_control(u[k]), system.physics_dt, substeps=system.substeps,
            forces=forces, integrator=system.integrator, contact_state=contact,
        )  # fmt: skip
        rs.append(r[0].copy())
        vs.append(v[0].copy())
        if contact is not None:
            cs.append(contact[0].copy())
    r_all, v_all = np.array(rs), np.array(vs)
    c_all = None if contact is None else np.array(cs)
    x = np.array([system.state(ri, vi) for ri, vi in zip(r_all, v_all, strict=True)])
    suite = as_suite(system.sensor, model)
    if suite is not None:
        # read step by step as the envs read (SensorSuite.read, from the episode's key):
        # under the control held when read (zero at k = 0), at the suite's rates (NaN
        # when not sampled), with the episode's constant offsets
        held = np.vstack([np.zeros((1, system.dim_u)), u])
        steps = np.arange(n_steps + 1)
        keys = np.repeat(key, n_steps + 1, axis=0)
        y = suite.read(model, r_all, v_all, keys, steps, system.dt, u=held, contact_state=c_all)
    else:
        y = system.sensor.measure(model, r_all, v_all, rng)
    return Rollout(x=x, y=y, r=r_all, v=v_all, u=u, contact_state=c_all)
