"""Sensor suites in the envs: their noise comes from the copy's Philox key and step
counter (white noise, range outliers, per-episode gyroscope biases), so the native vector
env equals single envs bit for bit (held observations and readings, the dropout pattern
in info["sampled"]) across autoresets; an estimator on a sensor that reads the held
control (an accelerometer) reads each copy under its own control."""

import gymnasium as gym
import numpy as np
import pytest
from scipy import stats

import tenseg_gym  # noqa: F401
from tenseg_gym.envs.task import ShapeTask
from tenseg_gym.physics import philox
from tenseg_gym.sensing import SensorSuite
from tenseg_gym.sensing.inertial import Accelerometer, Gyroscope
from tenseg_gym.sensing.ranging import RangeSensor
from tenseg_gym.sensing.sensors import CableLengthSensor


def _suite() -> SensorSuite:
    return SensorSuite(
        [
            CableLengthSensor(noise_std=0.005),
            Gyroscope(bias_std=0.02),
            Accelerometer(),
            RangeSensor(outlier_rate=0.2),
        ],
        rates=[None, 25.0, 10.0, 5.0],
    )


def _compare(env_id, n, steps, episode, **kwargs):
    envs = gym.make_vec(
        env_id, num_envs=n, vectorization_mode="vector_entry_point",
        max_episode_steps=episode, **kwargs,
    )  # fmt: skip
    singles = [gym.make(env_id, max_episode_steps=episode, **kwargs) for _ in range(n)]
    obs, infos = envs.reset(seed=11)
    for i, env in enumerate(singles):
        o, info = env.reset(seed=11 + i)
        np.testing.assert_array_equal(obs[i], o)
        np.testing.assert_array_equal(infos["measurement"][i], info["measurement"])
        np.testing.assert_array_equal(infos["sampled"][i], info["sampled"])
    rng = np.random.default_rng(2)
    done = np.zeros(n, dtype=bool)
    dropouts = resets = 0
    for _ in range(steps):
        actions = rng.uniform(-1, 1, envs.action_space.shape).astype(np.float32)
        obs, rewards, terminated, truncated, infos = envs.step(actions)
        assert np.isfinite(obs).all()  # unsampled readings are held, never NaN
        for i, env in enumerate(singles):
            if done[i]:
                resets += 1
                o, info = env.reset()
                r = 0.0
            else:
                o, r, _, _, info = env.step(actions[i])
            np.testing.assert_array_equal(obs[i], o)
            assert rewards[i] == r
            np.testing.assert_array_equal(infos["measurement"][i], info["measurement"])
            np.testing.assert_array_equal(infos["sampled"][i], info["sampled"])  # dropouts
            assert np.isfinite(info["measurement"]).all()  # held, never NaN
            if "estimate" in info:
                np.testing.assert_array_equal(infos["estimate"][i], info["estimate"])
            dropouts += int(np.count_nonzero(~info["sampled"]))
        done = terminated | truncated
    envs.close()
    return dropouts, resets


def test_vector_env_with_a_multirate_suite_equals_single_envs():
    dropouts, resets = _compare("TensegGym/Prism-v0", 3, 14, 6, sensor=_suite())
    assert dropouts > 0 and resets > 0  # both paths were exercised


def test_vector_env_with_imu_equals_single_envs():
    dropouts, resets = _compare("TensegGym/X-v0", 2, 8, 5, sensor="imu")
    assert dropouts == 0 and resets > 0


def test_vector_estimator_on_a_multirate_suite_equals_the_wrapper():
    sensor = SensorSuite([CableLengthSensor(noise_std=0.005), Gyroscope()], rates=[None, 10.0])
    dropouts, _ = _compare("TensegGym/Prism-v0", 2, 8, None, sensor=sensor, estimator="ekf")
    assert dropouts > 0


@pytest.mark.parametrize("estimator", ["ekf", "ukf"])
def test_vector_estimator_on_an_accelerometer_suite_equals_the_wrapper(estimator):
    # each copy's filter reads its accelerometers under its own held control: random
    # actions give the copies different controls, autoresets put them back to zero
    dropouts, resets = _compare("TensegGym/X-v0", 2, 8, 5, sensor="imu", estimator=estimator)
    assert dropouts == 0 and resets > 0


def test_vector_estimator_on_the_roll_envs_imu_contact_suite_equals_the_wrapper():
    dropouts, resets = _compare(
        "TensegGym/PrismRoll-v0", 2, 8, 5, sensor="imu+contact", estimator="ekf"
    )
    assert dropouts > 0 and resets > 0  # contact pseudo-measurements of free end caps


def test_suite_noise_comes_from_the_key_and_step():
    task = ShapeTask("prism", sensor=_suite())
    suite, model = task.sensor, task.model
    B = 4
    keys = np.array([philox.draw_key(np.random.default_rng(s)) for s in range(B)])
    r = np.repeat(task.r_eq[None], B, axis=0)
    v = np.zeros_like(r)
    values = suite.value(model, task.r_eq, np.zeros_like(task.r_eq))
    cables = CableLengthSensor().dim(model)
    gyro = slice(cables, cables + Gyroscope().dim(model))
    biases = []
    for step in (0, 1, 7):
        steps = np.full(B, step)
        y = task.measure(r, v, keys, steps)
        again = task.measure(r[::-1], v[::-1], keys[::-1], steps)[::-1]
        np.testing.assert_array_equal(y, again)  # a copy's reading ignores the batch
        sampled = suite.sampled(model, step, task.dt)
        assert np.isnan(y[:, ~sampled]).all() and np.isfinite(y[:, sampled]).all()
        if sampled[gyro].all():
            # the gyroscope at rest reads its white noise plus the episode's bias
            white = np.array([
                philox.normals(k, step, philox.READINGS, suite.dim(model))[gyro] for k in keys
            ]) * 0.01  # fmt: skip
            biases.append(y[:, gyro] - values[gyro] - white)
    np.testing.assert_allclose(biases[0], biases[-1], atol=1e-12)  # constant per episode
    expected = np.array([0.02 * philox.normals(k, 0, philox.OFFSETS, suite.dim(model))[gyro]
                         for k in keys])  # fmt: skip
    np.testing.assert_allclose(biases[0], expected, atol=1e-12)


def test_range_outliers_from_the_key_are_long_and_at_their_rate():
    rate = 0.3
    sensor = SensorSuite([RangeSensor(noise_std=0.0, outlier_rate=rate, outlier_excess=1.0)])
    task = ShapeTask("prism", sensor=sensor)
    B, T = 8, 25
    keys = np.array([philox.draw_key(np.random.default_rng(s)) for s in range(B)])
    r = np.repeat(task.r_eq[None], B, axis=0)
    value = sensor.value(task.model, task.r_eq, np.zeros_like(task.r_eq))
    excess = np.concatenate([
        task.measure(r, np.zeros_like(r), keys, np.full(B, k)) - value for k in range(T)
    ])  # fmt: skip
    assert (excess >= 0).all() and (excess <= 1.0).all()
    hits = int((excess > 0).sum())
    low, high = stats.binom(excess.size, rate).ppf([0.0005, 0.9995])
    assert low <= hits <= high
