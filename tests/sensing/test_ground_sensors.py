"""Sensors on the ground: the accelerometer's specific force includes the contact forces
(value and analytic Jacobian against finite differences with the contact flags held, and
against the physics: at rest it reads +g up, and its mass-weighted sum is the ground's
force), and the contact switches with their contact-aided pseudo-measurements."""

import gymnasium as gym
import numpy as np
import pytest
from scipy import stats

import tenseg_gym as tg
from tenseg_gym.physics import philox
from tenseg_gym.sensing import (
    Accelerometer,
    ContactSensor,
    SensorSuite,
    TensegritySystem,
    make_sensor,
)

EPS = 1e-7


def _grounded(name, ground=None):
    ground = tg.Ground() if ground is None else ground
    model = tg.TensegrityModel(tg.load_structure(name), gravity=9.81, ground=ground)
    return model, tg.find_equilibrium(model)


def _loaded_state(model, r_eq, seed):
    """A state near rest on the ground with loaded stuck contacts: every touching node
    stuck, its anchor 0.1 mm off (a 10 N tangential spring force, below mu_s N)."""
    rng = np.random.default_rng(seed)
    r = r_eq + 1e-4 * rng.standard_normal(r_eq.shape)
    r[:, -1] -= 1e-4  # keep the supporting nodes in the ground
    v = 1e-3 * rng.standard_normal(r.shape)
    state = model.initial_contact_state(r)
    touching = model.in_contact(r)
    assert touching.sum() >= 3 and np.all(state[touching, -1] == 1.0)
    state[touching, : model.dim - 1] += 1e-4 * rng.standard_normal((touching.sum(), model.dim - 1))
    return r, v, state


def _finite_differences(sensor, model, r, v, u, state):
    p = sensor.dim(model)
    d_pos, d_vel = np.zeros((p, *r.shape)), np.zeros((p, *r.shape))
    for idx in np.ndindex(r.shape):
        for which, out in ((0, d_pos), (1, d_vel)):
            hi, lo = [r.copy(), v.copy()], [r.copy(), v.copy()]
            hi[which][idx] += EPS
            lo[which][idx] -= EPS
            y_hi = sensor.value(model, *hi, u=u, contact_state=state)
            y_lo = sensor.value(model, *lo, u=u, contact_state=state)
            out[(slice(None), *idx)] = (y_hi - y_lo) / (2 * EPS)
    return d_pos, d_vel


@pytest.mark.parametrize("structure", ["superball", "prism-robot"])
@pytest.mark.parametrize("mount", ["bars", "nodes"])
@pytest.mark.parametrize("anchors", ["held", "unknown", "unknown-sliding"])
def test_accelerometer_on_the_ground_jacobian_matches_finite_differences(structure, mount, anchors):
    # held: the physics' contact state; unknown (None, an estimator's case): quasi-static
    # friction, holding the touching nodes, or (on ice, mu 0.02 / 0.01) letting them slide
    ice = tg.Ground(static_friction=0.02, kinetic_friction=0.01)
    model, r_eq = _grounded(structure, ice if anchors == "unknown-sliding" else None)
    r, v, state = _loaded_state(model, r_eq, 1)
    sensor = Accelerometer() if mount == "bars" else Accelerometer(nodes=range(model.n_nodes))
    u = 0.01 * np.random.default_rng(2).standard_normal(model.n_controls)
    state = state if anchors == "held" else None
    if anchors != "held":  # which branch of the quasi-static friction the state is on
        accel = model.accelerations(r, v, u)
        touching, normal, free = sensor._touching_loads(model, r, v, accel)
        load = np.linalg.norm(free[touching], axis=1) / model.inv_mass[touching]
        sliding = load > model.contact.static_friction * normal[touching]
        # both branches are exercised (prism-robot's light nodes slide under small loads)
        assert sliding.any() if anchors == "unknown-sliding" else (~sliding).any()
    d_pos, d_vel = sensor.jacobian(model, r, v, u=u, contact_state=state)
    fd_pos, fd_vel = _finite_differences(sensor, model, r, v, u, state)
    scale = max(np.abs(fd_pos).max(), np.abs(fd_vel).max())
    assert scale > 1e4  # the ground's stiffness (1e5 N/m over node masses) is in it
    # central differences' truncation error: larger on the sliding branch, whose
    # mu_k N / |load| curves sharply at the small loads of ice
    tol = (1e-6 if anchors == "unknown-sliding" else 1e-7) * scale
    np.testing.assert_allclose(d_pos, fd_pos, rtol=0, atol=tol)
    np.testing.assert_allclose(d_vel, fd_vel, rtol=0, atol=tol)
    # the members alone would miss it: the contact part is what makes it match
    free = tg.TensegrityModel(model.structure, gravity=9.81)
    members_only, _ = sensor.jacobian(free, r, v, u=u)
    assert np.abs(members_only - fd_pos).max() > 1e-3 * scale


