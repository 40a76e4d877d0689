"""A gyroscope bias as estimator states (issue 14: "a constant bias per episode (a bias
state the estimators can carry, as an option)"): ``estimators.OffsetAugmented``."""

import gymnasium as gym
import numpy as np
import pytest

import tenseg_gym  # noqa: F401 - registers the envs
from estimators import OffsetAugmented, QuotientEKF, anees_band
from tenseg_gym.physics.philox import draw_key
from tenseg_gym.sensing import CableLengthSensor, Gyroscope, SensorSuite
from tenseg_gym.sensing.rollout import rollout

BIAS_STD = 0.05  # rad/s, five times the gyroscope's white noise
GYRO_NOISE = 0.01  # rad/s


def _x_with_biased_gyro():
    suite = SensorSuite(
        [CableLengthSensor(noise_std=0.002), Gyroscope(noise_std=GYRO_NOISE, bias_std=BIAS_STD)]
    )
    env = gym.make("TensegGym/X-v0", sensor=suite)
    view = env.unwrapped.control_view()
    rows = np.flatnonzero(suite.offset_std(view.system.model) > 0)
    return suite, env.unwrapped.task, view, rows


def test_augmented_jacobians_match_finite_differences():
    _, _, view, rows = _x_with_biased_gyro()
    aug = OffsetAugmented(view.system, rows)
    rng = np.random.default_rng(0)
    x_a = aug.join(view.x_eq + 1e-3 * rng.standard_normal(view.x_eq.size), [0.02, -0.03])
    u = np.zeros(aug.dim_u)
    eps = 1e-6
    basis = np.eye(aug.dim_x)
    F_fd = np.array(
        [(aug.f(x_a + eps * e, u) - aug.f(x_a - eps * e, u)) / (2 * eps) for e in basis]
    )
    H_fd = np.array([(aug.h(x_a + eps * e) - aug.h(x_a - eps * e)) / (2 * eps) for e in basis])
    np.testing.assert_allclose(aug.F(x_a, u), F_fd.T, atol=1e-6)
    np.testing.assert_allclose(aug.H(x_a), H_fd.T, atol=1e-6)
    # the biases: constant, read one-to-one on their rows
    np.testing.assert_array_equal(aug.f(x_a, u)[aug.n_base :], [0.02, -0.03])
    np.testing.assert_allclose(
        aug.h(x_a) - view.system.h(aug.split(x_a)[0]), aug.E @ [0.02, -0.03], atol=1e-15
    )
    # the symmetry leaves the biases alone
    x_c, N, A = aug.canonical(x_a)
    np.testing.assert_array_equal(x_c[aug.n_base :], [0.02, -0.03])
    np.testing.assert_allclose(A @ N, np.eye(N.shape[1]), atol=1e-10)


def test_augmented_refuses_bad_rows_and_std():
    _, _, view, _ = _x_with_biased_gyro()
    system = view.system
    with pytest.raises(ValueError, match="rows must lie in"):
        OffsetAugmented(system, [system.dim_y])
    with pytest.raises(ValueError, match="distinct"):
        OffsetAugmented(system, [1, 1])
    with pytest.raises(ValueError, match="integers"):
        OffsetAugmented(system, [0.5])
    with pytest.raises(ValueError, match="drift_std"):
        OffsetAugmented(system, [0], drift_std=-1.0)
    with pytest.raises(ValueError, match="offset_std"):
        OffsetAugmented(system, [0]).initial_covariance(view.initial_covariance, 0.0)
    with pytest.raises(TypeError, match="NonlinearSystem"):
        OffsetAugmented(object(), [0])


