"""Estimation on tensegrity systems: Jacobians, process noise, the paper's linear case,
consistency (ANEES) near equilibrium, slack cables, covariance health, dropouts and
observability."""

import re

import numpy as np
import pytest
from scipy.stats import chi2

import tenseg_gym as tg
from estimators import (
    anees,
    anees_band,
    as_nonlinear,
    discretize,
    make_estimator,
    nees,
    observability,
    rmse,
)
from estimators.systems import LinearSystem
from tenseg_gym.sensing import (
    CableLengthSensor,
    NodeDistanceSensor,
    NodePositionSensor,
    TensegritySystem,
)
from tenseg_gym.sensing.rollout import rollout

ESTIMATORS = ["luenberger", "kalman", "ekf", "ukf"]


def _system(name="x", sensor=None, **options):
    ordering = options.pop("ordering", "node-major")
    model = tg.TensegrityModel(tg.load_structure(name), ordering=ordering)
    return TensegritySystem(model, options.pop("dt", 0.01), sensor, **options)


def _fd_jacobian(fun, x0, eps):
    cols = []
    for c in range(x0.size):
        e = np.zeros_like(x0)
        e[c] = eps
        cols.append((fun(x0 + e) - fun(x0 - e)) / (2 * eps))
    return np.array(cols).T


def _rel(a, b):
    return np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-300)


# ------------------------------------------------------------------ 1. Jacobians
SENSORS = {
    "all-distances-rates": lambda: NodeDistanceSensor(pairs="all", rates=True),
    "cable-length": lambda: CableLengthSensor(),
    "node-position": lambda: NodePositionSensor(),
}


@pytest.mark.parametrize("name", ["x", "prism"])
@pytest.mark.parametrize("ordering", ["node-major", "axis-major"])
@pytest.mark.parametrize("integrator", ["rk4", "symplectic-euler"])
@pytest.mark.parametrize("sensor", list(SENSORS))
def test_F_G_H_match_finite_differences(name, ordering, integrator, sensor, rng):
    system = _system(name, SENSORS[sensor](), ordering=ordering, substeps=3, integrator=integrator)
    for _ in range(2):
        x = system.reference_state.copy()
        x[: system.n_z] += 0.005 * rng.standard_normal(system.n_z)
        x[system.n_z :] += 0.02 * rng.standard_normal(system.dim_x - system.n_z)
        u = 0.002 * rng.standard_normal(system.dim_u)
        F_fd = _fd_jacobian(lambda xx, u=u: system.f(xx, u), x, 1e-6)
        G_fd = _fd_jacobian(lambda uu, x=x: system.f(x, uu), u, 1e-6)
        H_fd = _fd_jacobian(system.h, x, 1e-6)
        assert _rel(system.F(x, u), F_fd) <= 1e-6
        assert _rel(system.G(x, u), G_fd) <= 1e-6
        assert _rel(system.H(x), H_fd) <= 1e-6
        lin = system.linearize(x, u)
        np.testing.assert_allclose(lin.A @ x + lin.B @ u + lin.c, system.f(x, u), atol=1e-12)


def test_batched_f_and_h_agree_with_single(rng):
    system = _system("prism", CableLengthSensor(), substeps=4)
    X = system.reference_state + 0.01 * rng.standard_normal((7, system.dim_x))
    u = 0.001 * rng.standard_normal(system.dim_u)
    np.testing.assert_allclose(
        system.f_batch(X, u), [system.f(x, u) for x in X], rtol=1e-12, atol=1e-13
    )
    np.testing.assert_allclose(system.h_batch(X), [system.h(x) for x in X], rtol=1e-12)