def _world(sensor, model, r, y):
    """The readings (mounts, dim) of a node accelerometer turned back into the world."""
    i, j, k = sensor._resolve(model)
    u, e2, e3 = sensor._frame_vectors(r[j] - r[i], r[k] - r[i])
    frames = np.stack([u, e2, e3], axis=1)  # (mounts, 3 axes, 3)
    return np.einsum("ma,mab->mb", y.reshape(-1, 3), frames)


@pytest.mark.parametrize("structure", ["superball", "prism-robot"])
def test_at_rest_on_the_ground_the_accelerometer_reads_g_up(structure):
    model, r_eq = _grounded(structure)
    zero = np.zeros_like(r_eq)
    nodes = Accelerometer(nodes=range(model.n_nodes))
    world = _world(nodes, model, r_eq, nodes.value(model, r_eq, zero))
    # the contact forces balance gravity at every node: +g up, nothing sideways
    np.testing.assert_allclose(world, np.tile([0.0, 0.0, 9.81], (model.n_nodes, 1)), atol=1e-6)
    bars = Accelerometer()
    assert np.allclose(np.linalg.norm(bars.value(model, r_eq, zero).reshape(-1, 3), axis=1), 9.81)
    # the same pose in free fall: the accelerometers read the members alone (squeezed by
    # the weight they carried), which sum to no force: gravity is not seen
    free = tg.TensegrityModel(model.structure, gravity=9.81)
    falling = _world(nodes, free, r_eq, nodes.value(free, r_eq, zero))
    assert np.abs(falling).max() > 1.0
    np.testing.assert_allclose((model.masses[:, None] * falling).sum(axis=0), 0.0, atol=1e-9)


def test_the_accelerometer_reads_the_physics_of_a_settling_robot():
    model, r_eq = _grounded("superball")
    rng = np.random.default_rng(0)
    r0 = r_eq + 0.003 * rng.standard_normal(r_eq.shape)
    r0[:, -1] += 0.01  # dropped from 1 cm
    state = model.initial_contact_state(r0)
    traj = tg.simulate(model, r0, np.zeros_like(r0), 0.5, 1e-4, contact_state=state)
    r, v, state = traj.r[-1], traj.v[-1], traj.contact_state.copy()
    sensor = Accelerometer(nodes=range(model.n_nodes))
    y = sensor.value(model, r, v, contact_state=state)
    # against the integrator: a tiny step from (r, v) with the same contact state
    h = 1e-7
    after = tg.simulate(model, r, v, h, h, contact_state=state.copy())
    measured = (after.v[-1] - v) / h - model.gravity
    np.testing.assert_allclose(_world(sensor, model, r, y), measured, atol=1e-3)
    # m_i times the specific force, summed: the ground's force on the robot (members
    # cancel), which carries the weight of the settled robot
    specific = _world(sensor, model, r, y)
    normal, tangential = model.contact_forces(r, v, state)
    total = (model.masses[:, None] * specific).sum(axis=0)
    np.testing.assert_allclose(total, [*tangential.sum(axis=0), normal.sum()], atol=1e-6)
    weight = model.masses.sum() * 9.81
    assert abs(normal.sum() - weight) < 0.02 * weight


