"""Gravity's convention, ground contact (Hunt-Crossley normal law, stick-slip friction),
energy with gravity and contact, the resting equilibrium, and the exact tangents with
contact, each against an independent check (analytic results, finite differences,
energy balance, the weight)."""

import numpy as np
import pytest

import tenseg_gym as tg
from tenseg_gym.physics.equilibrium import force_residual
from tenseg_gym.sensing import TensegritySystem

G = 9.81


def bar_on_ground(mu_s=0.5, mu_k=0.4, mass=1.0, radius=0.01, length=0.5):
    """Two 1 kg nodes joined by a stiff bar along x, both spheres on the plane z = 0."""
    structure = tg.structure_from_dict(
        {
            "name": "bar",
            "dim": 3,
            "node_mass": mass,
            "node_radius": radius,
            "nodes": {"a": [0.0, 0.0, radius], "b": [length, 0.0, radius]},
            "pair_groups": {"bar": [["a", "b"]]},
            "builders": {
                "bar": {"kind": "bar", "stiffness": 1e4, "damping": 5.0, "rest_length": length}
            },
        }
    )
    ground = tg.Ground(static_friction=mu_s, kinetic_friction=mu_k, damping=3e4)
    return structure, ground


def settled(model, r, v=None):
    """r lowered onto its equilibrium penetration (each node carries its own weight)."""
    r = np.array(r, dtype=float)
    r[:, 2] -= model.masses * G / model.ground.stiffness
    return r


# ------------------------------------------------------------------ gravity
def test_gravity_scalar_is_a_magnitude_pulling_down_and_vectors_are_taken_as_given():
    s3, s2 = tg.load_structure("prism"), tg.load_structure("x")
    np.testing.assert_array_equal(tg.TensegrityModel(s3, gravity=9.81).gravity, [0, 0, -9.81])
    np.testing.assert_array_equal(tg.TensegrityModel(s2, gravity=9.81).gravity, [0, -9.81])
    tilted = tg.TensegrityModel(s3, gravity=(1.0, 0.0, -9.0)).gravity
    np.testing.assert_array_equal(tilted, [1.0, 0.0, -9.0])
    with pytest.raises(ValueError, match=r"gravity=9\.81 or gravity=\(0, 0, -9\.81\)"):
        tg.TensegrityModel(s3, gravity=-9.81)
    with pytest.raises(ValueError, match=r"gravity=\(0, -9\.81\)"):
        tg.TensegrityModel(s2, gravity=-9.81)
    with pytest.raises(ValueError, match="shape"):
        tg.TensegrityModel(s3, gravity=(0.0, -9.81))


@pytest.mark.parametrize("name", ["x-paper", "x", "prism", "icosahedron"])
def test_free_structure_under_gravity_has_the_gravity_free_shape_equilibrium(name):
    s = tg.load_structure(name)
    heavy = tg.TensegrityModel(s, gravity=9.81)
    r = tg.find_equilibrium(heavy)
    r_free = tg.find_equilibrium(tg.TensegrityModel(s))
    np.testing.assert_allclose(r, r_free, atol=1e-9)
    assert force_residual(heavy, r) < 1e-8
    # and it falls without changing shape: every node accelerates at g
    np.testing.assert_allclose(
        heavy.accelerations(r), np.broadcast_to(heavy.gravity, r.shape), atol=1e-8
    )


@pytest.mark.parametrize("env_id", ["X", "Prism", "XPaper", "Icosahedron"])
def test_shape_envs_work_under_gravity_and_their_reward_is_blind_to_the_fall(env_id):
    import gymnasium as gym

    rewards, drops = [], []
    for gravity in (0.0, 9.81):
        env = gym.make(f"TensegGym/{env_id}-v0", gravity=gravity)
        env.reset(seed=3)
        com0 = None
        total = []
        for _ in range(40):
            _, reward, terminated, truncated, info = env.step(np.zeros(env.action_space.shape))
            com0 = info["com"] if com0 is None else com0
            total.append(reward)
            assert not terminated
        rewards.append(np.array(total))
        drops.append(com0[-1] - info["com"][-1])
    assert drops[1] > 0.5 * 9.81 * (39 * 0.02) ** 2 * 0.9  # it fell ...
    np.testing.assert_allclose(rewards[1], rewards[0], rtol=1e-6, atol=1e-9)  # ... unseen


