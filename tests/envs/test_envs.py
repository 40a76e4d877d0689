"""Gymnasium environments: checkers, determinism, vector env, bad input, rendering."""

import pickle
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import tenseg_gym
from tenseg_gym.envs import EstimatorWrapper, TensegrityShapeEnv
from tenseg_gym.envs.rendering import StructureRenderer

IDS = list(tenseg_gym.ENV_IDS)


@pytest.mark.parametrize("env_id", IDS)
def test_checkers_pass_without_warnings(env_id):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(env_id)
        check_env(env.unwrapped)
        sb3_check_env(env, warn=True)
        state_env = gym.make(env_id, observation="state")
        check_env(state_env.unwrapped)
        sb3_check_env(state_env, warn=True)


def test_checkers_pass_with_estimator():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # a wrapper is the point here: only Gymnasium's "use env.unwrapped" advice is allowed
        warnings.filterwarnings("ignore", message=".*different from the unwrapped version.*")
        env = gym.make("TensegGym/X-v0", estimator="ekf", include_covariance=True)
        check_env(env)
        sb3_check_env(env, warn=True)
        assert env.observation_space.shape == (24,)
        for settings in [{"estimator": "ekf"}, {"observation": "state"}]:
            body = gym.make("TensegGym/Prism-v0", frame="body", **settings)
            check_env(body)
            sb3_check_env(body, warn=True)


def test_body_frame_observation_is_blind_to_rigid_rotation():
    """frame="body": the true state (or estimate) rotated onto the equilibrium; a rigidly
    rotated structure gives the same observation, the world frame does not."""
    from tenseg_gym.envs.wrappers import BodyFrameObservation

    world = gym.make("TensegGym/Prism-v0", observation="state")
    body = gym.make("TensegGym/Prism-v0", observation="state", frame="body")
    wrapper = body.env
    while not isinstance(wrapper, BodyFrameObservation):
        wrapper = wrapper.env
    task = world.unwrapped.task
    obs, info = world.reset(seed=4)
    r, v = task.system.positions(obs)
    angle = 0.7
    c, s = np.cos(angle), np.sin(angle)
    turn = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    turned = task.system.state(r @ turn.T, v @ turn.T)
    assert np.abs(turned - obs).max() > 0.05  # the world frame sees the rotation
    np.testing.assert_allclose(wrapper.observation(turned), wrapper.observation(obs), atol=1e-12)
    # the body-frame observation has the shape and speeds of the state
    r_b, v_b = task.system.positions(wrapper.observation(obs))
    for a, b in [(r, r_b), (v, v_b)]:
        np.testing.assert_allclose(
            np.linalg.norm(a[:, None] - a[None], axis=-1),
            np.linalg.norm(b[:, None] - b[None], axis=-1),
            atol=1e-12,
        )
    # and it is the rotation closest to the equilibrium: aligning again changes nothing
    aligned = wrapper.observation(obs)
    np.testing.assert_allclose(wrapper.observation(aligned), aligned, atol=1e-12)
    # same episode, same physics: the env under the wrapper is the same
    obs_b, info_b = body.reset(seed=4)
    np.testing.assert_array_equal(info_b["state"], info["state"])
    np.testing.assert_allclose(obs_b, aligned, atol=1e-12)


def rollout(env, seed, steps=60):
    obs, info = env.reset(seed=seed)
    out = [obs]
    rewards = []
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        action = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        out.append(obs)
        rewards.append(reward)
        if terminated or truncated:
            obs, info = env.reset()
            out.append(obs)
    return np.array(out), np.array(rewards)


@pytest.mark.parametrize("env_id", IDS)
def test_same_seed_same_trajectory_bit_for_bit(env_id):
    a_obs, a_rew = rollout(gym.make(env_id), 7)
    b_obs, b_rew = rollout(gym.make(env_id), 7)
    c_obs, _ = rollout(gym.make(env_id), 8)
    np.testing.assert_array_equal(a_obs, b_obs)
    np.testing.assert_array_equal(a_rew, b_rew)
    assert not np.array_equal(a_obs, c_obs)