# ---------------------------------------------------------------------- 2. Q
@pytest.mark.slow
@pytest.mark.parametrize("sensor", [None, NodePositionSensor()])
def test_Q_matches_monte_carlo_of_the_injected_noise(sensor, rng):
    system = _system("x", sensor, substeps=5, process_force_std=0.2)
    model, N = system.model, 6000
    r = np.broadcast_to(np.array(model.structure.nodes), (N, model.n_nodes, model.dim)).copy()
    v = np.zeros_like(r)
    forces = model.external_forces + system.process_force_std * rng.standard_normal(
        (N, system.substeps, model.n_nodes, model.dim)
    )
    model.step_batch(
        r, v, None, system.physics_dt, substeps=system.substeps, forces=forces,
        integrator=system.integrator,
    )  # fmt: skip
    x_next = np.array([system.state(ri, vi) for ri, vi in zip(r, v, strict=True)])
    mean = system.f(system.reference_state, np.zeros(system.dim_u))
    # whiten with the model's Q: the samples must then have identity covariance
    L = np.linalg.cholesky(system.Q)
    w = np.linalg.solve(L, (x_next - mean).T).T
    n = system.dim_x
    S = w.T @ w / N
    # E||S - I||_F^2 = n (n + 1) / N for Gaussian samples with known mean
    assert np.linalg.norm(S - np.eye(n)) < 3.0 * np.sqrt(n * (n + 1) / N)
    # total: sum ||w||^2 ~ chi2(N n)
    total = np.sum(w**2)
    assert chi2.ppf(0.001, N * n) < total < chi2.ppf(0.999, N * n)
    # the noise scale enters squared
    half = _system("x", sensor, substeps=5, process_force_std=0.1)
    floor = 1e-12 * np.eye(n)
    np.testing.assert_allclose(4 * (half.Q - floor), system.Q - floor, rtol=1e-6, atol=1e-15)


def _monte_carlo_step_at_rest(system, rng, N=4000):
    """(N, dim_x) states one control step after the resting reference, the envs'
    contact law and node-force noise, and the noise-free step's state (dim_x,)."""
    model = system.model
    r0, v0 = system.positions(system.reference_state)
    r = np.broadcast_to(r0, (N, *r0.shape)).copy()
    v = np.broadcast_to(v0, (N, *v0.shape)).copy()
    contact = np.broadcast_to(model.initial_contact_state(r0), (N, model.n_nodes, model.dim + 1))
    contact = contact.copy()
    shape = (N, system.substeps, model.n_nodes, model.dim)
    forces = model.external_forces + system.process_force_std * rng.standard_normal(shape)
    model.step_batch(
        r, v, None, system.physics_dt, substeps=system.substeps, forces=forces,
        integrator=system.integrator, contact_state=contact,
    )  # fmt: skip
    return system.states(r, v), system.f(system.reference_state, np.zeros(system.dim_u))


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason=(
        "Q on the ground is built from the members' linearisation only (TensegritySystem "
        "docstring): at rest it overstates the one-step spread (measured 2026-12-22: the "
        "whitened samples' mean square 0.967 on IcosahedronRoll-v0 and 0.611 on "
        "PrismRoll-v0 against the band 0.99-1.01, on the centre of mass's rows 0.86 and "
        "0.52), since the ground's springs hold what Q lets wander; the anchored filters "
        "use TensegritySystem.ground_process_noise instead (the test below)"
    ),
)
@pytest.mark.parametrize("env_id", ["TensegGym/IcosahedronRoll-v0", "TensegGym/PrismRoll-v0"])
def test_Q_on_the_ground_matches_monte_carlo_at_rest(env_id, rng):
    """As the test above, for a robot resting on the ground (the envs' own system and
    reference state, the touching end caps stuck, the physics' contact law)."""
    import gymnasium as gym

    system = gym.make(env_id).unwrapped.control_view().system
    X, mean = _monte_carlo_step_at_rest(system, rng)
    N = X.shape[0]
    w = np.linalg.solve(np.linalg.cholesky(system.Q), (X - mean).T).T
    n = system.dim_x
    S = w.T @ w / N
    assert np.linalg.norm(S - np.eye(n)) < 3.0 * np.sqrt(n * (n + 1) / N)
    assert chi2.ppf(0.001, N * n) < np.sum(w**2) < chi2.ppf(0.999, N * n)