# ------------------------------------------------------------------- ground
@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"stiffness": -1.0}, "Ground.stiffness must be > 0"),
        ({"stiffness": 0.0}, "Ground.stiffness must be > 0"),
        ({"tangential_stiffness": 0.0}, "Ground.tangential_stiffness must be > 0"),
        ({"damping": -1.0}, "Ground.damping must be >= 0"),
        ({"tangential_damping": -1.0}, "Ground.tangential_damping must be >= 0"),
        ({"kinetic_friction": -0.1}, "Ground.kinetic_friction must be >= 0"),
        ({"static_friction": 0.3, "kinetic_friction": 0.5}, "static_friction .* must be >="),
        ({"height": float("nan")}, "Ground.height must be a finite number"),
        ({"stiffness": True}, "Ground.stiffness must be a finite number"),
        ({"damping": "1"}, "Ground.damping must be a finite number"),
    ],
)
def test_bad_ground_arguments_are_refused_by_name(kwargs, match):
    with pytest.raises(ValueError, match=match):
        tg.Ground(**kwargs)


def test_ground_must_be_a_ground_and_its_contact_state_is_checked():
    s = tg.load_structure("prism")
    with pytest.raises(TypeError, match="ground must be a Ground"):
        tg.TensegrityModel(s, ground={"height": 0.0})
    model = tg.TensegrityModel(s, gravity=9.81, ground=tg.Ground(height=0.001))
    with pytest.raises(ValueError, match="contact_state must be finite with shape"):
        model.contact_forces(s.nodes, None, np.zeros((6, 3)))
    with pytest.raises(ValueError, match="needs integrator"):
        tg.simulate(model, s.nodes, None, 0.01, 1e-3, integrator="adaptive")


def test_normal_law_never_pulls_and_in_contact_sees_the_spheres():
    s, ground = bar_on_ground()
    model = tg.TensegrityModel(s, gravity=G, ground=ground)
    r = s.nodes.copy()
    r[1, 2] += 0.02  # node b above the plane
    r[0, 2] -= 0.001  # node a 1 mm in
    np.testing.assert_array_equal(model.in_contact(r), [True, False])
    v = np.zeros_like(r)
    normal, tangential = model.contact_forces(r, v)
    assert normal[0] == pytest.approx(ground.stiffness * 0.001) and normal[1] == 0.0
    v[0, 2] = 10.0  # leaving fast: the damping term would pull, the law gives 0
    assert model.contact_forces(r, v)[0][0] == 0.0
    v[0, 2] = -0.1  # entering: spring plus Hunt-Crossley damping c p p'
    expected = 0.001 * (ground.stiffness + ground.damping * 0.1)
    assert model.contact_forces(r, v)[0][0] == pytest.approx(expected)
    assert tangential.shape == (2, 2)


def test_sliding_bar_stops_after_the_coulomb_distance():
    s, ground = bar_on_ground()
    model = tg.TensegrityModel(s, gravity=G, ground=ground)
    r0 = settled(model, s.nodes)
    v0 = np.zeros_like(r0)
    speed = 1.0
    v0[:, 0] = speed
    state = model.initial_contact_state(r0)
    state[:, 3] = 0.0  # sliding from the start
    traj = tg.simulate(model, r0, v0, 1.0, 1e-4, contact_state=state, record_every=10)
    distance = model.com(traj.r[-1])[0] - model.com(r0)[0]
    expected = speed**2 / (2 * ground.kinetic_friction * G)
    assert distance == pytest.approx(expected, rel=0.05)
    assert np.abs(traj.v[-1]).max() < 1e-3  # and it has stopped