def test_env_pickles_and_async_vector_env_works():
    env = gym.make("TensegGym/Prism-v0")
    env.reset(seed=0)
    clone = pickle.loads(pickle.dumps(env))
    action = np.zeros(env.action_space.shape, dtype=np.float32)
    np.testing.assert_array_equal(env.step(action)[0], clone.step(action)[0])
    envs = gym.make_vec("TensegGym/X-v0", num_envs=2, vectorization_mode="async")
    try:
        obs, _ = envs.reset(seed=3)
        obs2, rewards, *_ = envs.step(np.zeros(envs.action_space.shape, dtype=np.float32))
        assert obs.shape == (2, 4) and obs2.shape == (2, 4) and np.all(np.isfinite(rewards))
    finally:
        envs.close()


@pytest.mark.slow
@pytest.mark.parametrize("env_id", IDS)
def test_many_random_steps_stay_finite(env_id):
    # 10^5 steps through the native vector env (the same task code as the single env)
    envs = gym.make_vec(env_id, num_envs=100, vectorization_mode="vector_entry_point")
    envs.reset(seed=0)
    envs.action_space.seed(0)
    worst = 0.0
    for _ in range(1000):
        obs, rewards, terminated, truncated, info = envs.step(envs.action_space.sample())
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rewards))
        assert np.all(envs.single_observation_space.low <= obs.min())
        worst = max(worst, float(np.abs(obs).max()))
    assert worst < 1e3
    # and 10^4 through the single env with its wrappers
    env = gym.make(env_id)
    env.reset(seed=1)
    env.action_space.seed(1)
    for _ in range(10_000):
        obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        assert np.all(np.isfinite(obs)) and np.isfinite(reward)
        if terminated or truncated:
            env.reset()


@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize("observation", ["measurement", "state"])
def test_vector_env_equals_single_envs(env_id, observation):
    n, steps = 3, 40
    envs = gym.make_vec(
        env_id,
        num_envs=n,
        vectorization_mode="vector_entry_point",
        max_episode_steps=15,
        observation=observation,
    )
    singles = [gym.make(env_id, max_episode_steps=15, observation=observation) for _ in range(n)]
    obs, _ = envs.reset(seed=11)
    single_obs = np.array([env.reset(seed=11 + i)[0] for i, env in enumerate(singles)])
    np.testing.assert_array_equal(obs, single_obs)
    rng = np.random.default_rng(0)
    done = np.zeros(n, dtype=bool)
    autoreset_seen = False
    for _ in range(steps):
        actions = rng.uniform(-1, 1, envs.action_space.shape).astype(np.float32)
        obs, rewards, terminated, truncated, _ = envs.step(actions)
        for i, env in enumerate(singles):
            if done[i]:  # next-step autoreset: the vector env reset this copy
                autoreset_seen = True
                expected, _ = env.reset()
                np.testing.assert_array_equal(obs[i], expected)
                assert rewards[i] == 0 and not terminated[i] and not truncated[i]
            else:
                o, r, te, tr, _ = env.step(actions[i])
                np.testing.assert_array_equal(obs[i], o)
                assert rewards[i] == r and terminated[i] == te and truncated[i] == tr
        done = terminated | truncated
    assert autoreset_seen  # 40 steps with episodes of 15: the autoreset path ran


