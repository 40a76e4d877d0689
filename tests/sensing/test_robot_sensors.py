"""Gyroscopes, accelerometers, UWB ranges and sensor suites: analytic Jacobians against
central finite differences, rigid-motion invariance of the bar frame, and the NaN
pattern of a multi-rate suite."""

import numpy as np
import pytest

import tenseg_gym as tg
from tenseg_gym.sensing import (
    Accelerometer,
    CableLengthSensor,
    Gyroscope,
    RangeSensor,
    SensorSuite,
    TensegritySystem,
    make_sensor,
)
from tenseg_gym.sensing.rollout import rollout

EPS = 1e-6


def _state(model, seed):
    rng = np.random.default_rng(seed)
    r = model.structure.nodes + 0.02 * rng.standard_normal(model.structure.nodes.shape)
    v = 0.2 * rng.standard_normal(r.shape)
    return r, v


def _read(sensor, model, r, v, u):
    if getattr(sensor, "uses_control", False):
        return sensor.value(model, r, v, u=u)
    return sensor.value(model, r, v)


def _jac(sensor, model, r, v, u):
    if getattr(sensor, "uses_control", False):
        return sensor.jacobian(model, r, v, u=u)
    return sensor.jacobian(model, r, v)


def _finite_differences(sensor, model, r, v, u):
    p = sensor.dim(model)
    d_pos = np.zeros((p, *r.shape))
    d_vel = np.zeros_like(d_pos)
    for idx in np.ndindex(r.shape):
        for target, out in ((r, d_pos), (v, d_vel)):
            plus, minus = target.copy(), target.copy()
            plus[idx] += EPS
            minus[idx] -= EPS
            if target is r:
                hi, lo = _read(sensor, model, plus, v, u), _read(sensor, model, minus, v, u)
            else:
                hi, lo = _read(sensor, model, r, plus, u), _read(sensor, model, r, minus, u)
            out[(slice(None), *idx)] = (hi - lo) / (2 * EPS)
    return d_pos, d_vel


SENSORS = {
    "gyroscope": lambda: Gyroscope(),
    "accelerometer": lambda: Accelerometer(),
    "range": lambda: RangeSensor(),
    "imu+uwb": lambda: make_sensor("imu+uwb"),
}


@pytest.mark.parametrize("structure", ["x", "prism"])
@pytest.mark.parametrize("name", list(SENSORS))
@pytest.mark.parametrize("gravity", [0.0, 9.81])
def test_jacobian_matches_finite_differences(structure, name, gravity):
    model = tg.TensegrityModel(tg.load_structure(structure), gravity=gravity or None)
    sensor = SENSORS[name]()
    r, v = _state(model, 1)
    u = 0.01 * np.random.default_rng(2).standard_normal(model.n_controls)
    d_pos, d_vel = _jac(sensor, model, r, v, u)
    fd_pos, fd_vel = _finite_differences(sensor, model, r, v, u)
    scale = max(1.0, np.abs(fd_pos).max(), np.abs(fd_vel).max())
    np.testing.assert_allclose(d_pos, fd_pos, rtol=0, atol=1e-6 * scale)
    np.testing.assert_allclose(d_vel, fd_vel, rtol=0, atol=1e-6 * scale)


@pytest.mark.parametrize("structure", ["x", "prism"])
def test_bar_frame_readings_do_not_see_a_rigid_rotation(structure):
    model = tg.TensegrityModel(tg.load_structure(structure))
    r, v = _state(model, 4)
    if model.dim == 2:
        a = 0.7
        R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    else:
        q, _ = np.linalg.qr(np.random.default_rng(5).standard_normal((3, 3)))
        R = q * np.sign(np.linalg.det(q))
    for sensor in (Gyroscope(), Accelerometer()):
        before = _read(sensor, model, r, v, None)
        after = _read(sensor, model, r @ R.T + 0.3, v @ R.T, None)
        np.testing.assert_allclose(after, before, atol=1e-10)
    ranges = RangeSensor()
    assert not np.allclose(ranges.value(model, r @ R.T, v), ranges.value(model, r, v))


def test_gyroscope_reads_a_spin_and_its_bias():
    model = tg.TensegrityModel(tg.load_structure("prism"))
    r = model.structure.nodes - model.structure.nodes.mean(axis=0)
    omega = np.array([0.0, 0.0, 0.5])  # rad/s about z
    v = np.cross(omega, r)
    gyro = Gyroscope()
    reading = gyro.value(model, r, v).reshape(-1, 2)
    i, j, k = gyro._resolve(model)
    for b in range(len(i)):
        u = (r[j[b]] - r[i[b]]) / np.linalg.norm(r[j[b]] - r[i[b]])
        normal = omega - u * (u @ omega)  # a point-mass bar does not spin about its axis
        np.testing.assert_allclose(np.linalg.norm(reading[b]), np.linalg.norm(normal), rtol=1e-12)
    biased = Gyroscope(bias_std=0.1)
    bias = biased.draw_offset(model, np.random.default_rng(0))
    assert bias.shape == (gyro.dim(model),) and np.all(bias != 0)
    assert np.all(gyro.draw_offset(model, np.random.default_rng(0)) == 0)