def _bar_on_a_slope(angle_over_friction_angle: float):
    """(model, ground, r0, angle): the bar on the ground tilted by the given fraction of
    its static friction angle (gravity turned, not the plane), resting at the normal
    spring's static compression."""
    s, ground = bar_on_ground()
    angle = angle_over_friction_angle * np.arctan(ground.static_friction)
    gravity = G * np.array([np.sin(angle), 0.0, -np.cos(angle)])
    model = tg.TensegrityModel(s, gravity=gravity, ground=ground)
    r0 = s.nodes.copy()
    r0[:, 2] -= model.masses * G * np.cos(angle) / ground.stiffness
    return model, ground, r0, angle


def test_bar_on_a_slope_below_the_friction_angle_does_not_creep():
    model, ground, r0, angle = _bar_on_a_slope(0.8)
    traj = tg.simulate(model, r0, None, 10.0, 1e-3, record_every=100)
    drift = np.linalg.norm(traj.r[:, :, :2] - r0[:, :2], axis=-1).max()
    assert drift < 1e-3
    assert np.all(traj.contact_state[:, 3] == 1.0)  # both stuck at the end


def test_bar_on_a_slope_above_the_friction_angle_slides_at_the_coulomb_rate():
    model, ground, r0, angle = _bar_on_a_slope(1.3)
    traj = tg.simulate(model, r0, None, 1.0, 1e-4, record_every=100)
    # fit x(t) = x0 + a t^2 / 2 over the second half (after the break-away)
    t, x = traj.t, model.com(traj.r)[:, 0]
    half = t >= 0.5
    acceleration = np.polyfit(t[half], x[half], 2)[0] * 2
    expected = G * (np.sin(angle) - ground.kinetic_friction * np.cos(angle))
    assert acceleration == pytest.approx(expected, rel=0.05)


# ------------------------------------------------------------- the robot
@pytest.fixture(scope="module")
def superball():
    s = tg.load_structure("superball")
    ground = tg.Ground()
    model = tg.TensegrityModel(s, gravity=G, ground=ground)
    return model, tg.find_equilibrium(model)


def test_resting_equilibrium_stands_on_a_face_and_carries_the_weight(superball):
    model, r = superball
    normal, tangential = model.contact_forces(r)
    weight = model.masses.sum() * G
    assert normal.sum() == pytest.approx(weight, rel=1e-9)
    assert model.in_contact(r).sum() == 3  # a triangular face
    assert force_residual(model, r) < 1e-8 * weight
    assert np.abs(tangential).max() == 0.0


#: integrator tolerance of the energy check: J per recorded sample (RK4, dt = 1e-3 s)
ENERGY_TOLERANCE = 1e-6


def test_drop_settles_on_the_ground_with_the_weight_and_never_gains_energy(superball):
    model, r_rest = superball
    s = model.structure
    r0 = s.nodes - s.nodes.min(axis=0) * [0, 0, 1] + [0, 0, s.node_radius[0] + 0.2]
    traj = tg.simulate(model, r0, None, 4.0, 1e-3, record_every=10)
    energies = np.array(
        [
            model.energy(r, v, None, c)
            for r, v, c in zip(traj.r, traj.v, traj.contact_states, strict=True)
        ]
    )
    assert np.diff(energies).max() < ENERGY_TOLERANCE
    assert energies[-1] < energies[0] - 0.9 * model.masses.sum() * G * 0.2  # it fell
    normal, _ = model.contact_forces(traj.r[-1], traj.v[-1], traj.contact_state)
    weight = model.masses.sum() * G
    assert normal.sum() == pytest.approx(weight, rel=1e-3)
    # documented bound: no node deeper than the whole weight would press it, M g / k
    assert model.penetration(traj.r[-1]).max() < weight / model.ground.stiffness
    assert np.abs(traj.v[-1]).max() < 1e-2


