"""The contact anchors as filter states (``tenseg_gym.sensing.ContactAnchorSystem``):
f is the physics (anchors included), F and H match finite differences, the prior puts
every anchor at its node, and bad use is refused by name."""

import gymnasium as gym
import numpy as np
import pytest

import tenseg_gym  # noqa: F401 - registers the envs
from estimators import available_estimators, make_estimator
from tenseg_gym.physics import kernel
from tenseg_gym.sensing import Accelerometer, ContactAnchorSystem, shape_map
from tenseg_gym.sensing.anchors import DEFAULT_NOISE_SAMPLES, AnchoredFilter
from tests.tensegrity_helpers import load_benchmark_script


def _resting(env_id="TensegGym/PrismRoll-v0", sensor="imu+contact", steps=30, seed=0):
    """(system, truth's x, r, v, contact state) after ``steps`` zero-action steps."""
    env = gym.make(env_id, sensor=sensor, reset_noise_scale=2e-4)
    base = env.unwrapped
    env.reset(seed=seed)
    for _ in range(steps):
        env.step(np.zeros(env.action_space.shape))
    system = base.control_view().system
    x = system.state(base._r[0], base._v[0])
    r, v = system.positions(x)
    return system, x, r, v, base.contact_state


def _anchored(system, x, contact):
    plant = ContactAnchorSystem(system)
    plant.contact_flags = contact[:, -1].copy()
    return plant, np.concatenate([x, contact[:, :-2].ravel()])