def test_accelerometer_in_free_fall_reads_the_members_only_and_the_control_enters():
    model = tg.TensegrityModel(tg.load_structure("prism"), gravity=9.81)
    r_eq = tg.find_equilibrium(tg.TensegrityModel(tg.load_structure("prism")))
    acc = Accelerometer()
    rest = np.zeros_like(r_eq)
    # a free structure falls with g: the specific force a - g is that of the members
    # alone, zero at their equilibrium, whatever the tilt (free fall hides gravity)
    np.testing.assert_allclose(acc.value(model, r_eq, rest), 0.0, atol=1e-9)
    u = np.full(model.n_controls, -0.02)  # shorter cables pull the bar ends inwards
    loaded = acc.value(model, r_eq, rest, u=u)
    assert np.abs(loaded).max() > 1e-3
    pulled = tg.TensegrityModel(tg.load_structure("prism"))
    np.testing.assert_allclose(acc.value(pulled, r_eq, rest, u=u), loaded, atol=1e-9)


def test_range_sensor_outliers_are_never_short():
    model = tg.TensegrityModel(tg.load_structure("prism"))
    r, v = _state(model, 0)
    sensor = RangeSensor(noise_std=0.0, outlier_rate=0.3, outlier_excess=0.5)
    clean = sensor.value(model, r, v)
    noisy = np.array([sensor.measure(model, r, v, np.random.default_rng(s)) for s in range(50)])
    excess = noisy - clean
    assert np.all(excess >= 0) and np.all(excess <= 0.5)
    assert 0.2 < np.mean(excess > 0) < 0.4
    with pytest.raises(ValueError, match="outlier_rate"):
        RangeSensor(outlier_rate=1.5)


def test_multirate_suite_nan_pattern():
    model = tg.TensegrityModel(tg.load_structure("prism"))
    dt = 0.02  # 50 Hz steps
    suite = SensorSuite([CableLengthSensor(), Gyroscope(), RangeSensor()], rates=[None, 25.0, 10.0])
    sizes = [s.dim(model) for s in suite.sensors]
    r, v = _state(model, 3)
    rng = np.random.default_rng(0)
    pattern = []
    for k in range(11):
        y = suite.measure(model, r, v, rng, step=k, dt=dt)
        parts = np.split(np.isnan(y), np.cumsum(sizes)[:-1])
        for part in parts:  # a member is sampled or not as a whole
            assert part.all() or not part.any()
        pattern.append([not part[0] for part in parts])
    pattern = np.array(pattern)
    assert pattern[:, 0].all()  # every step
    np.testing.assert_array_equal(pattern[:, 1], [k % 2 == 0 for k in range(11)])  # 25 Hz
    np.testing.assert_array_equal(pattern[:, 2], [k % 5 == 0 for k in range(11)])  # 10 Hz
    with pytest.raises(ValueError, match="rates has"):
        SensorSuite([CableLengthSensor()], rates=[1.0, 2.0])
    with pytest.raises(ValueError, match="rates must be"):
        SensorSuite([CableLengthSensor()], rates=[-1.0])


def test_suite_in_the_sampled_system_and_rollout():
    model = tg.TensegrityModel(tg.load_structure("x"))
    suite = SensorSuite(
        [CableLengthSensor(), Gyroscope(), Accelerometer()], rates=[None, None, 10.0]
    )
    system = TensegritySystem(model, 0.02, suite, substeps=10, process_force_std=0.05)
    r, v = _state(model, 7)
    x = system.state(r, v)
    system.f(x, 0.01 * np.ones(system.dim_u))  # the held control of the accelerometer
    H = system.H(x)
    fd = np.zeros_like(H)
    for c in range(system.dim_x):
        step = np.zeros(system.dim_x)
        step[c] = EPS
        fd[:, c] = (system.h(x + step) - system.h(x - step)) / (2 * EPS)
    np.testing.assert_allclose(H, fd, atol=1e-6 * max(1.0, np.abs(fd).max()))
    out = rollout(system, r, v, 10, np.random.default_rng(0))
    acc = slice(suite.sensors[0].dim(model) + suite.sensors[1].dim(model), None)
    assert np.isnan(out.y[1:5, acc]).all() and np.isfinite(out.y[5, acc]).all()
    assert np.isfinite(out.y[:, : suite.sensors[0].dim(model)]).all()


def test_env_with_a_suite_never_observes_nan_and_the_estimator_sees_dropouts():
    import gymnasium as gym

    suite = SensorSuite([CableLengthSensor(), Gyroscope()], rates=[None, 10.0])
    env = gym.make("TensegGym/X-v0", sensor=suite, estimator="ekf")
    obs, info = env.reset(seed=0)
    for _ in range(1, 6):
        obs, _, _, _, info = env.step(np.zeros(env.action_space.shape))
        assert np.isfinite(obs).all()
    base = env.unwrapped
    raw = gym.make("TensegGym/X-v0", sensor=suite)
    y, info = raw.reset(seed=0)
    y1, *_, info1 = raw.step(np.zeros(raw.action_space.shape))
    gyro = slice(CableLengthSensor().dim(base.task.model), None)
    assert not info1["sampled"][gyro].any() and info1["sampled"][: gyro.start].all()
    assert np.isfinite(y1).all() and np.isfinite(info1["measurement"]).all()
    np.testing.assert_array_equal(y1[gyro], y[gyro])  # held from the last sample
    np.testing.assert_array_equal(info1["measurement"], y1)