def test_accelerometer_mounts_are_checked():
    model, _ = _grounded("superball")
    with pytest.raises(ValueError, match="bars or nodes, not both"):
        Accelerometer(bars=[0], nodes=[0])
    with pytest.raises(ValueError, match="node indices in 0..11"):
        Accelerometer(nodes=[12]).dim(model)
    kite = tg.TensegrityModel(tg.load_structure("x"))  # planar X: every node is on a bar
    assert Accelerometer(nodes=[0, 3]).dim(kite) == 4
    # a node accelerometer's frame is its bar's, oriented from the node
    sensor = Accelerometer(nodes=[0])
    i, j, _ = sensor._resolve(model)
    bar = int(np.flatnonzero(~model.one_sided & ((model.pi == 0) | (model.pj == 0)))[0])
    assert i[0] == 0 and j[0] == ({model.pi[bar], model.pj[bar]} - {0}).pop()


def test_contact_sensor_aided_pseudo_measurements_and_jacobian():
    model, r_eq = _grounded("prism-robot")
    r, v, _ = _loaded_state(model, r_eq, 3)
    sensor = ContactSensor()
    y = sensor.value(model, r, v).reshape(-1, 3)
    radius = model.structure.node_radius
    np.testing.assert_allclose(y[:, 0], r[:, 2] - radius)  # height residual over z = 0
    np.testing.assert_array_equal(y[:, 1:], v[:, :2])  # tangential velocity
    d_pos, d_vel = sensor.jacobian(model, r, v)
    p = sensor.dim(model)
    flat_r, flat_v = d_pos.reshape(p, -1), d_vel.reshape(p, -1)
    for c in range(r.size):  # linear: one exact difference per column
        step = np.zeros(r.size)
        step[c] = 1.0
        dr = step.reshape(r.shape)
        np.testing.assert_allclose(sensor.value(model, r + dr, v) - sensor.value(model, r, v),
                                   flat_r[:, c], atol=1e-12)  # fmt: skip
        np.testing.assert_allclose(sensor.value(model, r, v + dr) - sensor.value(model, r, v),
                                   flat_v[:, c], atol=1e-12)  # fmt: skip
    np.testing.assert_allclose(np.diag(sensor.R(model))[:3], [0.002**2, 0.02**2, 0.02**2])
    # read: 0.0 for nodes in contact, NaN (a dropout) for the others, no white noise
    suite = SensorSuite([sensor])
    key = philox.draw_key(np.random.default_rng(0))[None]
    reading = suite.read(model, r[None], v[None], key, np.array([4]), 0.02)[0].reshape(-1, 3)
    touching = model.in_contact(r)
    np.testing.assert_array_equal(reading[touching], 0.0)
    assert np.isnan(reading[~touching]).all()
    # the estimator's system sees it as a linear measurement with its constant Jacobian
    system = TensegritySystem(model, 0.02, make_sensor("imu+contact"), substeps=10)
    x = system.state(r, v)
    H = system.H(x)[-p:]
    fd = np.zeros_like(H)
    for c in range(system.dim_x):
        step = np.zeros(system.dim_x)
        step[c] = 1e-6
        fd[:, c] = (system.h(x + step) - system.h(x - step))[-p:] / 2e-6
    np.testing.assert_allclose(H, fd, atol=1e-7)


