"""The native vector env with estimators in the loop equals single envs with the
estimator wrapper, bit for bit (observations, rewards, flags, infos), across resets; and
its seeding: same seed same trajectory, copy i the single env seeded seed + i."""

import gymnasium as gym
import numpy as np
import pytest

import tenseg_gym  # noqa: F401
from estimators.batch import BatchEKF, BatchLuenberger, BatchSteadyStateKalman, EstimatorArray

IDS = ["TensegGym/X-v0", "TensegGym/Prism-v0", "TensegGym/Icosahedron-v0"]
ESTIMATORS = ["ekf", "kalman", "luenberger", "ukf"]
INFO_KEYS = [
    "state", "com", "node_positions", "measurement", "rest_length_change", "shape_error",
    "estimate", "contact_anchors", "sensor_offsets",
]  # fmt: skip


def _compare_runs(env_id, n, steps, episode, **kwargs):
    """Step the vector env and n single envs with the same random actions; assert every
    output equal. Returns the number of autoresets seen."""
    envs = gym.make_vec(
        env_id, num_envs=n, vectorization_mode="vector_entry_point",
        max_episode_steps=episode, **kwargs,
    )  # fmt: skip
    singles = [gym.make(env_id, max_episode_steps=episode, **kwargs) for _ in range(n)]
    obs, infos = envs.reset(seed=5)
    for i, env in enumerate(singles):
        o, info = env.reset(seed=5 + i)
        np.testing.assert_array_equal(obs[i], o)
        _compare_info(infos, i, info)
    rng = np.random.default_rng(1)
    done = np.zeros(n, dtype=bool)
    resets = 0
    for _ in range(steps):
        actions = rng.uniform(-1, 1, envs.action_space.shape).astype(np.float32)
        obs, rewards, terminated, truncated, infos = envs.step(actions)
        for i, env in enumerate(singles):
            if done[i]:
                resets += 1
                o, info = env.reset()
                r, te, tr = 0.0, False, False
            else:
                o, r, te, tr, info = env.step(actions[i])
            np.testing.assert_array_equal(obs[i], o)
            assert rewards[i] == r and terminated[i] == te and truncated[i] == tr
            _compare_info(infos, i, info)
        done = terminated | truncated
    envs.close()
    return resets, envs.unwrapped


def _compare_info(infos, i, info):
    for key in INFO_KEYS:
        if key in info:
            np.testing.assert_array_equal(infos[key][i], info[key], err_msg=key)
    if "covariance" in info:
        if info["covariance"] is None:
            assert infos["covariance"][i] is None
        else:
            np.testing.assert_array_equal(infos["covariance"][i], info["covariance"])
    assert infos["terminated_by"][i] == info["terminated_by"]


@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_vector_env_with_estimator_equals_single_envs_with_wrapper(env_id, estimator):
    steps = 12 if estimator == "ukf" and "Icosahedron" in env_id else 24
    resets, base = _compare_runs(env_id, 3, steps, 7, estimator=estimator)
    assert resets >= 3  # episodes of 7 steps: the autoreset path ran for every copy
    kinds = {
        "ekf": BatchEKF, "kalman": BatchSteadyStateKalman, "luenberger": BatchLuenberger,
        "ukf": EstimatorArray,
    }  # fmt: skip
    assert type(base.estimation.filters) is kinds[estimator]
    if estimator != "ukf":
        assert not base.estimation.filters.slow  # all copies ran in the compiled batch


@pytest.mark.parametrize("estimator", ["ekf", "luenberger"])
def test_body_frame_and_covariance_options_equal_single_envs(estimator):
    _compare_runs("TensegGym/Prism-v0", 2, 10, 6, estimator=estimator, frame="body")
    _compare_runs("TensegGym/X-v0", 2, 10, 6, estimator=estimator, include_covariance=True)
    _compare_runs("TensegGym/X-v0", 2, 10, 6, observation="state", frame="body")


def test_a_rejected_reading_hands_the_copy_to_its_own_filter_with_the_same_numbers():
    """A glitched reading beyond the sensor's bound: the batch gives that copy to a single
    EKF, which rejects it exactly as the wrapper's EKF does; the copy then goes on alone
    with the same numbers as the single env."""
    kwargs = dict(estimator="ekf", max_episode_steps=50)
    envs = gym.make_vec("TensegGym/X-v0", 2, vectorization_mode="vector_entry_point", **kwargs)
    single = gym.make("TensegGym/X-v0", **kwargs)
    filters = envs.unwrapped.estimation.filters
    envs.reset(seed=3)
    single.reset(seed=4)
    est = _find_estimator(single)
    glitch = 10 * filters.template.measurement_bound
    actions = np.zeros(envs.action_space.shape, dtype=np.float32)
    for step in range(6):
        if step == 3:  # a second, glitched reading for copy 1, in both
            filters.update(np.array([1]), glitch[None])
            est.update(glitch)
            assert 1 in filters.slow and 0 not in filters.slow
            assert est.rejected == glitch.size == filters.slow[1].rejected
        obs, _, _, _, infos = envs.step(actions)
        o, _, _, _, info = single.step(actions[1])
        np.testing.assert_array_equal(obs[1], o)
        np.testing.assert_array_equal(infos["covariance"][1], info["covariance"])