@pytest.mark.slow
def test_ground_process_noise_matches_monte_carlo_at_rest(rng):
    """``TensegritySystem.ground_process_noise`` (the members and the ground's springs at
    the resting contact set, what the anchored filters use): on IcosahedronRoll-v0, whose
    end caps do not slip at rest, the one-step spread whitened by it has the identity's
    covariance to the test above's Frobenius bound, which the members-only Q misses; on
    PrismRoll-v0 (feet that slip now and then) it is far closer than Q in mean square."""
    import gymnasium as gym

    for env_id in ("TensegGym/IcosahedronRoll-v0", "TensegGym/PrismRoll-v0"):
        system = gym.make(env_id).unwrapped.control_view().system
        X, mean = _monte_carlo_step_at_rest(system, rng)
        n, N = system.dim_x, X.shape[0]
        fit = {}
        for name, Q in (("members", system.Q), ("ground", system.ground_process_noise())):
            w = np.linalg.solve(np.linalg.cholesky(Q), (X - mean).T).T
            fit[name] = (np.linalg.norm(w.T @ w / N - np.eye(n)), np.sum(w**2) / (N * n))
        bound = 3.0 * np.sqrt(n * (n + 1) / N)
        if env_id == "TensegGym/IcosahedronRoll-v0":
            assert fit["ground"][0] < bound < fit["members"][0], fit
        assert abs(1 - fit["ground"][1]) < 0.1 * abs(1 - fit["members"][1]) + 0.02, fit


# --------------------------------------------------- 3. the paper's linear case
def _paper_plant(dt):
    structure = tg.load_structure("x-paper")
    model = tg.TensegrityModel(structure, pairs="all", ordering="node-major", damping="vector")
    system = TensegritySystem(model, dt, NodeDistanceSensor())  # delta_12
    lin = system.continuous_linearization()
    n, p = lin.dim_x, lin.dim_y
    return LinearSystem(
        A=lin.A, B=lin.B, C=lin.C, c=lin.c, d=lin.d, Q=100 * np.eye(n), R=2 * np.eye(p)
    )


@pytest.mark.parametrize("name", ESTIMATORS)
def test_paper_linear_case_error_goes_to_zero(name):
    dt, steps = 0.01, 3000
    plant_c = _paper_plant(dt)
    plant = discretize(plant_c, dt)
    # truth starts at the linearisation point (the given X, not an equilibrium: c != 0)
    x = _system("x-paper", NodeDistanceSensor()).reference_state.copy()
    e0 = np.full(plant.dim_x, 0.03)
    if name in ("ekf", "ukf"):
        est = make_estimator(name, as_nonlinear(plant), x0=x + e0, P0=0.03**2 * np.eye(12))
    else:
        est = make_estimator(name, plant_c, dt=dt, x0=x + e0)
    u = np.zeros(plant.dim_u)
    errors = []
    for _ in range(steps):
        est.update(plant.C @ x + plant.d)
        errors.append(np.linalg.norm(est.x_post - x))
        est.predict(u)
        x = plant.A @ x + plant.B @ u + plant.c
    errors = np.array(errors)
    assert errors[-1] < 1e-3 * np.linalg.norm(e0)
    assert np.all(np.isfinite(errors))


# ----------------------------------------- 4. consistency near equilibrium
def _monte_carlo(system, P0, names, runs, steps, seed):
    x_eq = system.reference_state
    Lp = np.linalg.cholesky(P0)
    out = {k: {"nees": [], "err": []} for k in names}
    rng = np.random.default_rng(seed)
    for _ in range(runs):
        x0 = x_eq + Lp @ rng.standard_normal(x_eq.size)
        r0, v0 = system.positions(x0)
        truth = rollout(system, r0, v0, steps, rng)
        for name in names:
            est = make_estimator(name, system, x0=x_eq, P0=P0)
            e, Ps = [], []
            for k in range(steps + 1):
                est.step(np.zeros(system.dim_u), truth.y[k])
                e.append(est.x_post - truth.x[k])
                Ps.append(est.P_post)
            e = np.array(e)
            out[name]["nees"].append(nees(e, np.array(Ps)))
            out[name]["err"].append(e)
    return out


