"""Time integration of a :class:`TensegrityModel` in node positions (eq. 2).

Fixed-step integrators run inside the compiled kernel; the adaptive one hands the same
kernel's accelerations to ``scipy.integrate.solve_ivp``.
"""

from __future__ import annotations

import numbers
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from . import kernel
from .contact import Ground
from .model import TensegrityModel
from .stability import check_time_step

Integrator = Literal["rk4", "symplectic-euler", "adaptive"]
INTEGRATORS: tuple[str, ...] = ("rk4", "symplectic-euler", "adaptive")
Form = Literal["node-position", "node-distance"]
#: a recorded state farther than this many structure sizes from the origin has diverged
DIVERGENCE_SCALE = 1.0e3


@dataclass(frozen=True)
class Trajectory:
    """A simulated motion: ``t`` (T,) s, ``r`` (T, n, dim) m, ``v`` (T, n, dim) m/s;
    with ground, ``contact_state`` (n, dim + 1) is the contact state at the end (to
    continue the motion), and ``contact_states`` (T, n, dim + 1) the recorded ones."""

    t: np.ndarray
    r: np.ndarray
    v: np.ndarray
    contact_state: np.ndarray | None = None
    contact_states: np.ndarray | None = None

    def states(self, model: TensegrityModel) -> np.ndarray:
        """(T, 2 n_z) minimal states x = [z, z_dot] along the trajectory."""
        return np.array([model.state(r, v) for r, v in zip(self.r, self.v, strict=True)])


Controls = np.ndarray | Callable[[float], np.ndarray] | None