@pytest.mark.parametrize("held_control", [False, True])
def test_resting_robot_does_not_creep(superball, held_control):
    model, r_rest = superball
    u = np.zeros(model.n_controls)
    if held_control:  # cables on one side shortened: a sideways pull, held
        side = model.structure.nodes[model.pi[model.actuated], 0] > 0
        u[side] = -0.05
    traj = tg.simulate(model, r_rest, None, 10.0, 1e-3, controls=u, record_every=500)
    com = model.com(traj.r)
    start = 4 if held_control else 0  # after the reshaping transient (2 s)
    drift = np.linalg.norm(com[start:, :2] - com[start, :2], axis=1).max()
    assert drift < 1e-3


def test_step_batch_with_ground_matches_simulate_and_parallel_bit_for_bit(superball, rng):
    model, r_rest = superball
    batch = 4
    r = np.ascontiguousarray(
        np.stack([r_rest + 0.01 * rng.standard_normal(r_rest.shape) for _ in range(batch)])
    )
    r[:, :, 2] += 0.02
    v = np.zeros_like(r)
    out = []
    for parallel in (False, True):
        rb, vb = r.copy(), v.copy()
        cb = np.stack([model.initial_contact_state(x) for x in rb])
        for _ in range(30):
            model.step_batch(rb, vb, None, 1e-3, substeps=10, parallel=parallel, contact_state=cb)
        out.append((rb, vb, cb))
    for a, b in zip(out[0], out[1], strict=True):
        np.testing.assert_array_equal(a, b)
    traj = tg.simulate(model, r[1], None, 0.3, 1e-3, record_every=300)
    np.testing.assert_array_equal(traj.r[-1], out[0][0][1])
    np.testing.assert_array_equal(traj.contact_state, out[0][2][1])


def test_energy_counts_gravity_and_the_contact_springs(superball):
    model, r = superball
    zero = np.zeros_like(r)
    lifted = r + [0.0, 0.0, 0.5]
    ground = model.ground
    spring = 0.5 * ground.stiffness * np.sum(np.maximum(model.penetration(r), 0) ** 2)
    gravity_work = model.masses.sum() * G * 0.5
    assert model.energy(lifted, zero) - model.energy(r, zero) == pytest.approx(
        gravity_work - spring, rel=1e-12
    )
    state = model.initial_contact_state(r)
    state[:, :2] -= 1e-3  # anchors 1 mm off in x and y
    extra = model.energy(r, zero, None, state) - model.energy(r, zero)
    touching = model.in_contact(r).sum()
    assert extra == pytest.approx(0.5 * ground.tangential_stiffness * touching * 2e-6)


# --------------------------------------------------------- exact tangents
def _fd_jacobian(f, x, eps=1e-7):
    cols = [(f(x + eps * e) - f(x - eps * e)) / (2 * eps) for e in np.eye(x.size)]
    return np.array(cols).T


@pytest.mark.parametrize("case", ["resting", "sliding", "stuck-held"])
def test_sampled_step_jacobian_with_contact_matches_finite_differences(superball, case):
    model, r = superball
    system = TensegritySystem(model, 0.01, substeps=10)
    assert system.include_com
    v = np.zeros_like(r)
    if case == "sliding":
        v[:, 0] = 2.0  # the touching nodes slip from the first step
    if case == "stuck-held":
        state = model.initial_contact_state(r)
        state[:, 0] += 1e-4  # 10 N from each anchor spring, well inside mu_s N
        system.contact_state = state
    x = system.state(r, v)
    x_next, F = system.f_and_F(x, np.zeros(model.n_controls))
    np.testing.assert_allclose(x_next, system.f(x, np.zeros(model.n_controls)), atol=1e-12)
    F_fd = _fd_jacobian(lambda y: system.f(y, np.zeros(model.n_controls)), x)
    scale = np.abs(F_fd).max()
    np.testing.assert_allclose(F, F_fd, atol=1e-6 * scale)
    np.testing.assert_allclose(system.F(x, np.zeros(model.n_controls)), F, atol=1e-12 * scale)