def test_f_is_the_physics_with_its_anchors():
    """From the truth's own (r, v, contact state), f gives the kernel's step of them
    (no process noise): state and anchors, and end_flags the kernel's flags."""
    system, x, r, v, contact = _resting()
    plant, xa = _anchored(system, x, contact)
    model = system.model
    u = np.full(system.dim_u, 0.01)
    r1, v1, c1 = r.copy(), v.copy(), contact.copy()
    kernel.step_n(
        r1, v1, system.substeps, system.physics_dt, system.method, model.law,
        model.rest_lengths(u), model.inv_mass, model.external_forces, model.gravity,
        model.contact, c1, np.empty((8, model.n_nodes, model.dim)),
    )  # fmt: skip
    expected = np.concatenate([system.state(r1, v1), c1[:, :-2].ravel()])
    np.testing.assert_allclose(plant.f(xa, u), expected, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(plant.end_flags(xa, u), c1[:, -1])
    assert np.sum(contact[:, -1]) >= 3  # resting on (at least) three stuck end caps


def test_F_and_H_match_finite_differences():
    system, x, _, _, contact = _resting()
    plant, xa = _anchored(system, x, contact)
    u = np.zeros(system.dim_u)
    f0, F = plant.f_and_F(xa, u)
    np.testing.assert_array_equal(f0, plant.f(xa, u))
    y0, H = plant.h_and_H(xa)
    np.testing.assert_array_equal(y0, plant.h(xa))
    scale = np.ones(plant.dim_x)
    scale[: system.n_z] = 1e-7  # positions (m), velocities (m/s), anchors (m)
    scale[system.n_z : 2 * system.n_z] = 1e-6
    scale[plant.base_dim_x :] = 1e-8
    scale[2 * system.n_z : plant.base_dim_x] = 1e-7
    F_fd = np.zeros_like(F)
    H_fd = np.zeros_like(H)
    for c in range(plant.dim_x):
        e = np.zeros(plant.dim_x)
        e[c] = scale[c]
        F_fd[:, c] = (plant.f(xa + e, u) - plant.f(xa - e, u)) / (2 * scale[c])
        H_fd[:, c] = (plant.h(xa + e) - plant.h(xa - e)) / (2 * scale[c])
    anchors = slice(plant.base_dim_x, None)
    # the anchor columns are what this system adds; they are not small: H reads k_t / m
    # (1e5 N/m on 0.15 kg end caps, through the bar frames), F moves the nodes with them
    assert np.abs(H[:, anchors]).max() > 1e5
    assert np.abs(F[:, anchors]).max() > 10.0
    for exact, fd in ((F, F_fd), (H, H_fd)):  # column by column, to each column's scale
        scale = np.abs(exact).max(axis=0, keepdims=True) + 1e-12
        np.testing.assert_allclose(exact / scale, fd / scale, rtol=0, atol=1e-5)


def test_accelerometer_anchor_jacobian_matches_finite_differences():
    system, _, r, v, contact = _resting(sensor="cable-lengths")
    model = system.model
    sensor = Accelerometer(nodes=[0, 1, 2, 3])
    J = sensor.anchor_jacobian(model, r, v, contact_state=contact)
    up = model.dim - 1
    fd = np.zeros_like(J)
    for i in range(model.n_nodes):
        for a in range(up):
            plus, minus = contact.copy(), contact.copy()
            plus[i, a] += 1e-8
            minus[i, a] -= 1e-8
            fd[:, i, a] = (
                sensor.value(model, r, v, contact_state=plus)
                - sensor.value(model, r, v, contact_state=minus)
            ) / 2e-8
    assert np.abs(J).max() > 1e3
    np.testing.assert_allclose(J, fd, rtol=1e-5, atol=1e-4)


def test_initial_prior_puts_the_anchors_at_the_nodes():
    env = gym.make("TensegGym/PrismRoll-v0", sensor="imu+contact")
    view = env.unwrapped.control_view()
    plant = ContactAnchorSystem(view.system)
    xa, Pa = plant.initial(view.x_eq, view.initial_covariance)
    r, _ = view.system.positions(view.x_eq)
    np.testing.assert_array_equal(plant.split(xa)[1], r[:, :-1])
    touching = view.system.model.in_contact(r)
    np.testing.assert_array_equal(plant.contact_flags, touching.astype(float))
    # an anchor and its node's tangential position are one variable at the start
    bx = view.system.dim_x
    rows = plant._anchors_from_x
    cross = Pa[bx:, :bx]
    np.testing.assert_allclose(cross, rows @ view.initial_covariance, rtol=1e-12, atol=1e-18)
    assert np.all(np.linalg.eigvalsh(Pa) > 0)


def test_refuses_a_model_without_ground_and_bad_states():
    env = gym.make("TensegGym/Prism-v0")
    with pytest.raises(ValueError, match="no ground"):
        ContactAnchorSystem(env.unwrapped.control_view().system)
    with pytest.raises(TypeError, match="TensegritySystem"):
        ContactAnchorSystem(object())
    roll = gym.make("TensegGym/PrismRoll-v0")
    plant = ContactAnchorSystem(roll.unwrapped.control_view().system)
    with pytest.raises(ValueError, match=r"x must have shape \(48,\)"):
        plant.f(np.zeros(3), np.zeros(plant.dim_u))
    with pytest.raises(ValueError, match="finite"):
        plant.h(np.full(plant.dim_x, np.nan))


def test_estimator_wrapper_runs_the_anchored_filter_and_reports_the_state():
    from gymnasium.utils.env_checker import check_env

    kwargs = {"sensor": "imu+contact", "estimator": "ekf", "reset_noise_scale": 2e-4}
    plain = gym.make("TensegGym/PrismRoll-v0", **kwargs)
    env = gym.make("TensegGym/PrismRoll-v0", **kwargs, estimator_options={"contact_anchors": True})
    assert env.observation_space == plain.observation_space  # the anchors are not observed
    obs, info = env.reset(seed=1)
    assert obs.shape == env.observation_space.shape
    wrapper = env
    while not hasattr(wrapper, "estimator"):
        wrapper = wrapper.env
    assert wrapper.estimator.name == "ekf+anchors"
    assert wrapper.estimator.dim_x == 36  # the env's state; the filter inside carries more:
    assert wrapper.estimator.inner.dim_x == 48  # 36 + 6 nodes x 2 tangential axes
    for _ in range(5):
        obs, _, _, _, info = env.step(np.zeros(env.action_space.shape))
    assert info["estimate"].shape == (36,) and info["covariance"].shape == (36, 36)
    np.testing.assert_array_equal(obs[:36], info["estimate"])
    assert info["contact_anchors"].shape == (6, 2)
    check_env(env.unwrapped)
    check_env(env, skip_render_check=True)


def test_anchored_filter_knows_how_far_the_springs_are_stretched():
    """What the accelerometers see of the anchors is the stuck end caps' spring offsets
    a - r_t (micrometres): over 5 seeded episodes at step 30 their errors are
    chi-square consistent with the filter's covariance (sum of NEES below its 99.9 %
    quantile), the unobservable horizontal position aside."""
    from scipy.stats import chi2

    total, dof = 0.0, 0
    for seed in range(5):
        env = gym.make(
            "TensegGym/PrismRoll-v0", sensor="imu+contact", estimator="ekf",
            reset_noise_scale=2e-4, estimator_options={"contact_anchors": True},
        )  # fmt: skip
        wrapper = env
        while not hasattr(wrapper, "estimator"):
            wrapper = wrapper.env
        plant, system = wrapper.estimator.plant, wrapper.system
        env.reset(seed=seed)
        for _ in range(30):
            _, _, _, _, info = env.step(np.zeros(env.action_space.shape))
        truth = env.unwrapped.contact_state
        stuck = np.flatnonzero((truth[:, -1] > 0.5) & (plant.contact_flags > 0.5))
        assert stuck.size >= 1
        rt, _ = system.positions(info["state"])
        re, _ = system.positions(info["estimate"])
        error = ((info["contact_anchors"] - re[:, :2]) - (truth[:, :2] - rt[:, :2]))[stuck]
        # the offsets' covariance from P through d(a - r_t)/d x_a
        rows = np.concatenate([2 * stuck, 2 * stuck + 1])
        order = np.argsort(rows)
        J = np.hstack([-plant._anchors_from_x, np.eye(plant.n_anchors)])[rows[order]]
        P = wrapper.estimator.inner.P_post  # the augmented covariance
        e = error.ravel()  # node-major: (node, axis)
        total += e @ np.linalg.solve(J @ P @ J.T, e)
        dof += e.size
    assert total <= chi2.ppf(0.999, dof)


def test_canonical_removes_what_the_robot_cannot_see_and_nothing_else():
    """heading and horizontal position (k = 3) with the robot's suite: A N = I, A reads no
    anchor, a turn and shift of nodes and anchors together maps to the same canonical
    state, f commutes with it and h (at rest) does not change; with ranges to fixed
    anchors (imu+uwb) the sensor sees both: k = 0."""
    system, x, r, v, contact = _resting()
    plant, xa = _anchored(system, x, contact)
    x_c, N, A = plant.canonical(xa)
    assert N.shape == (plant.dim_x, 3)
    np.testing.assert_allclose(A @ N, np.eye(3), atol=1e-12)
    assert np.all(A[:, plant.base_dim_x :] == 0.0)
    angle = 0.4
    turn = np.array(
        [[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]]
    )
    shift = np.array([0.3, -0.7, 0.0])
    anchors3 = np.zeros((r.shape[0], 3))
    anchors3[:, :2] = contact[:, :2]
    moved = np.concatenate(
        [system.state(r @ turn.T + shift, v @ turn.T), (anchors3 @ turn.T + shift)[:, :2].ravel()]
    )
    np.testing.assert_allclose(plant.canonical(moved)[0], x_c, atol=1e-12)
    u = np.zeros(plant.dim_u)
    np.testing.assert_allclose(
        plant.canonical(plant.f(moved, u))[0], plant.canonical(plant.f(xa, u))[0], atol=1e-11
    )
    at_rest = np.concatenate([system.state(r, 0 * v), contact[:, :2].ravel()])
    moved_rest = np.concatenate(
        [system.state(r @ turn.T + shift, 0 * v), (anchors3 @ turn.T + shift)[:, :2].ravel()]
    )
    np.testing.assert_allclose(plant.h(moved_rest), plant.h(at_rest), atol=1e-9)
    seen = ContactAnchorSystem(
        gym.make("TensegGym/PrismRoll-v0", sensor="imu+uwb").unwrapped.control_view().system
    )
    xu = np.concatenate([seen.base.reference_state, np.zeros(seen.n_anchors)])
    assert seen.canonical(xu)[1].shape == (seen.dim_x, 0)


@pytest.mark.parametrize("estimator", ["ukf", "quotient-ekf"])
def test_anchored_ukf_and_quotient_filters_run_in_the_env(estimator):
    env = gym.make(
        "TensegGym/PrismRoll-v0", sensor="imu+contact", estimator=estimator,
        reset_noise_scale=2e-4, estimator_options={"contact_anchors": True},
    )  # fmt: skip
    env.reset(seed=0)
    for _ in range(3):
        obs, _, _, _, info = env.step(np.zeros(env.action_space.shape))
    assert np.isfinite(obs).all() and info["covariance"].shape == (36, 36)
    assert np.all(np.linalg.eigvalsh(info["covariance"]) > 0)


def test_contact_flags_are_checked():
    system, x, _, _, contact = _resting(steps=1)
    plant = ContactAnchorSystem(system)
    with pytest.raises(ValueError, match=r"contact_flags must be \(6,\) of 0.0 and 1.0"):
        plant.contact_flags = np.zeros(5)
    with pytest.raises(ValueError, match="contact_flags"):
        plant.contact_flags = np.full(6, np.nan)


@pytest.mark.parametrize(
    ("env_id", "estimator", "match"),
    [
        ("TensegGym/Prism-v0", "ekf", "needs an env on the ground"),
        ("TensegGym/PrismRoll-v0", "kalman", "contact_anchors runs"),
        ("TensegGym/PrismRoll-v0", "quotient-ekf-2", "contact_anchors runs"),
    ],
)
def test_contact_anchors_refuses_what_it_cannot_run(env_id, estimator, match):
    with pytest.raises(ValueError, match=match):
        gym.make(env_id, estimator=estimator, estimator_options={"contact_anchors": True})


@pytest.mark.parametrize(
    ("env_id", "estimator", "match"),
    [
        ("TensegGym/Prism-v0", "ekf", "needs an env on the ground"),
        ("TensegGym/PrismRoll-v0", "kalman", "contact_anchors runs"),
    ],
)
def test_native_vector_env_refuses_what_it_cannot_anchor(env_id, estimator, match):
    """The native vector env's contact_anchors gives the single env's errors."""
    with pytest.raises(ValueError, match=match):
        gym.make_vec(
            env_id, 2, vectorization_mode="vector_entry_point",
            estimator=estimator, estimator_options={"contact_anchors": True},
        )  # fmt: skip


def test_anchored_filters_are_estimators_by_name():
    """``"ekf+anchors"`` (and ukf, quotient-ekf) are registered: the env option and the
    name give the same filter, bit for bit; the filter refuses what it cannot run."""
    assert {"ekf+anchors", "ukf+anchors", "quotient-ekf+anchors"} <= set(available_estimators())
    kwargs = {"sensor": "imu+contact", "reset_noise_scale": 2e-4}
    by_name = gym.make("TensegGym/PrismRoll-v0", estimator="ekf+anchors", **kwargs)
    by_option = gym.make(
        "TensegGym/PrismRoll-v0", estimator="ekf", estimator_options={"contact_anchors": True},
        **kwargs,
    )  # fmt: skip
    for env in (by_name, by_option):
        env.reset(seed=4)
    for _ in range(5):
        a, _, _, _, info_a = by_name.step(np.zeros(by_name.action_space.shape))
        b, _, _, _, info_b = by_option.step(np.zeros(by_option.action_space.shape))
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(info_a["contact_anchors"], info_b["contact_anchors"])
    view = gym.make("TensegGym/PrismRoll-v0").unwrapped.control_view()
    with pytest.raises(ValueError, match="needs P0"):
        make_estimator("ekf+anchors", view.system, x0=view.x_eq)
    with pytest.raises(ValueError, match="runs one of"):
        AnchoredFilter("kalman", view.system, view.x_eq, view.initial_covariance)
    free = gym.make("TensegGym/Prism-v0").unwrapped.control_view()
    with pytest.raises(ValueError, match="on the ground"):
        make_estimator("ekf+anchors", free.system, x0=free.x_eq, P0=free.initial_covariance)
    with pytest.raises(ValueError, match="on the ground"):
        gym.make("TensegGym/Prism-v0", estimator="ukf+anchors")


def test_env_contact_state_is_a_copy_of_the_physics():
    env = gym.make("TensegGym/PrismRoll-v0")
    with pytest.raises(RuntimeError, match="reset"):
        env.unwrapped.contact_state  # noqa: B018
    env.reset(seed=0)
    before = env.unwrapped.contact_state
    assert before.shape == (6, 4) and before[:, -1].sum() >= 1  # an end cap stuck
    state = env.unwrapped.contact_state
    state[:] = 0.0
    np.testing.assert_array_equal(env.unwrapped.contact_state, before)  # the copy changed
    free = gym.make("TensegGym/Prism-v0")
    free.reset(seed=0)
    assert free.unwrapped.contact_state is None


def test_anchored_filter_is_the_marginal_of_the_filter_it_runs():
    """AnchoredFilter = an EKF on the ContactAnchorSystem with the flags advanced along its
    mean, seen through the base state: x, P (after predict and after update), y_res, S,
    rows equal those of that EKF run by hand, bit for bit, with dropouts (NaN) and a
    reading beyond the bound (rejected and counted once, by the outer filter)."""
    from estimators import EKF

    system, x, r, v, contact = _resting(steps=20)
    view_P0 = 1e-8 * np.eye(system.dim_x)
    est = make_estimator("ekf+anchors", system, x0=x, P0=view_P0)
    assert est.plant.noise_samples == DEFAULT_NOISE_SAMPLES > 0  # the EKF's default
    plant = ContactAnchorSystem(system, noise_samples=DEFAULT_NOISE_SAMPLES)
    xa0, Pa0 = plant.initial(x, view_P0)
    ref = EKF(plant, x0=xa0, P0=Pa0)
    d = system.dim_x
    rng = np.random.default_rng(0)
    u = np.zeros(system.dim_u)
    for k in range(4):
        flags = plant.end_flags(ref.x, u)
        ref.predict(u)
        plant.contact_flags = flags
        est.predict(u)
        np.testing.assert_array_equal(est.x, ref.x[:d])
        np.testing.assert_array_equal(est.P, ref.P[:d, :d])
        y = plant.h(ref.x) + 1e-3 * rng.standard_normal(system.dim_y)
        y[[1, 5]] = np.nan  # dropouts
        if k == 2:
            y[0] = 1e9  # beyond the bound: rejected by est, a dropout for the reference
        before = est.rejected
        est.update(y)
        ref.update(np.where(np.abs(y) > est.measurement_bound, np.nan, y))
        assert est.rejected - before == (1 if k == 2 else 0)
        assert ref.rejected == 0
        np.testing.assert_array_equal(est.x_post, ref.x_post[:d])
        np.testing.assert_array_equal(est.P_post, ref.P_post[:d, :d])
        np.testing.assert_array_equal(est.y_res, ref.y_res)
        np.testing.assert_array_equal(est.S, ref.S)
        np.testing.assert_array_equal(est.rows, ref.rows)
        np.testing.assert_array_equal(est.anchors, plant.split(ref.x_post)[1])
    with pytest.raises(ValueError, match=r"ekf\+anchors: reset needs P0"):
        est.reset(x)
    est.reset(None, view_P0)  # default: the reference state
    np.testing.assert_array_equal(est.x_post, system.reference_state)


def _shape_script_and_resting_prism():
    """(benchmarks/shape_consistency.py as a module, PrismRoll-v0's system, its model, the
    resting node positions (n, 3) m)."""
    script = load_benchmark_script("shape_consistency")
    env = gym.make("TensegGym/PrismRoll-v0")
    system = env.unwrapped.control_view().system
    env.close()
    r, _ = system.positions(system.reference_state)
    return script, system, system.model, r


def test_feet_spread_weights_average_the_distances_between_resting_feet():
    """``benchmarks/shape_consistency.py --feet``: w . s is the mean distance between
    every two nodes touching the ground at rest (the prism rests on the triangle of
    nodes 0, 1, 2, the lowest ones), and a pose with fewer than two feet is refused by
    name."""
    script, system, model, r = _shape_script_and_resting_prism()
    np.testing.assert_array_equal(np.sort(np.argsort(r[:, -1])[:3]), [0, 1, 2])
    w = script._feet_weights(r, model)
    pairs = [(0, 1), (0, 2), (1, 2)]
    direct = np.mean([np.linalg.norm(r[a] - r[b]) for a, b in pairs])
    s, _ = shape_map(system, system.reference_state, jacobian=False)
    assert w @ s == pytest.approx(direct, rel=1e-12)
    assert np.count_nonzero(w) == 3
    assert np.all(w[s.size // 2 :] == 0)  # distances only, no rates
    lifted = r.copy()
    lifted[:, -1] += 1.0
    with pytest.raises(ValueError, match="two or more nodes on the ground"):
        script._feet_weights(lifted, model)


def test_touching_heights_read_the_estimates_height_of_the_truths_feet():
    """``benchmarks/shape_consistency.py --touching``: for the nodes the truth has on the
    ground (the resting prism's 0, 1, 2, sunk by their load), the estimate's height above
    the ground plane: the truth's own (minus its penetration, < 0) when the estimate is
    the truth, 2 mm more when the estimate is 2 mm higher; nothing when the truth is in
    the air, whatever the estimate."""
    script, system, model, r = _shape_script_and_resting_prism()
    own = script.touching_heights(model, r, r)
    np.testing.assert_allclose(own, -model.penetration(r)[[0, 1, 2]], rtol=0, atol=0)
    assert own.shape == (3,) and np.all(own < 0)
    hovering = r.copy()
    hovering[:, -1] += 2e-3
    np.testing.assert_allclose(script.touching_heights(model, r, hovering), own + 2e-3, atol=1e-15)
    assert script.touching_heights(model, hovering + [0, 0, 1.0], r).shape == (0,)


def test_oracle_flags_make_the_filter_run_on_the_truths_flags():
    """``--oracle-flags``: after the reset the anchored filter holds the physics' flags,
    each predict runs from the physics' flags at the step's start, and the update holds
    those at its end; without it they differ at some steps (the filter advances its
    flags along its mean), so the substitution is what makes them equal."""
    script = load_benchmark_script("shape_consistency")

    def mismatches(oracle: bool) -> int:
        env = gym.make(
            "TensegGym/PrismRoll-v0", estimator="ekf+anchors", sensor="imu+contact",
            reset_noise_scale=2e-4,
        )  # fmt: skip
        estimator = script._estimator_of(env)
        if oracle:
            script._oracle_flags(env, estimator)
        used = []  # the flags each predict of the inner filter runs from
        inner_predict = estimator.inner.predict

        def recording(u):
            used.append(estimator.plant.contact_flags.copy())
            inner_predict(u)

        estimator.inner.predict = recording
        env.reset(seed=0)
        truth = env.unwrapped.contact_state[:, -1].copy()
        count = int(np.any(estimator.plant.contact_flags != truth))
        for _ in range(30):
            start = truth
            env.step(np.zeros(env.action_space.shape))
            truth = env.unwrapped.contact_state[:, -1].copy()
            count += int(np.any(used[-1] != start))
            count += int(np.any(estimator.plant.contact_flags != truth))
        env.close()
        assert len(used) == 30
        return count

    assert mismatches(oracle=False) > 0
    assert mismatches(oracle=True) == 0


def test_noise_samples_average_the_step_over_antithetic_noise():
    """``noise_samples`` = M: f (and f_and_F's value) is the mean over M fixed node-force
    sequences, M / 2 antithetic pairs about the model's external forces, of the step each
    would take alone (a one-copy kernel call per sequence here); F stays the noise-free
    step's; a bad M is refused by name."""
    system, x, r, v, contact = _resting(steps=20)
    model = system.model
    plant, xa = _anchored(system, x, contact)
    sampled = ContactAnchorSystem(system, noise_samples=8)
    sampled.contact_flags = plant.contact_flags
    drawn = sampled._noise_forces
    forces = sampled._heading_noise_forces(r)  # as drawn, turned into the state's heading
    com = np.average(r, axis=0, weights=model.masses)
    turned_pose = _turned_about_the_vertical(system, xa, 1.0, com)
    turned = sampled._heading_noise_forces(system.positions(turned_pose[: system.dim_x])[0])
    pairs = np.broadcast_to(2 * model.external_forces, forces[:4].shape)
    for sequences in (drawn, forces, turned):
        assert sequences.shape == (8, system.substeps, model.n_nodes, model.dim)
        np.testing.assert_allclose(sequences[:4] + sequences[4:], pairs, atol=1e-12)
        assert np.std(sequences - model.external_forces) > 0.5 * system.process_force_std
        np.testing.assert_allclose(  # a turn about the vertical: the same norms, the same z
            np.linalg.norm(sequences - model.external_forces, axis=-1),
            np.linalg.norm(drawn - model.external_forces, axis=-1), rtol=1e-12,
        )  # fmt: skip
        np.testing.assert_allclose(sequences[..., 2], drawn[..., 2], rtol=0, atol=1e-12)
    noise, noise_turned = forces - model.external_forces, turned - model.external_forces
    c, s = np.cos(1.0), np.sin(1.0)  # the pose turned by +1 rad: its noise turned alike
    np.testing.assert_allclose(
        noise_turned[..., 0], c * noise[..., 0] - s * noise[..., 1], atol=1e-9
    )
    np.testing.assert_allclose(
        noise_turned[..., 1], s * noise[..., 0] + c * noise[..., 1], atol=1e-9
    )
    u = np.full(system.dim_u, 1e-3)
    steps = []
    for sequence in forces:
        rb, vb = r[None].copy(), v[None].copy()
        state = sampled.contact_state(xa)[None].copy()
        model.step_batch(
            rb, vb, u, system.physics_dt, substeps=system.substeps, forces=sequence[None],
            integrator=system.integrator, contact_state=state,
        )  # fmt: skip
        steps.append(np.concatenate([system.state(rb[0], vb[0]), state[0, :, :-2].ravel()]))
    mean = np.mean(steps, axis=0)
    np.testing.assert_allclose(sampled.f(xa, u), mean, rtol=1e-13, atol=1e-15)
    f, F = sampled.f_and_F(xa, u)
    np.testing.assert_array_equal(f, sampled.f(xa, u))
    np.testing.assert_array_equal(F, plant.F(xa, u))
    for bad in (3, -2, True, 2.0):
        with pytest.raises(ValueError, match="noise_samples must be an even whole number"):
            ContactAnchorSystem(system, noise_samples=bad)


def _turned_about_the_vertical(system, xa, angle, com):
    """x_a (state and anchors) turned by ``angle`` rad about the vertical through the
    point ``com`` (3,) m: nodes, velocities and anchors alike."""
    d = system.dim_x
    r, v = system.positions(xa[:d])
    c, s = np.cos(angle), np.sin(angle)
    turn = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    anchors = xa[d:].reshape(-1, 2)
    anchors = (anchors - com[:2]) @ turn[:2, :2].T + com[:2]
    turned = system.state((r - com) @ turn.T + com, v @ turn.T)
    return np.concatenate([turned, anchors.ravel()])


def test_noise_mean_turns_with_the_state():
    """The predict's mean over the noise commutes with a turn about the vertical, as the
    physics does (the sequences are fixed in the state's heading, not in world axes):
    f(turned x_a) = turned f(x_a) to rounding, on a resting PrismRoll-v0 (turned 1 rad
    away from the reference's heading first) whose feet slip under the noise; with the
    sequences fixed in world axes (as drawn) it is off by far more, so the turn is what
    makes them equal (measured: 1.5e-10 of the one-step spread at most, against 2.0-4.1
    in world axes)."""
    system, x, r, v, contact = _resting(steps=30)
    plant, xa = _anchored(system, x, contact)
    sampled = ContactAnchorSystem(system, noise_samples=DEFAULT_NOISE_SAMPLES)
    sampled.contact_flags = plant.contact_flags
    u = np.zeros(system.dim_u)
    scale = np.sqrt(np.diag(sampled.Q))  # one step's spread per entry
    com = np.average(r, axis=0, weights=system.model.masses)  # the axis: through x_a's
    xa = _turned_about_the_vertical(system, xa, 1.0, com)  # start away from the reference
    step = sampled.f(xa, u)
    as_drawn = sampled._heading_noise_forces
    for angle in (0.7, -2.1, np.pi):
        turned = _turned_about_the_vertical(system, xa, angle, com)
        expected = _turned_about_the_vertical(system, step, angle, com)
        error = np.max(np.abs(sampled.f(turned, u) - expected) / scale)
        assert error < 1e-6
        sampled._heading_noise_forces = lambda r: sampled._noise_forces  # world axes
        try:
            fixed_in_world = np.max(np.abs(sampled.f(turned, u) - expected) / scale)
        finally:
            sampled._heading_noise_forces = as_drawn
        assert fixed_in_world > 1e-3


def test_noise_mean_predicts_the_feet_creep_and_nothing_where_nothing_slips():
    """On a resting PrismRoll-v0 the mean step under the noise moves the feet (the nodes
    on the ground at rest) closer together than the noise-free step does: their slips go
    the way the loads push (3 um a step measured); on IcosahedronRoll-v0, whose end caps
    do not slip at rest, the antithetic pairs cancel the noise's linear part and the
    mean is the noise-free step to far below the one-step spread (measured 1.8e-4 of it
    at most; 3.5 on the prism, the creep)."""
    cases = (("TensegGym/PrismRoll-v0", True), ("TensegGym/IcosahedronRoll-v0", False))
    for env_id, creeps in cases:
        system, x, r, v, contact = _resting(env_id=env_id, steps=30)
        plant, xa = _anchored(system, x, contact)
        sampled = ContactAnchorSystem(system, noise_samples=DEFAULT_NOISE_SAMPLES)
        sampled.contact_flags = plant.contact_flags
        u = np.zeros(system.dim_u)
        still, mean = plant.f(xa, u), sampled.f(xa, u)
        model = system.model
        w = load_benchmark_script("shape_consistency")._feet_weights(
            system.positions(system.reference_state)[0], model
        )
        d = system.dim_x
        spread = [w @ shape_map(system, state[:d], jacobian=False)[0] for state in (still, mean)]
        spread_of_noise = np.sqrt(np.diag(sampled.Q))
        if creeps:
            assert spread[1] - spread[0] < -1e-6
        else:
            assert abs(spread[1] - spread[0]) < 1e-9
            assert np.max(np.abs(mean - still) / spread_of_noise) < 1e-3