def test_bad_actions():
    env = gym.make("TensegGym/X-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([0.0, np.nan, 0.0, 0.0], dtype=np.float32))
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        env.step(np.zeros(3, dtype=np.float32))
    # outside the box: clipped, exactly as the clipped action
    a = gym.make("TensegGym/X-v0").unwrapped
    b = gym.make("TensegGym/X-v0").unwrapped
    a.reset(seed=5)
    b.reset(seed=5)
    big = np.array([3.0, -7.0, 0.5, 1.2])
    oa, ra, *_ = a.step(big)
    ob, rb, *_ = b.step(np.clip(big, -1, 1))
    np.testing.assert_array_equal(oa, ob)
    assert ra == rb


def test_info_and_state_observation():
    env = gym.make("TensegGym/Prism-v0", observation="state")
    obs, info = env.reset(seed=2)
    for key in ["state", "com", "node_positions", "measurement", "terminated_by"]:
        assert key in info
    np.testing.assert_array_equal(obs, info["state"])
    assert info["node_positions"].shape == (6, 3) and info["measurement"].shape == (9,)
    obs, *_, info = env.step(np.ones(3, dtype=np.float32))
    # the command moves towards the target at the rate limit
    task = env.unwrapped.task
    np.testing.assert_allclose(info["rest_length_change"], task.max_rate_step)


def test_termination_flags():
    # a member 1% shorter than at equilibrium already counts as collapsed here
    env = gym.make("TensegGym/X-v0", collapse_ratio=0.99)
    env.reset(seed=0)
    _, _, terminated, _, info = env.step(np.zeros(4, dtype=np.float32))
    assert terminated and info["terminated_by"] == "collapsed"
    env = gym.make("TensegGym/X-v0", max_speed=1e-3)
    env.reset(seed=0)
    obs, reward, terminated, _, info = env.step(np.zeros(4, dtype=np.float32))
    assert terminated and info["terminated_by"] == "diverged"
    assert np.all(np.isfinite(obs)) and np.isfinite(reward) and reward < -100


def test_rgb_array_and_record_video(tmp_path):
    env = gym.make("TensegGym/Icosahedron-v0", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (400, 400, 3) and frame.dtype == np.uint8 and frame.std() > 0
    recorder = gym.wrappers.RecordVideo(
        gym.make("TensegGym/X-v0", render_mode="rgb_array", max_episode_steps=20),
        str(tmp_path / "videos"),
        episode_trigger=lambda e: True,
    )
    recorder.reset(seed=0)
    for _ in range(20):
        *_, terminated, truncated, _ = recorder.step(np.zeros(4, dtype=np.float32))
        if terminated or truncated:
            break
    recorder.close()
    videos = list((tmp_path / "videos").glob("*.mp4"))
    assert videos and videos[0].stat().st_size > 1000
    human = gym.make("TensegGym/X-v0", render_mode="human")
    human.reset(seed=0)
    human.step(np.zeros(4, dtype=np.float32))
    base = human.unwrapped
    # human mode drew the current configuration itself (headless: on the Agg canvas)
    shown = np.asarray(base._renderer.canvas.buffer_rgba())[..., :3]
    task = base.control_view()
    expected = StructureRenderer(task.system.model, task.r_eq).draw(base._r[0])
    np.testing.assert_array_equal(shown, expected)
    assert human.render() is None  # human mode returns no frame
    human.close()
    assert base._renderer is None


def test_make_by_module_prefix_without_import():
    code = (
        "import gymnasium as gym; env = gym.make('tenseg_gym:TensegGym/X-v0'); "
        "print(env.reset(seed=0)[0].shape)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "(4,)"


def distance_error(task, x_a, x_b):
    """RMS over node pairs of the distance difference (m): blind to rigid rotation,
    which cable lengths cannot see."""
    ra, _ = task.system.positions(x_a)
    rb, _ = task.system.positions(x_b)
    da = np.linalg.norm(ra[task.pair_j] - ra[task.pair_i], axis=1)
    db = np.linalg.norm(rb[task.pair_j] - rb[task.pair_i], axis=1)
    return float(np.sqrt(np.mean((da - db) ** 2)))


@pytest.mark.parametrize("name", ["ekf", "ukf", "kalman", "luenberger"])
def test_estimator_wrapper(name):
    # 1 N node-force noise keeps the structure moving, so estimation has work to do
    env = gym.make("TensegGym/X-v0", estimator=name, process_noise=1.0, max_episode_steps=300)
    task = env.unwrapped.task
    obs, info = env.reset(seed=4)
    assert obs.shape == (12,)
    np.testing.assert_array_equal(obs, info["estimate"])
    estimate_errors, prior_errors = [], []
    for _ in range(200):
        obs, _, _, _, info = env.step(np.zeros(4, dtype=np.float32))
        assert not np.array_equal(obs, info["state"])  # an estimate, not the truth
        estimate_errors.append(distance_error(task, obs, info["state"]))
        prior_errors.append(distance_error(task, task.x_eq, info["state"]))
    ratio_start = np.mean(estimate_errors[:30]) / np.mean(prior_errors[:30])
    ratio_steady = np.mean(estimate_errors[100:]) / np.mean(prior_errors[100:])
    # the estimated shape is closer to the truth than the equilibrium guess
    assert ratio_steady < 0.95
    assert ratio_start < (0.95 if name == "luenberger" else 0.5)
    if name in ("ekf", "ukf"):
        assert info["covariance"].shape == (12, 12)
    assert isinstance(env.unwrapped, tenseg_gym.envs.TensegrityShapeEnv)


def test_bad_arguments():
    with pytest.raises(ValueError, match="observation"):
        gym.make("TensegGym/X-v0", observation="pixels")
    with pytest.raises(ValueError, match="render_mode"):
        gym.make("TensegGym/X-v0", render_mode="ascii")
    with pytest.raises(ValueError, match="unknown estimator"):
        gym.make("TensegGym/X-v0", estimator="magic")
    with pytest.raises(ValueError, match="frame_skip"):
        gym.make("TensegGym/X-v0", frame_skip=0)
    with pytest.raises(ValueError, match="raw readings have no frame"):
        gym.make("TensegGym/X-v0", frame="body")
    with pytest.raises(ValueError, match="frame must be one of"):
        gym.make("TensegGym/X-v0", estimator="ekf", frame="sky")
    with pytest.raises(ValueError, match="raw readings have no frame"):
        gym.make_vec("TensegGym/X-v0", 2, vectorization_mode="vector_entry_point", frame="body")
    with pytest.raises(ValueError, match="does not rotate covariances"):
        gym.make("TensegGym/X-v0", estimator="ekf", include_covariance=True, frame="body")


def test_estimator_wrapper_needs_no_info_keys():
    """The reading reaches the estimator as the observation and the held command through
    the env's ``rest_length_change`` property: an inner wrapper that drops ``info``
    changes nothing."""

    class DropInfo(gym.Wrapper):
        def reset(self, **kwargs):
            return self.env.reset(**kwargs)[0], {}

        def step(self, action):
            obs, reward, terminated, truncated, _ = self.env.step(action)
            return obs, reward, terminated, truncated, {}

    plain = gym.make("TensegGym/X-v0", estimator="ekf")
    hidden = EstimatorWrapper(DropInfo(TensegrityShapeEnv(structure="x")), "ekf")
    a, _ = plain.reset(seed=4)
    b, _ = hidden.reset(seed=4)
    np.testing.assert_array_equal(a, b)
    rng = np.random.default_rng(0)
    for _ in range(20):
        action = rng.uniform(-1, 1, 4).astype(np.float32)
        np.testing.assert_array_equal(plain.step(action)[0], hidden.step(action)[0])


def test_control_view_is_what_controllers_need():
    env = gym.make("TensegGym/Prism-v0")
    view = env.unwrapped.control_view()
    system = view.system
    np.testing.assert_array_equal(view.x_eq, system.state(view.r_eq, np.zeros_like(view.r_eq)))
    assert view.max_change.shape == (system.dim_u,) and np.all(view.max_change > 0)
    assert view.initial_covariance.shape == (system.dim_x, system.dim_x)
    assert view.state_cost.shape == (system.dim_x, system.dim_x)
    assert view.control_cost.shape == (system.dim_u, system.dim_u)
    assert np.linalg.eigvalsh(view.state_cost).min() > -1e-9  # a cost is PSD
    # action 1 held long enough reaches max_change (the rate limit aside)
    env.reset(seed=0)
    for _ in range(20):
        env.step(np.ones(system.dim_u, dtype=np.float32))
    np.testing.assert_allclose(env.unwrapped.rest_length_change, view.max_change)
    with pytest.raises(RuntimeError, match="reset"):
        _ = gym.make("TensegGym/Prism-v0").unwrapped.rest_length_change


def test_small_misuses_get_clear_errors_or_the_obvious_behaviour():
    vec = gym.make_vec("TensegGym/X-v0", 2, vectorization_mode="vector_entry_point")
    with pytest.raises(RuntimeError, match="reset"):
        vec.step(np.zeros((2, 4)))
    a = vec.reset(seed=np.int64(5))[0]
    np.testing.assert_array_equal(a, vec.reset(seed=5)[0])  # numpy integer seeds
    env = gym.make("TensegGym/X-v0")
    np.testing.assert_array_equal(env.reset(seed=np.int64(7))[0], env.reset(seed=7)[0])
    with pytest.raises(ValueError, match=">= 0"):
        env.reset(seed=-1)
    with pytest.raises(ValueError, match="real"):
        env.step(np.array([0.1j, 0, 0, 0]))
    # an estimator option P0 replaces the initial covariance (no "multiple values" error)
    P0 = 1e-4 * np.eye(12)
    wrapped = gym.make("TensegGym/X-v0", estimator="ekf", estimator_options={"P0": P0})
    wrapped.reset(seed=0)
    np.testing.assert_array_equal(_estimator_wrapper(wrapped).P0, P0)


def test_terminated_stays_terminated_until_reset():
    # a collapse threshold at 99.9% of the equilibrium lengths: the first shortening ends it
    env = TensegrityShapeEnv(structure="x", collapse_ratio=0.999)
    env.reset(seed=0)
    done, steps = False, 0
    while not done:
        _, _, done, _, info = env.step(-np.ones(4, dtype=np.float32))
        steps += 1
        assert steps < 100
    assert info["terminated_by"] == "collapsed"
    final = env._r.copy()
    with pytest.warns(UserWarning, match="after the episode terminated"):
        obs, reward, terminated, truncated, again = env.step(np.ones(4, dtype=np.float32))
    assert terminated and not truncated and reward == 0.0
    assert again["terminated_by"] == info["terminated_by"]
    np.testing.assert_array_equal(env._r, final)  # no physics after the end
    env.reset(seed=1)
    assert env._ended is None  # reset starts a new episode


def _estimator_wrapper(env):
    while not isinstance(env, EstimatorWrapper):
        env = env.env
    return env


REWARD_PARTS = ("reward_shape", "reward_rate", "reward_effort", "reward_divergence")


def test_reward_parts_in_info_sum_to_the_reward_and_match_the_cost():
    env = gym.make("TensegGym/X-v0", estimator="ekf", frame="body")
    env.reset(seed=4)
    task = env.unwrapped.task
    rng = np.random.default_rng(1)
    for _ in range(30):
        action = rng.uniform(-1.5, 1.5, 4).astype(np.float32)  # some clipped
        _, reward, _, _, info = env.step(action)
        parts = [info[name] for name in REWARD_PARTS]
        assert sum(parts) == reward  # exactly: the reward is computed as their sum
        assert all(part <= 0 for part in parts)
        # each part, recomputed from its definition (CostWeights) and the state
        e, e_rate = (float(v[0]) for v in task.shape_errors(
            info["node_positions"][None], _velocities(env)[None]))  # fmt: skip
        assert info["reward_shape"] == pytest.approx(-task.cost.shape * e**2, rel=1e-12)
        assert info["reward_rate"] == pytest.approx(-task.cost.rate * e_rate**2, rel=1e-12)
        effort = np.mean(np.clip(action, -1, 1).astype(float) ** 2)
        assert info["reward_effort"] == pytest.approx(-task.cost.effort * effort, rel=1e-6)
        assert info["reward_divergence"] == 0.0
    # a diverging step: the penalty is its own part
    env = gym.make("TensegGym/X-v0", max_speed=1e-3)
    env.reset(seed=0)
    _, reward, terminated, _, info = env.step(np.zeros(4, dtype=np.float32))
    assert terminated and info["reward_divergence"] == -100.0
    assert sum(info[name] for name in REWARD_PARTS) == reward


def _velocities(env) -> np.ndarray:
    return env.unwrapped._v[0]


def test_vector_env_infos_carry_the_reward_parts():
    envs = gym.make_vec("TensegGym/Prism-v0", num_envs=3, vectorization_mode="vector_entry_point",
                        max_episode_steps=5)  # fmt: skip
    envs.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(12):  # through an autoreset (reward 0, parts 0)
        actions = rng.uniform(-1, 1, envs.action_space.shape).astype(np.float32)
        _, rewards, _, _, info = envs.step(actions)
        total = sum(info[name] for name in REWARD_PARTS)
        np.testing.assert_array_equal(total, rewards)
        assert all(info[f"_{name}"].all() for name in REWARD_PARTS)


@pytest.mark.parametrize("env_id", IDS)
def test_dt_is_the_control_period(env_id):
    env = gym.make(env_id)
    assert env.unwrapped.dt == 0.02
    assert gym.make(env_id, dt=0.05, frame_skip=25).unwrapped.dt == 0.05
    assert env.metadata["render_fps"] == 50
    envs = gym.make_vec(env_id, num_envs=2, vectorization_mode="vector_entry_point")
    assert envs.unwrapped.dt == 0.02
    assert gym.spec(env_id).reward_threshold is None  # none is meaningful: see the docstring
