"""Noisy ground truth for a :class:`TensegritySystem`: the plant the estimators watch.

The truth is stepped in node positions by the compiled kernel, with random node
forces (process noise) drawn for every physics substep and sensor noise on every
reading, exactly as the environments do it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .suite import SensorSuite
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


def process_forces(system: TensegritySystem, rngs: list[np.random.Generator]) -> np.ndarray:
    """(B, substeps, n, dim) node forces in N for one sample step of B copies: the model's
    own external forces plus N(0, process_force_std^2) noise, copy b drawing from rngs[b]."""
    model = system.model
    shape = (len(rngs), system.substeps, model.n_nodes, model.dim)
    if system.process_force_std == 0:
        return np.broadcast_to(model.external_forces, shape).copy()
    noise = np.empty(shape)
    for b, rng in enumerate(rngs):
        rng.standard_normal(out=noise[b])
    return model.external_forces + system.process_force_std * noise


def rollout(
    system: TensegritySystem,
    r0: np.ndarray,
    v0: np.ndarray,
    n_steps: int,
    rng: np.random.Generator,
    controls: np.ndarray | None = None,
) -> Rollout:
    """Simulate ``n_steps`` sample steps from (r0, v0) (n, dim) with noise from ``rng``.

    controls: None (zeros) or (n_steps, dim_u) rest-length changes in m.
    """
    model = system.model
    u = np.zeros((n_steps, system.dim_u)) if controls is None else np.asarray(controls, float)
    if u.shape != (n_steps, system.dim_u):
        raise ValueError(f"controls must have shape ({n_steps}, {system.dim_u}), got {u.shape}")
    r = np.ascontiguousarray(model._positions(r0, "r0"))[None].copy()
    v = np.ascontiguousarray(model._positions(v0, "v0"))[None].copy()
    rs, vs = [r[0].copy()], [v[0].copy()]
    for k in range(n_steps):
        forces = process_forces(system, [rng])
        model.step_batch(
            r, v, model.check_control(u[k]), system.physics_dt, substeps=system.substeps,
            forces=forces, integrator=system.integrator,
        )  # fmt: skip
        rs.append(r[0].copy())
        vs.append(v[0].copy())
    r_all, v_all = np.array(rs), np.array(vs)
    x = np.array([system.state(ri, vi) for ri, vi in zip(r_all, v_all, strict=True)])
    sensor = system.sensor
    if isinstance(sensor, SensorSuite) or getattr(sensor, "uses_control", False):
        # read step by step: under the control held when read (zero at k = 0), at the
        # suite's rates (NaN when not sampled), with the episode's constant offsets
        suite = sensor if isinstance(sensor, SensorSuite) else SensorSuite([sensor])
        offset = suite.draw_offset(model, rng)
        held = np.vstack([np.zeros((1, system.dim_u)), u])
        y = np.array([
            suite.measure(model, r_all[k], v_all[k], rng, u=held[k], step=k, dt=system.dt,
                          offset=offset)
            for k in range(n_steps + 1)
        ])  # fmt: skip
    else:
        y = sensor.measure(model, r_all, v_all, rng)
    return Rollout(x=x, y=y, r=r_all, v=v_all, u=u)