def test_contact_switches_flip_at_their_rate_and_flag_mode_reads_zero_one():
    model, r_eq = _grounded("superball")
    rate = 0.2
    suite = SensorSuite([ContactSensor(mode="flag", flip_probability=rate)])
    touching = model.in_contact(r_eq).astype(float)
    B, T = 8, 30
    keys = np.array([philox.draw_key(np.random.default_rng(s)) for s in range(B)])
    r = np.repeat(r_eq[None], B, axis=0)
    readings = np.concatenate([
        suite.read(model, r, np.zeros_like(r), keys, np.full(B, k), 0.02) for k in range(T)
    ])  # fmt: skip
    assert set(np.unique(readings)) == {0.0, 1.0}
    flips = int(np.count_nonzero(readings != touching))
    low, high = stats.binom(readings.size, rate).ppf([0.0005, 0.9995])
    assert low <= flips <= high
    exact = ContactSensor(mode="flag")
    np.testing.assert_array_equal(exact.value(model, r_eq, np.zeros_like(r_eq)), touching)
    assert not np.any(exact.jacobian(model, r_eq, np.zeros_like(r_eq))[0])  # no information


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"mode": "both"}, "mode must be one of"),
        ({"flip_probability": 1.0}, "must be < 1"),
        ({"flip_probability": -0.1}, "flip_probability must be"),
        ({"height_std": 0.0}, "height_std and velocity_std > 0"),
        ({"velocity_std": float("nan")}, "velocity_std must be"),
        ({"nodes": [0, 0]}, "must not repeat"),
    ],
)
def test_contact_sensor_bad_arguments(options, message):
    with pytest.raises(ValueError, match=message):
        ContactSensor(**options)


def test_contact_sensor_needs_a_ground_and_known_nodes():
    free = tg.TensegrityModel(tg.load_structure("prism"))
    with pytest.raises(ValueError, match="no ground"):
        ContactSensor().dim(free)
    model, _ = _grounded("prism-robot")
    with pytest.raises(ValueError, match="indices in 0..5"):
        ContactSensor(nodes=[6]).dim(model)


def test_roll_env_robot_suite_and_the_cable_lengths_default():
    env = gym.make("TensegGym/PrismRoll-v0", sensor="imu+contact")
    sensor = env.unwrapped.task.sensor
    kinds = [type(s).__name__ for s in sensor.sensors]
    assert kinds == ["CableLengthSensor", "Gyroscope", "Accelerometer", "ContactSensor"]
    plain = gym.make("TensegGym/PrismRoll-v0")
    assert plain.observation_space.shape == (9 + 3,)
    # the env reads its accelerometers with the physics' own contact state: settled, the
    # supporting end caps' specific force is g up (a fresh state would see no friction)
    env.reset(seed=0)
    for _ in range(25):
        *_, info = env.step(np.zeros(env.action_space.shape))
    task = env.unwrapped.task
    acc = slice(9 + 6, 9 + 6 + 9)
    values = task.sensor.sensors[2].value(
        task.model, info["node_positions"], env.unwrapped._v[0],
        u=info["rest_length_change"], contact_state=env.unwrapped._contact[0],
    )  # fmt: skip
    assert np.abs(info["measurement"][acc] - values).max() < 6 * 0.05  # white noise only


def test_rollout_carries_the_contact_state_and_reads_with_it():
    model, r_eq = _grounded("prism-robot")
    system = TensegritySystem(model, 0.02, make_sensor("imu+contact"), substeps=10)
    r0 = r_eq + 0.002 * np.random.default_rng(0).standard_normal(r_eq.shape)
    r0[:, -1] += max(0.0, float((model.penetration(r0) - model.penetration(r_eq)).max()))
    out = tg.sensing.rollout(system, r0, np.zeros_like(r0), 8, np.random.default_rng(1))
    # the same steps with the state carried by hand (no process noise in this system)
    r, v = r0[None].copy(), np.zeros_like(r0)[None]
    state = model.initial_contact_state(r0)[None].copy()
    for k in range(8):
        model.step_batch(r, v, None, system.physics_dt, substeps=10, contact_state=state)
        np.testing.assert_array_equal(out.r[k + 1], r[0])
        np.testing.assert_array_equal(out.contact_state[k + 1], state[0])
    # the accelerometers were read with it (the physics' contact forces)
    acc = system.sensor.sensors[2]
    start = 9 + 6
    held = acc.value(model, out.r[-1], out.v[-1], contact_state=out.contact_state[-1])
    assert np.abs(out.y[-1, start : start + 9] - held).max() < 6 * 0.05