def _find_estimator(env):
    while not hasattr(env, "estimator"):
        env = env.env
    return env.estimator


def test_seeding_is_reproducible_and_copy_i_is_seed_plus_i():
    kwargs = dict(vectorization_mode="vector_entry_point", max_episode_steps=20)
    runs = []
    for _ in range(2):
        envs = gym.make_vec("TensegGym/Icosahedron-v0", 4, estimator="ekf", **kwargs)
        obs, _ = envs.reset(seed=21)
        trace = [obs]
        for k in range(8):
            obs, reward, *_ = envs.step(np.full(envs.action_space.shape, 0.1 * k, np.float32))
            trace.append(obs)
        runs.append(np.array(trace))
    np.testing.assert_array_equal(runs[0], runs[1])
    single = gym.make("TensegGym/Icosahedron-v0", estimator="ekf", max_episode_steps=20)
    obs, _ = single.reset(seed=21 + 3)
    trace = [obs]
    for k in range(8):
        obs, *_ = single.step(np.full(single.action_space.shape, 0.1 * k, np.float32))
        trace.append(obs)
    np.testing.assert_array_equal(runs[0][:, 3], np.array(trace))
    other = gym.make_vec("TensegGym/Icosahedron-v0", 4, estimator="ekf", **kwargs)
    assert not np.array_equal(other.reset(seed=22)[0], runs[0][0])


def test_vector_env_refuses_bad_estimator_options():
    kwargs = dict(vectorization_mode="vector_entry_point")
    with pytest.raises(ValueError, match="unknown estimator"):
        gym.make_vec("TensegGym/X-v0", 2, estimator="magic", **kwargs)
    with pytest.raises(ValueError, match="needs observation='measurement'"):
        gym.make_vec("TensegGym/X-v0", 2, estimator="ekf", observation="state", **kwargs)
    with pytest.raises(ValueError, match="raw readings have no frame"):
        gym.make_vec("TensegGym/X-v0", 2, frame="body", **kwargs)
    with pytest.raises(ValueError, match="does not rotate covariances"):
        gym.make_vec(
            "TensegGym/X-v0", 2, estimator="ekf", include_covariance=True, frame="body", **kwargs
        )
    with pytest.raises(ValueError, match="frame must be one of"):
        gym.make_vec("TensegGym/X-v0", 2, estimator="ekf", frame="sky", **kwargs)
    with pytest.raises(TypeError, match="num_envs"):
        gym.make_vec("TensegGym/X-v0", 2.5, **kwargs)


def test_iterated_ekf_runs_each_copys_own_filter_equal_to_single_envs():
    """The batch runs the EKF's one-step update only: an iterated EKF ("iekf") runs as
    one filter per copy, still equal to the single envs bit for bit."""
    resets, base = _compare_runs("TensegGym/X-v0", 2, 12, 7, estimator="iekf")
    assert resets >= 2
    assert type(base.estimation.filters) is EstimatorArray


@pytest.mark.parametrize(
    ("estimator", "options"),
    [("ekf", {"contact_anchors": True}), ("quotient-ekf+anchors", None)],
)
def test_anchored_filters_run_each_copys_own_filter_equal_to_single_envs(estimator, options):
    """On the ground an anchored filter carries each copy's own stuck flags: the vector env
    runs one per copy, equal to the single envs bit for bit (estimates, covariances and
    ``info["contact_anchors"]``), across resets, each copy reading its accelerometers
    under its own held control."""
    resets, base = _compare_runs(
        "TensegGym/PrismRoll-v0", 2, 9, 4, estimator=estimator, estimator_options=options,
        sensor="imu+contact", reset_noise_scale=2e-4,
    )  # fmt: skip
    assert resets >= 2
    assert type(base.estimation.filters) is EstimatorArray
    assert base.estimation.anchored


@pytest.mark.parametrize("estimator", ["ekf", "quotient-ekf"])
def test_sensor_offsets_run_each_copys_own_filter_equal_to_single_envs(estimator):
    """``sensor_offsets=True`` (a gyroscope's constant bias as filter states): one filter
    per copy on the augmented system, equal to the single envs bit for bit (estimates,
    covariances of the env's state and ``info["sensor_offsets"]``), across resets, each
    copy's accelerometers read under its own held control (``OffsetAugmented`` passes it
    to the wrapped system)."""
    from tenseg_gym.sensing import Accelerometer, CableLengthSensor, Gyroscope, SensorSuite

    suite = SensorSuite([
        CableLengthSensor(noise_std=0.002), Gyroscope(noise_std=0.01, bias_std=0.05),
        Accelerometer(noise_std=0.05),
    ])  # fmt: skip
    resets, base = _compare_runs(
        "TensegGym/X-v0", 2, 12, 5, sensor=suite, estimator=estimator,
        estimator_options={"sensor_offsets": True},
    )  # fmt: skip
    assert resets >= 2
    estimation = base.estimation
    assert type(estimation.filters) is EstimatorArray
    assert estimation.filters.controlled is not None  # each copy read under its own control
    assert estimation.offsets().shape == (2, estimation.n_offsets) and estimation.n_offsets > 0