@pytest.mark.slow
def test_bias_state_estimates_the_gyro_bias_the_plain_filter_is_biased():
    """20 seeded runs of 100 steps on the X with cable lengths and a gyroscope biased by
    N(0, 0.05^2) rad/s per bar: the quotient EKF with the bias states has its final bias
    error chi-square consistent (ANEES of the 2 biases in the 95 % band) and zero-mean gyro
    innovations (time mean over the second half at the white-noise level); the same filter
    without them keeps a gyro innovation of the size of the bias."""
    suite, task, view, rows = _x_with_biased_gyro()
    system = view.system
    aug = OffsetAugmented(system, rows)
    runs, steps = 20, 100
    bias_nees, mean_plain, mean_aug = [], [], []
    for seed in range(runs):
        rng = np.random.default_rng(seed)
        r0, v0 = task.initial_state(rng)
        truth = rollout(system, r0, v0, steps, np.random.default_rng(1000 + seed))
        key = draw_key(np.random.default_rng(1000 + seed))  # the key rollout drew
        bias = suite.episode_offsets(system.model, key[None])[0][rows]
        plain = QuotientEKF(system, x0=view.x_eq, P0=view.initial_covariance)
        P0 = aug.initial_covariance(view.initial_covariance, BIAS_STD)
        carried = QuotientEKF(aug, x0=aug.join(view.x_eq), P0=P0)
        late_plain, late_aug = [], []
        for k in range(steps + 1):
            if k:
                plain.predict(truth.u[k - 1])
                carried.predict(truth.u[k - 1])
            plain.update(truth.y[k])
            carried.update(truth.y[k])
            if k > steps // 2:
                late_plain.append(plain.y_res[rows])
                late_aug.append(carried.y_res[rows])
        error = aug.split(carried.x_post)[1] - bias
        P_bias = carried.P_post[aug.n_base :, aug.n_base :]
        bias_nees.append(error @ np.linalg.solve(P_bias, error))
        mean_plain.append(np.mean(late_plain, axis=0))
        mean_aug.append(np.mean(late_aug, axis=0))
    lo, hi = anees_band(rows.size, runs)
    assert lo <= np.mean(bias_nees) <= hi
    white = GYRO_NOISE / np.sqrt(steps // 2)  # rad/s: the time mean of white innovations
    assert np.sqrt(np.mean(np.square(mean_aug))) < 2 * white
    assert np.sqrt(np.mean(np.square(mean_plain))) > 10 * white


def test_env_estimator_option_carries_the_gyro_bias():
    """``gym.make(..., estimator_options={"sensor_offsets": True})``: the filter carries
    the biases as states, the observation stays the env's state, ``info["sensor_offsets"]``
    holds the estimate; over 5 seeded episodes of 100 steps the final bias errors are
    chi-square consistent (sum of NEES below its 99.9 % quantile), and the difference of
    the two bars' biases is learnt (error 5x below the prior; their common part reads as a
    spin of the whole X, which cable lengths cannot see, and stays uncertain)."""
    from scipy.stats import chi2

    suite, _, view, rows = _x_with_biased_gyro()
    plain = gym.make("TensegGym/X-v0", sensor=suite, estimator="quotient-ekf")
    total, errors = 0.0, []
    for seed in range(5):
        env = gym.make(
            "TensegGym/X-v0", sensor=suite, estimator="quotient-ekf",
            estimator_options={"sensor_offsets": True},
        )  # fmt: skip
        assert env.observation_space == plain.observation_space
        wrapper = env
        while not hasattr(wrapper, "offsets"):
            wrapper = wrapper.env
        assert wrapper.estimator.dim_x == view.system.dim_x + rows.size
        env.reset(seed=seed)
        for _ in range(100):
            obs, _, _, _, info = env.step(np.zeros(env.action_space.shape))
        assert info["estimate"].shape == (view.system.dim_x,)
        assert info["covariance"].shape == (view.system.dim_x,) * 2
        np.testing.assert_array_equal(obs, info["estimate"])
        truth = suite.episode_offsets(view.system.model, env.unwrapped._key)[0][rows]
        error = info["sensor_offsets"] - truth
        P = wrapper.estimator.P_post[view.system.dim_x :, view.system.dim_x :]
        total += error @ np.linalg.solve(P, error)
        errors.append(error)
    assert total <= chi2.ppf(0.999, 5 * rows.size)
    difference = np.array(errors) @ [1.0, -1.0]
    assert np.sqrt(np.mean(difference**2)) < BIAS_STD / 5


def test_env_sensor_offsets_refuses_what_it_cannot_run():
    with pytest.raises(ValueError, match="has no offsets"):
        gym.make("TensegGym/X-v0", estimator="ekf", estimator_options={"sensor_offsets": True})
    suite, _, _, _ = _x_with_biased_gyro()
    with pytest.raises(ValueError, match="do not combine"):
        gym.make(
            "TensegGym/X-v0", sensor=suite, estimator="ekf",
            estimator_options={"sensor_offsets": True, "contact_anchors": True},
        )  # fmt: skip
    with pytest.raises(ValueError, match="sensor_offsets runs"):
        gym.make(
            "TensegGym/X-v0", sensor=suite, estimator="kalman",
            estimator_options={"sensor_offsets": True},
        )  # fmt: skip
    vector = dict(vectorization_mode="vector_entry_point", sensor=suite)
    for name, options, match in (
        ("kalman", {"sensor_offsets": True}, "sensor_offsets runs"),
        ("ekf", {"sensor_offsets": True, "contact_anchors": True}, "do not combine"),
    ):  # the native vector env gives the single env's errors
        with pytest.raises(ValueError, match=match):
            gym.make_vec("TensegGym/X-v0", 2, estimator=name, estimator_options=options, **vector)
    with pytest.raises(ValueError, match="has no offsets"):
        gym.make_vec(
            "TensegGym/X-v0", 2, vectorization_mode="vector_entry_point", estimator="ekf",
            estimator_options={"sensor_offsets": True},
        )  # fmt: skip


def test_iterated_ekf_carries_the_offsets_too():
    """``sensor_offsets`` runs every filter of ANCHORED_BASES, the iterated EKF among them:
    it searches its update's mode on the augmented state (biases included)."""
    suite, _, view, rows = _x_with_biased_gyro()
    env = gym.make(
        "TensegGym/X-v0", sensor=suite, estimator="iekf",
        estimator_options={"sensor_offsets": True},
    )  # fmt: skip
    wrapper = env
    while not hasattr(wrapper, "offsets"):
        wrapper = wrapper.env
    est = wrapper.estimator
    assert est.iterations > 1 and est.dim_x == view.system.dim_x + rows.size
    env.reset(seed=2)
    for _ in range(20):
        _, _, _, _, info = env.step(np.zeros(env.action_space.shape))
        assert est.last_steps >= 1  # the search moved from the prior mean
    assert np.isfinite(info["sensor_offsets"]).all()
    assert info["sensor_offsets"].shape == (rows.size,)