def simulate(
    model: TensegrityModel,
    r0: np.ndarray,
    v0: np.ndarray | None,
    t_final: float,
    dt: float,
    integrator: Integrator = "rk4",
    controls: Controls = None,
    record_every: int = 1,
    rtol: float = 1e-9,
    atol: float = 1e-12,
    form: Form = "node-position",
    ground: Ground | None = None,
    contact_state: np.ndarray | None = None,
) -> Trajectory:
    """Simulate from node positions r0 (n, dim) and velocities v0 (n, dim) (None = rest).

    Args:
        t_final: end time in s; the run takes round(t_final / dt) steps of ``dt`` s.
        integrator: ``"rk4"`` (classic fixed step), ``"symplectic-euler"`` (semi-implicit:
            v first, then r with the new v) or ``"adaptive"`` (``solve_ivp`` DOP853 with
            ``rtol``/``atol``, reported on the same grid).
        controls: None (u = 0); a (k,) constant rest-length change; a (steps, k) table,
            row s held over step s; or a callable ``u(t)`` evaluated at each step start.
        record_every: keep every ``record_every``-th state (T = steps // record_every + 1).
        form: ``"node-position"`` integrates eq. 2 in the compiled kernel (fast);
            ``"node-distance"`` integrates x = [z, z_dot] by eq. 14 (NumPy, for checking)
            and moves the centre of mass by M r_C'' = sum F_ext + M g.
        ground: simulate on this ground (``model.with_ground(ground)``); default the
            model's own (None: free space). Needs a fixed-step integrator and the
            node-position form (the contact state changes once per step).
        contact_state: (n, dim + 1) contact state at the start (default
            ``model.initial_contact_state(r0)``: anchors where the nodes are).
    """
    if ground is not None:
        if model.ground is not None and model.ground != ground:
            raise ValueError("simulate: the model already has a different ground")
        model = model.with_ground(ground)
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator must be one of {INTEGRATORS}, got {integrator!r}")
    if not (_is_real(dt) and np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
    check_time_step(model, float(dt), integrator, "simulate: dt")
    if not (np.isfinite(t_final) and t_final >= 0):
        raise ValueError(f"t_final must be >= 0 s, got {t_final!r}")
    if int(record_every) < 1:
        raise ValueError(f"record_every must be >= 1, got {record_every!r}")
    record_every = int(record_every)
    n_steps = int(round(t_final / dt))
    r0 = np.ascontiguousarray(model._positions(r0, "r0"))
    v0 = np.zeros_like(r0) if v0 is None else np.ascontiguousarray(model._positions(v0, "v0"))
    table = _control_table(model, controls, n_steps, dt)
    t = np.arange(n_steps // record_every + 1) * dt * record_every

    if model.ground is not None and (integrator == "adaptive" or form != "node-position"):
        raise ValueError(
            "simulate: ground contact needs integrator 'rk4' or 'symplectic-euler' and "
            f"form='node-position' (got {integrator!r}, {form!r})"
        )
    if form == "node-distance":
        r, v = _node_distance(model, r0, v0, t, n_steps, dt, integrator, table, record_every)
        return Trajectory(t=t, r=r, v=v)
    if form != "node-position":
        raise ValueError(f"form must be 'node-position' or 'node-distance', got {form!r}")
    if integrator == "adaptive":
        if n_steps == 0:
            return Trajectory(t=t, r=r0[None].copy(), v=v0[None].copy())
        r, v = _adaptive(model, r0, v0, t, table, dt, rtol, atol)
        return Trajectory(t=t, r=r, v=v)
    method = kernel.METHODS[integrator]
    cstate = model._contact_state(r0, contact_state).copy()
    if model.ground is None:
        r, v = kernel.integrate(
            r0, v0, n_steps, float(dt), method, model.law, model.rest_length, model.inv_mass,
            model.external_forces, model.gravity, model.contact, cstate, model.actuated,
            table, record_every,
        )  # fmt: skip
        _check_bounded(model, t, r, v)
        return Trajectory(t=t, r=r, v=v)
    # with ground, record the contact state too: integrate chunk by chunk
    r, v, states = [r0.copy()], [v0.copy()], [cstate.copy()]
    ri, vi = r0.copy(), v0.copy()
    for chunk in range(n_steps // record_every):
        rows = table[min(chunk * record_every, table.shape[0] - 1) :]
        rows = rows[:record_every] if table.shape[0] > 1 else rows
        rh, vh = kernel.integrate(
            ri, vi, record_every, float(dt), method, model.law, model.rest_length,
            model.inv_mass, model.external_forces, model.gravity, model.contact, cstate,
            model.actuated, np.ascontiguousarray(rows), record_every,
        )  # fmt: skip
        ri, vi = rh[-1], vh[-1]
        r.append(ri)
        v.append(vi)
        states.append(cstate.copy())
    r, v = np.array(r), np.array(v)
    _check_bounded(model, t, r, v)
    return Trajectory(t=t, r=r, v=v, contact_state=cstate, contact_states=np.array(states))


def _is_real(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _check_bounded(model: TensegrityModel, t: np.ndarray, r: np.ndarray, v: np.ndarray) -> None:
    """RuntimeError at the first recorded state that is non-finite or farther than
    DIVERGENCE_SCALE structure sizes from the origin (a motion that blew up)."""
    size = float(np.ptp(model.structure.nodes, axis=0).max()) or 1.0
    limit = DIVERGENCE_SCALE * max(size, float(np.abs(r[0]).max()))
    bad = ~(np.isfinite(r).all(axis=(1, 2)) & np.isfinite(v).all(axis=(1, 2)))
    bad |= np.abs(np.nan_to_num(r, nan=np.inf)).max(axis=(1, 2)) > limit
    if bad.any():
        k = int(np.argmax(bad))
        raise RuntimeError(
            f"simulate: the state diverged at t = {t[k]:.4g} s (non-finite, or a node "
            f"farther than {limit:.3g} m from the origin); the step passed the stability "
            "check, so the motion itself (forces, initial speeds, controls) blew up"
        )


def _control_table(
    model: TensegrityModel, controls: Controls, n_steps: int, dt: float
) -> np.ndarray:
    k = model.n_controls
    if controls is None:
        return np.zeros((1, k))
    if callable(controls):
        rows = [model.check_control(controls(s * dt)) for s in range(max(n_steps, 1))]
        return np.ascontiguousarray(rows, dtype=float).reshape(-1, k)
    table = np.asarray(controls, dtype=float)
    if table.shape == (k,):
        return model.check_control(table)[None, :].copy()
    if table.ndim != 2 or table.shape[1] != k or table.shape[0] < n_steps:
        raise ValueError(
            f"controls must be None, shape ({k},), shape (steps >= {n_steps}, {k}) or a "
            f"callable u(t); got shape {table.shape}"
        )
    if not np.all(np.isfinite(table)):
        raise ValueError("controls must be finite")
    bad = np.flatnonzero(np.any(table[:n_steps] <= -model.rest_length[model.actuated], axis=1))
    if bad.size:  # a rest length <= 0: the model's check names the member
        model.check_control(table[bad[0]])
    return np.ascontiguousarray(table)


def _adaptive(model, r0, v0, t, table, dt, rtol, atol):
    from scipy.integrate import solve_ivp  # only this path needs it (slow to import)

    n, dim = r0.shape
    size = n * dim

    def rhs(time: float, y: np.ndarray) -> np.ndarray:
        row = min(int(time / dt), table.shape[0] - 1)
        r = y[:size].reshape(n, dim)
        v = y[size:].reshape(n, dim)
        a = model.accelerations(r, v, table[row])
        return np.concatenate([y[size:], a.ravel()])

    solution = solve_ivp(
        rhs,
        (0.0, float(t[-1])),
        np.concatenate([r0.ravel(), v0.ravel()]),
        method="DOP853",
        t_eval=t,
        rtol=rtol,
        atol=atol,
        max_step=dt if table.shape[0] > 1 else np.inf,
    )
    if not solution.success:
        raise RuntimeError(f"solve_ivp failed: {solution.message}")
    y = solution.y.T
    return y[:, :size].reshape(-1, n, dim), y[:, size:].reshape(-1, n, dim)


def _node_distance(model, r0, v0, t, n_steps, dt, integrator, table, record_every):
    """Integrate x = [z, z_dot] by eq. 14; r = r_C + position_map z."""

    def control(step: int) -> np.ndarray:
        return table[min(step, table.shape[0] - 1)]

    x = model.state(r0, v0)
    n_z = model.n_z
    states = [x]
    if integrator == "adaptive":
        from scipy.integrate import solve_ivp

        def rhs(time: float, y: np.ndarray) -> np.ndarray:
            return model.minimal_derivative(y, control(int(time / dt)))

        solution = solve_ivp(rhs, (0.0, float(t[-1])), x, method="DOP853", t_eval=t, rtol=1e-10)
        states = list(solution.y.T)
    else:
        for s in range(n_steps):
            u = control(s)
            if integrator == "rk4":
                k1 = model.minimal_derivative(x, u)
                k2 = model.minimal_derivative(x + 0.5 * dt * k1, u)
                k3 = model.minimal_derivative(x + 0.5 * dt * k2, u)
                k4 = model.minimal_derivative(x + dt * k3, u)
                x = x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            else:
                z_dot = x[n_z:] + dt * model.minimal_derivative(x, u)[n_z:]
                x = np.concatenate([x[:n_z] + dt * z_dot, z_dot])
            if (s + 1) % record_every == 0:
                states.append(x)
    com0, com_v0, com_a = model.com(r0), model.com(v0), model.com_acceleration()
    r, v = [], []
    for time, state in zip(t, states, strict=True):
        com = com0 + com_v0 * time + 0.5 * com_a * time**2
        ri, vi = model.positions_from_state(state, com, com_v0 + com_a * time)
        r.append(ri)
        v.append(vi)
    return np.array(r), np.array(v)
