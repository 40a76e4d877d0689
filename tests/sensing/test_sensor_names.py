"""One vocabulary of sensor names for the Python API, the envs and ``tenseg bench``."""

import gymnasium as gym
import numpy as np
import pytest

import tenseg_gym as tg
from tenseg_gym.sensing import (
    SENSOR_NAMES,
    CableLengthSensor,
    Gyroscope,
    NodeDistanceSensor,
    NodePositionSensor,
    SensorSuite,
    make_sensor,
)
from tenseg_gym.studies.bench.config import SENSOR_CHOICES

#: sensors that need a ground (contact switches)
GROUND_ONLY = {"imu+contact"}


def test_every_name_builds_its_sensor_with_the_noise_given():
    model = tg.TensegrityModel(tg.load_structure("prism"))
    expected = {
        "delta12": (NodeDistanceSensor, 3),
        "all-distances": (NodeDistanceSensor, 15 * 3),
        "cable-lengths": (CableLengthSensor, 9),
        "node-positions": (NodePositionSensor, 18),
        # suites: 9 cable lengths + 3 bars x (2 gyro + 3 accelerometer) (+ 6 nodes x 4 anchors)
        "imu": (SensorSuite, 24),
        "imu+uwb": (SensorSuite, 48),
        # on the ground: imu + 6 end caps x (height, v_x, v_y)
        "imu+contact": (SensorSuite, 24 + 18),
    }
    assert set(SENSOR_NAMES) == set(expected)
    grounded = model.with_ground(tg.Ground())
    for name, (cls, dim) in expected.items():
        sensor = make_sensor(name, noise_std=0.004)
        on = grounded if name in GROUND_ONLY else model
        assert type(sensor) is cls and sensor.dim(on) == dim
        if cls is SensorSuite:  # the noise given is the cable lengths'; the rest keep theirs
            np.testing.assert_allclose(sensor.std(on)[:9], 0.004)
            np.testing.assert_allclose(sensor.std(on)[9:15], Gyroscope().noise_std)
        else:
            np.testing.assert_allclose(sensor.std(on), 0.004)


def test_bench_and_envs_take_the_same_names():
    assert set(SENSOR_CHOICES) <= set(SENSOR_NAMES)
    for name in SENSOR_NAMES:
        env_id = "TensegGym/PrismRoll-v0" if name in GROUND_ONLY else "TensegGym/Prism-v0"
        env = gym.make(env_id, sensor=name)
        obs, _ = env.reset(seed=0)
        assert obs.shape == env.observation_space.shape


def test_a_contact_suite_needs_a_ground():
    with pytest.raises(ValueError, match="no ground"):
        gym.make("TensegGym/Prism-v0", sensor="imu+contact")


def test_unknown_and_old_names():
    with pytest.raises(ValueError, match="choose one of: delta12, all-distances"):
        make_sensor("gps")
    with pytest.warns(DeprecationWarning, match="'cable-lengths'"):
        assert isinstance(make_sensor("cable-length"), CableLengthSensor)
    with pytest.raises(ValueError, match="by name"):
        make_sensor(CableLengthSensor(), noise_std=0.1)