def test_vector_env_with_ground_equals_single_envs():
    import gymnasium as gym

    kwargs = {"gravity": G, "ground": tg.Ground(), "observation": "state"}
    vec = gym.make_vec(
        "TensegGym/Prism-v0", num_envs=2, vectorization_mode="vector_entry_point", **kwargs
    )
    singles = [gym.make("TensegGym/Prism-v0", **kwargs) for _ in range(2)]
    obs, _ = vec.reset(seed=5)
    for i, env in enumerate(singles):
        np.testing.assert_array_equal(env.reset(seed=5 + i)[0], obs[i])
    rng = np.random.default_rng(0)
    for _ in range(25):
        action = rng.uniform(-1, 1, vec.action_space.shape).astype(np.float32)
        obs, reward, *_ = vec.step(action)
        for i, env in enumerate(singles):
            o, rw, *_ = env.step(action[i])
            np.testing.assert_array_equal(o, obs[i])
            assert rw == reward[i]


def test_planar_structure_rests_on_the_line_y_equals_height():
    model = tg.TensegrityModel(tg.load_structure("x"), gravity=G, ground=tg.Ground(height=-1.0))
    r = tg.find_equilibrium(model)
    normal, tangential = model.contact_forces(r)
    assert tangential.shape == (4, 1)
    assert model.in_contact(r).sum() == 2  # an edge of the square
    assert normal.sum() == pytest.approx(model.masses.sum() * G, rel=1e-9)
    traj = tg.simulate(model, r + [0.0, 0.1], None, 2.0, 1e-3, record_every=100)
    energies = [
        model.energy(a, b, None, c)
        for a, b, c in zip(traj.r, traj.v, traj.contact_states, strict=True)
    ]
    assert np.diff(energies).max() < ENERGY_TOLERANCE


@pytest.mark.parametrize("case", ["resting", "stuck-held", "moving"])
def test_acceleration_jacobians_match_finite_differences_at_a_held_contact_state(superball, case):
    """``TensegrityModel.acceleration_jacobians`` (members and contact forces, the
    contact state held) against central differences of ``accelerations`` at the same
    held state: at rest, with the anchors pulled off their nodes (stuck, inside the
    friction cone) and with the nodes moving (the Hunt-Crossley and tangential dampers)."""
    model, r = superball
    v = np.zeros_like(r)
    state = model.initial_contact_state(r)
    if case == "stuck-held":
        state[:, 0] += 1e-4  # 10 N from each anchor spring, well inside mu_s N
    if case == "moving":
        v = 0.01 * np.random.default_rng(3).standard_normal(r.shape)
    da_dr, da_dv = model.acceleration_jacobians(r, v, contact_state=state)
    size = r.size
    eps = 1e-7
    for wrt, analytic in (("r", da_dr), ("v", da_dv)):
        fd = np.zeros((size, size))
        for c in range(size):
            step = np.zeros(size)
            step[c] = eps
            plus, minus = (r, v + step.reshape(r.shape)), (r, v - step.reshape(r.shape))
            if wrt == "r":
                plus, minus = (r + step.reshape(r.shape), v), (r - step.reshape(r.shape), v)
            fd[:, c] = (
                model.accelerations(*plus, contact_state=state)
                - model.accelerations(*minus, contact_state=state)
            ).ravel() / (2 * eps)
        scale = np.abs(fd).max()
        np.testing.assert_allclose(analytic.reshape(size, size), fd, atol=1e-7 * scale)
    contact_rows = np.abs(da_dr[model.in_contact(r)]).max()
    members_only, _ = model.acceleration_jacobians(r, v, contact_state=state, contact=False)
    assert np.abs(members_only[model.in_contact(r)]).max() < contact_rows  # the ground counts