@pytest.mark.slow
def test_ekf_consistent_near_equilibrium_and_ukf_agrees():
    sensor = NodeDistanceSensor(pairs=[(0, 1), (0, 2)], noise_std=0.002)
    system = _system("x", sensor, substeps=5, process_force_std=0.2)
    P0 = np.diag([0.01**2] * 6 + [0.05**2] * 6)
    runs, steps = 50, 100
    res = _monte_carlo(system, P0, ["ekf", "ukf"], runs, steps, seed=7)
    lo, hi = anees_band(system.dim_x, runs)
    per_step = anees(np.array(res["ekf"]["nees"]))  # (T+1,)
    inside = np.mean((per_step >= lo) & (per_step <= hi))
    print(f"EKF ANEES mean {per_step.mean():.2f} band [{lo:.2f}, {hi:.2f}] inside {inside:.1%}")
    assert lo <= per_step.mean() <= hi
    assert inside >= 0.85
    ekf_rmse = rmse(np.array(res["ekf"]["err"]))
    ukf_rmse = rmse(np.array(res["ukf"]["err"]))
    print(f"RMSE EKF {ekf_rmse:.5g} UKF {ukf_rmse:.5g}")
    assert abs(ukf_rmse - ekf_rmse) <= 0.05 * ekf_rmse


# --------------------------------------------------- 5. large deformations
def test_ekf_beats_steady_state_kalman_when_cables_go_slack():
    # CableLengthSensor alone cannot see the rigid rotation, a marginally stable mode, so
    # no steady-state (DARE) gain exists for it; the two node-distance vectors make the
    # pair detectable. The nonlinearity here is the slack cables.
    sensor = NodeDistanceSensor(pairs=[(0, 1), (0, 2)], noise_std=0.002)
    system = _system("x", sensor, substeps=5, process_force_std=0.05)
    model, x_eq, n = system.model, system.reference_state, system.dim_x
    rng = np.random.default_rng(3)
    P0 = np.diag([0.01**2] * (n // 2) + [0.05**2] * (n // 2))
    results = {"ekf": [], "kalman": []}
    for _ in range(4):
        # scissor the X (same bar length, height 0.65 m < the vertical cables' rest
        # length 0.72 m): the vertical cables start slack and the X springs back
        h = 0.65 + 0.02 * rng.standard_normal()
        w = np.sqrt(np.sum(np.subtract(*model.structure.nodes[[3, 0]]) ** 2) - h**2)
        r0 = np.array([[0.0, 0.0], [w, 0.0], [0.0, h], [w, h]])
        v0 = 0.05 * rng.standard_normal(r0.shape)
        truth = rollout(system, r0, v0, 150, rng)
        length = np.linalg.norm(truth.r[:, model.pj] - truth.r[:, model.pi], axis=-1)
        slack = model.one_sided & (length < model.rest_length)
        assert slack.any(axis=1).mean() > 0.1  # slack for a good part of the run
        x_start = truth.x[0] + np.linalg.cholesky(P0) @ rng.standard_normal(n)
        for name in results:
            kw = {"x_lin": x_eq} if name == "kalman" else {"P0": P0}
            est = make_estimator(name, system, x0=x_start, **kw)
            err = []
            for k in range(len(truth.y)):
                est.step(np.zeros(system.dim_u), truth.y[k])
                err.append(est.x_post - truth.x[k])
            results[name].append(rmse(np.array(err)))
    ekf, kal = np.mean(results["ekf"]), np.mean(results["kalman"])
    print(f"mean RMSE EKF {ekf:.4g} steady-state Kalman {kal:.4g}")
    assert ekf < kal


# ---------------------------------------------------- 6. covariance health
@pytest.mark.slow
@pytest.mark.parametrize("name", ["ekf", "ukf"])
def test_P_stays_symmetric_positive_definite(name):
    system = _system("x", CableLengthSensor(), substeps=1, process_force_std=0.2)
    steps = 10_000
    rng = np.random.default_rng(11)
    r0, v0 = system.positions(system.reference_state)
    truth = rollout(system, r0, v0, steps, rng)
    est = make_estimator(name, system, x0=system.reference_state, P0=1e-4 * np.eye(12))
    u = np.zeros(system.dim_u)
    for k in range(steps):
        est.step(u, truth.y[k])
        for P in (est.P_post, est.P):
            assert np.array_equal(P, P.T)
            np.linalg.cholesky(P)  # raises if not positive definite
    assert np.all(np.isfinite(est.x))


# -------------------------------------------------- 7. dropouts and shapes
def _pair(name, pairs):
    sensor = NodeDistanceSensor(pairs=pairs, noise_std=0.002)
    system = _system("x", sensor, substeps=2, process_force_std=0.2)
    kw = {"x_lin": system.reference_state} if name in ("luenberger", "kalman") else {}
    return system, kw


@pytest.mark.parametrize("name", ESTIMATORS)
def test_nan_dropouts_use_only_finite_rows(name, rng):
    full, kw = _pair(name, [(0, 1), (0, 2)])
    x0 = full.reference_state + 0.001 * rng.standard_normal(full.dim_x)
    P0 = 1e-4 * np.eye(full.dim_x)
    est = make_estimator(name, full, x0=x0, P0=P0, **kw)
    y = full.h(full.reference_state) + 0.002 * rng.standard_normal(full.dim_y)
    y_drop = y.copy()
    y_drop[2:] = np.nan  # pair (0, 2) lost
    est.update(y_drop)
    np.testing.assert_array_equal(est.rows, [0, 1])
    assert est.y_res.shape == (2,)
    if name != "luenberger":  # the observer keeps its full-design gain columns
        reduced, kw2 = _pair(name, [(0, 1)])
        ref = make_estimator(name, reduced, x0=x0, P0=P0, **kw2)
        ref.update(y[:2])
        np.testing.assert_allclose(est.x_post, ref.x_post, rtol=1e-9, atol=1e-12)
        if est.P_post is not None and name != "kalman":
            np.testing.assert_allclose(est.P_post, ref.P_post, rtol=1e-8, atol=1e-15)
    # all NaN: the update is skipped
    est2 = make_estimator(name, full, x0=x0, P0=P0, **kw)
    est2.update(np.full(full.dim_y, np.nan))
    np.testing.assert_array_equal(est2.x_post, x0)
    assert est2.y_res is None and est2.rows is None
    if est2.P is not None and name != "kalman":
        np.testing.assert_array_equal(est2.P_post, P0)


@pytest.mark.parametrize("name", ESTIMATORS)
def test_wrong_shapes_raise_naming_the_expected_shape(name):
    system, kw = _pair(name, [(0, 1), (0, 2)])
    est = make_estimator(name, system, x0=system.reference_state, **kw)
    p, m = system.dim_y, system.dim_u
    with pytest.raises(ValueError, match=rf"y must have shape \({p},\)"):
        est.update(np.zeros(p + 1))
    with pytest.raises(ValueError, match=rf"y must have shape \({p},\)"):
        est.update(np.zeros((p, 1)))
    with pytest.raises(ValueError, match=rf"u must have shape \({m},\)"):
        est.predict(np.zeros(m + 2))
    with pytest.raises(ValueError, match="inf"):
        est.update(np.full(p, np.inf))


# ---------------------------------------------------------- 8. observability
def _rotation_mode(system):
    """x-direction [dz, 0] of an infinitesimal rigid rotation of the reference shape."""
    model = system.model
    r = np.array(model.structure.nodes)
    r = r - model.com(r)
    dr = np.stack([-r[:, 1], r[:, 0]], axis=1)  # planar rotation
    return np.concatenate([model.z(dr), np.zeros(model.n_z)])


def test_observability_of_the_paper_case_and_of_internal_sensors():
    paper = _paper_plant(0.01)
    res = observability(paper)
    print(f"x-paper, delta_12: rank {res.rank} of {res.n}")
    assert res.n == 12  # the state excludes the centre of mass
    assert res.observable and res.pbh_observable
    # x with cable lengths: the rigid rotation is invisible
    cables = _system("x", CableLengthSensor()).continuous_linearization()
    mode = _rotation_mode(_system("x", CableLengthSensor()))
    rate_mode = np.roll(mode, 6)
    res = observability(cables)
    assert not res.pbh_observable
    # the rotation is a (numerically split) double zero eigenvalue
    assert any(abs(lam) < 1e-4 for lam in res.unobservable_eigenvalues)
    scale = np.linalg.norm(cables.A)
    for m in (mode, rate_mode):
        assert np.linalg.norm(cables.C @ m) < 1e-10 * np.linalg.norm(m)
    # A maps the rotation rate onto the rotation and the rotation to zero: invariant
    assert np.linalg.norm(cables.A @ mode) < 1e-9 * scale * np.linalg.norm(mode)
    assert np.linalg.norm(cables.A @ rate_mode - mode) < 1e-9 * scale * np.linalg.norm(mode)
    O = res.matrix
    scale = np.linalg.norm(O, axis=1, keepdims=True)
    assert np.linalg.norm((O / scale) @ mode) < 1e-8 * np.linalg.norm(mode)
    # two node-distance vectors see everything
    pairs = _system("x", NodeDistanceSensor(pairs=[(0, 1), (0, 2)])).continuous_linearization()
    res = observability(pairs)
    assert res.pbh_observable
    # the absolute-position sensor is the one that sees the centre of mass
    mocap = _system("x", NodePositionSensor())
    assert mocap.dim_x == 12 + 4
    lin = mocap.linearize(mocap.reference_state)
    assert observability(lin).pbh_observable


def test_fused_cable_lengths_reject_a_zero_length_cable():
    """The compiled h_and_H names the cable whose nodes coincide (no derivative)."""
    from tenseg_gym.sensing.sensors import CableLengthSensor

    model = tg.TensegrityModel(tg.load_structure("x"))
    system = TensegritySystem(model, 0.02, CableLengthSensor(), substeps=2)
    k = int(np.flatnonzero(model.one_sided)[0])
    pair = (int(model.pi[k]), int(model.pj[k]))
    message = re.escape(f"reading 0 (nodes {pair}) has zero length")
    with pytest.raises(ValueError, match=message):
        system.h_and_H(np.zeros(system.dim_x))  # every node at the origin


def test_a_sensor_subclass_that_reads_otherwise_gets_no_compiled_shortcut():
    from tenseg_gym.sensing.sensors import CableLengthSensor

    class Stretch(CableLengthSensor):  # reads lengths squared
        def value(self, model, r, v):
            return super().value(model, r, v) ** 2

        def jacobian(self, model, r, v):
            d_pos, d_vel = super().jacobian(model, r, v)
            return 2 * super().value(model, r, v)[:, None, None] * d_pos, d_vel

    model = tg.TensegrityModel(tg.load_structure("x"))
    system = TensegritySystem(model, 0.02, Stretch(), substeps=2)
    assert Stretch().length_ends(model) is None
    assert CableLengthSensor().length_ends(model) is not None
    x = system.reference_state
    y, H = system.h_and_H(x)
    np.testing.assert_allclose(y, system.h(x), rtol=1e-15)
    np.testing.assert_allclose(H, system.H(x), rtol=1e-15)


def test_fused_calls_equal_the_separate_ones(rng):
    """f_and_F and h_and_H (the EKF's compiled fast path) give f, F, h, H to rounding
    (they sum in a different order): |x| ~ 1 m, so 1e-13 is a few hundred ulp."""
    from tenseg_gym.sensing.sensors import CableLengthSensor, NodePositionSensor

    cases = [
        ("x", CableLengthSensor()),
        ("icosahedron", CableLengthSensor(members=[0, 3, 7])),
        ("prism", NodePositionSensor()),
    ]
    for name, sensor in cases:
        s = tg.load_structure(name)
        system = TensegritySystem(tg.TensegrityModel(s), 0.02, sensor, substeps=3)
        r = s.nodes + 0.02 * rng.standard_normal(s.nodes.shape)
        x = system.state(r, 0.1 * rng.standard_normal(s.nodes.shape))
        u = 0.01 * rng.standard_normal(system.dim_u)
        x_next, F = system.f_and_F(x, u)
        np.testing.assert_allclose(x_next, system.f(x, u), rtol=0, atol=1e-13)
        np.testing.assert_allclose(F, system.F(x, u), rtol=0, atol=1e-12)
        h, H = system.h_and_H(x)
        np.testing.assert_allclose(h, system.h(x), rtol=0, atol=1e-14)
        np.testing.assert_allclose(H, system.H(x), rtol=0, atol=1e-14)
