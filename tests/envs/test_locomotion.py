"""The locomotion envs (IcosahedronRoll-v0, PrismRoll-v0) and the scripted rolling gait."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import tenseg_gym
from agents.evaluate import evaluate, make_policy_and_env
from agents.gait import RollGait
from tenseg_gym.envs.locomotion import ROLL_INFO_KEYS, RollWeights

ROLL_IDS = list(tenseg_gym.ROLL_ENV_IDS)


@pytest.mark.parametrize("env_id", ROLL_IDS)
def test_checkers_pass_without_warnings(env_id):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for observation in ("measurement", "state"):
            env = gym.make(env_id, observation=observation)
            check_env(env.unwrapped)
            sb3_check_env(env, warn=True)


def test_checkers_pass_with_estimator():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", message=".*different from the unwrapped version.*")
        env = gym.make("TensegGym/PrismRoll-v0", estimator="ekf")
        check_env(env)
        sb3_check_env(env, warn=True)
        # the estimate (2 (n-1) 3 + 6 with the centre of mass), then the goal
        assert env.observation_space.shape == (2 * 5 * 3 + 6 + 3,)


def test_observation_ends_with_the_goal_and_the_start_rests_on_the_ground():
    env = gym.make("TensegGym/IcosahedronRoll-v0", sensor="imu+contact")
    obs, info = env.reset(seed=3)
    goal = info["goal_direction"]
    np.testing.assert_array_equal(obs[-3:], goal)
    assert goal[2] == 0 and abs(np.linalg.norm(goal) - 1) < 1e-12
    # the robot's suite: 24 cable lengths, 6 bars x (2 gyro + 3 accelerometer), 12 end
    # caps x (height, v_x, v_y) contact pseudo-measurements; then the goal
    assert obs.shape == (24 + 30 + 36 + 3,)
    # settled on the ground, the three supporting end caps read "in contact": 0.0 each
    contact = slice(24 + 30, 24 + 30 + 36)
    settling = gym.make("TensegGym/IcosahedronRoll-v0", sensor="imu+contact")
    settling.reset(seed=3)
    for _ in range(5):
        obs_s, *_, info_s = settling.step(np.zeros(24))
    touching = settling.unwrapped.task.model.in_contact(info_s["node_positions"])
    assert np.count_nonzero(touching) == 3
    np.testing.assert_array_equal(info_s["sampled"][contact], np.repeat(touching, 3))
    np.testing.assert_array_equal(obs_s[contact], 0.0)
    cables = gym.make("TensegGym/IcosahedronRoll-v0")  # the default: cable lengths
    assert cables.reset(seed=3)[0].shape == (24 + 3,)
    # different seeds sample different goals; goal_direction fixes it
    assert not np.array_equal(
        goal, gym.make("TensegGym/IcosahedronRoll-v0").reset(seed=4)[1]["goal_direction"]
    )
    fixed = gym.make("TensegGym/IcosahedronRoll-v0", goal_direction=(0.0, -2.0))
    np.testing.assert_array_equal(fixed.reset(seed=3)[0][-3:], [0.0, -1.0, 0.0])
    # resting on the lowest face: the normal forces carry the weight
    task = env.unwrapped.task
    normal, _ = task.model.contact_forces(task.r_eq)
    assert abs(normal.sum() - task.weight) < 1e-6 * task.weight
    assert np.count_nonzero(normal) == 3


@pytest.mark.parametrize("goal", [0.5, (0, 0), (1, np.nan), (1, 0, 0.2), (1, 2, 3, 4), "east"])
def test_bad_goal_direction(goal):
    with pytest.raises(ValueError, match="goal_direction"):
        gym.make("TensegGym/PrismRoll-v0", goal_direction=goal)


def test_reward_terms_sum_to_the_reward_and_forward_is_the_com_speed():
    env = gym.make("TensegGym/IcosahedronRoll-v0", goal_direction=(1, 0))
    obs, info = env.reset(seed=0)
    assert all(info[key] == 0.0 for key in ROLL_INFO_KEYS)
    dt = env.unwrapped.task.dt
    rng = np.random.default_rng(0)
    for _ in range(30):
        com = info["com"]
        obs, reward, terminated, truncated, info = env.step(rng.uniform(-1, 1, 24))
        terms = [info[f"reward_{name}"] for name in ("forward", "effort", "energy", "divergence")]
        assert reward == pytest.approx(sum(terms), rel=1e-12, abs=1e-15)
        assert info["forward_velocity"] == pytest.approx((info["com"] - com)[0] / dt, rel=1e-9)
        assert info["reward_effort"] < 0 and info["reward_energy"] <= 0
    # a cost of its own type only
    with pytest.raises(TypeError, match="RollWeights"):
        gym.make("TensegGym/PrismRoll-v0", cost={"forward": 1})
    env = gym.make("TensegGym/PrismRoll-v0", cost=RollWeights(forward=0, effort=1, energy=0))
    env.reset(seed=0)
    assert env.step(np.ones(9))[1] == pytest.approx(-1.0)


def test_actuator_power_is_tension_times_rest_length_rate():
    env = gym.make("TensegGym/PrismRoll-v0").unwrapped
    env.reset(seed=0)
    task = env.task
    r = env._r.copy()
    u0 = np.zeros((1, 9))
    u1 = np.full((1, 9), -0.01)
    model = task.model
    k = model.actuated
    length = np.linalg.norm(r[0, model.pj[k]] - r[0, model.pi[k]], axis=1)
    tension = np.maximum(model.stiffness[k] * (length - model.rest_length[k] + 0.01), 0)
    expected = np.sum(tension * 0.01) / task.dt
    assert task.actuator_power(r, u1, u0)[0] == pytest.approx(expected, rel=1e-12)
    assert task.actuator_power(r, u1, u1)[0] == 0.0


@pytest.mark.parametrize("env_id", ROLL_IDS)
def test_same_seed_same_trajectory_and_vector_env_equals_single_envs(env_id):
    n, steps = 3, 30
    envs = gym.make_vec(
        env_id, num_envs=n, vectorization_mode="vector_entry_point", max_episode_steps=12
    )
    singles = [gym.make(env_id, max_episode_steps=12) for _ in range(n)]
    twin = gym.make(env_id, max_episode_steps=12)
    obs, infos = envs.reset(seed=5)
    single = [env.reset(seed=5 + i) for i, env in enumerate(singles)]
    twin.reset(seed=5)
    np.testing.assert_array_equal(obs, np.array([o for o, _ in single]))
    np.testing.assert_array_equal(infos["goal_direction"], [i["goal_direction"] for _, i in single])
    rng = np.random.default_rng(1)
    done = np.zeros(n, dtype=bool)
    resets = 0
    for _ in range(steps):
        actions = rng.uniform(-1, 1, envs.action_space.shape).astype(np.float32)
        obs, rewards, terminated, truncated, infos = envs.step(actions)
        twin_obs, twin_reward, *_ = twin.step(actions[0]) if not done[0] else (twin.reset()[0], 0.0)
        for i, env in enumerate(singles):
            if done[i]:
                resets += 1
                expected, info = env.reset()
                np.testing.assert_array_equal(obs[i], expected)
                assert rewards[i] == 0 and infos["forward_velocity"][i] == 0
            else:
                o, r, te, tr, info = env.step(actions[i])
                np.testing.assert_array_equal(obs[i], o)
                assert rewards[i] == r and terminated[i] == te and truncated[i] == tr
                for key in ROLL_INFO_KEYS:
                    assert infos[key][i] == info[key], key
                np.testing.assert_array_equal(infos["in_contact"][i], info["in_contact"])
        np.testing.assert_array_equal(obs[0], twin_obs)  # same seed, same trajectory
        done = terminated | truncated
    assert resets >= n  # episodes of 12 steps: the autoreset path ran


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ROLL_IDS)
def test_many_random_steps_stay_finite(env_id):
    # 10^5 random steps through the native vector env (the single env's task code)
    envs = gym.make_vec(env_id, num_envs=100, vectorization_mode="vector_entry_point")
    envs.reset(seed=0)
    envs.action_space.seed(0)
    for _ in range(1000):
        obs, rewards, terminated, truncated, info = envs.step(envs.action_space.sample())
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rewards))
        assert np.all(np.abs(obs) < 1e3)
        assert not np.any(info["terminated_by"] == "diverged")


def test_body_frame_turns_the_goal_with_the_state():
    env = gym.make("TensegGym/IcosahedronRoll-v0", observation="state", frame="body")
    world = gym.make("TensegGym/IcosahedronRoll-v0", observation="state")
    obs, _ = env.reset(seed=2)
    wobs, _ = world.reset(seed=2)
    from tenseg_gym.sensing.frames import body_frame_rotation

    view = world.unwrapped.control_view()
    R = body_frame_rotation(view.system, wobs[:-3], view.r_eq)
    np.testing.assert_allclose(obs[-3:], R @ wobs[-3:], atol=1e-12)
    assert abs(np.linalg.norm(obs[-3:]) - 1) < 1e-12


def test_goal_frame_puts_the_robot_at_the_origin_facing_the_goal():
    """frame="goal": the centre of mass above the origin, its velocity's goal component
    along x, the goal (1, 0, 0); the same state turned about z and moved, with its goal
    turned, gives the same observation."""
    from tenseg_gym.sensing.frames import goal_frame_state

    env = gym.make("TensegGym/IcosahedronRoll-v0", observation="state", frame="goal")
    world = gym.make("TensegGym/IcosahedronRoll-v0", observation="state")
    obs, _ = env.reset(seed=4)
    wobs, _ = world.reset(seed=4)
    system = world.unwrapped.control_view().system
    x, goal = wobs[:-3], wobs[-3:]
    np.testing.assert_array_equal(obs[-3:], [1.0, 0.0, 0.0])
    r, v = system.positions(obs[:-3])
    r_w, v_w = system.positions(x)
    com, com_w = r.mean(axis=0), r_w.mean(axis=0)  # equal node masses
    np.testing.assert_allclose(com, [0.0, 0.0, com_w[2]], atol=1e-12)
    assert v.mean(axis=0)[0] == pytest.approx(v_w.mean(axis=0) @ goal, abs=1e-12)
    c, s = np.cos(1.1), np.sin(1.1)
    turn = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    moved = system.state(r_w @ turn.T + [3.0, -2.0, 0.0], v_w @ turn.T)
    np.testing.assert_allclose(goal_frame_state(system, moved, turn @ goal), obs[:-3], atol=1e-12)
    with pytest.raises(ValueError, match="locomotion env"):
        gym.make("TensegGym/X-v0", observation="state", frame="goal")
    with pytest.raises(ValueError, match="horizontal unit vector"):
        goal_frame_state(system, x, np.array([0.6, 0.0, 0.8]))
    with pytest.raises(ValueError, match="horizontal unit vector"):
        goal_frame_state(system, x, np.array([2.0, 0.0, 0.0]))
    planar = gym.make("TensegGym/X-v0", observation="state").unwrapped.control_view()
    with pytest.raises(ValueError, match="3D structures"):
        goal_frame_state(planar.system, planar.x_eq, goal)
    with pytest.raises(ValueError, match="include_covariance"):
        gym.make("TensegGym/IcosahedronRoll-v0", estimator="ekf", include_covariance=True,
                 frame="goal")  # fmt: skip
    with pytest.raises(ValueError, match="include_covariance"):
        gym.make_vec(
            "TensegGym/PrismRoll-v0", 2, vectorization_mode="vector_entry_point",
            estimator="ekf", include_covariance=True, frame="goal",
        )  # fmt: skip
    with pytest.raises(ValueError, match="turns a state"):
        gym.make("TensegGym/IcosahedronRoll-v0", frame="goal")
    with pytest.raises(ValueError, match="locomotion env"):
        gym.make_vec(
            "TensegGym/X-v0", 2, vectorization_mode="vector_entry_point",
            observation="state", frame="goal",
        )  # fmt: skip


def test_vector_env_in_the_goal_frame_equals_single_envs():
    kwargs = {"estimator": "ekf", "frame": "goal", "max_episode_steps": 8}
    envs = gym.make_vec(
        "TensegGym/PrismRoll-v0", 2, vectorization_mode="vector_entry_point", **kwargs
    )
    singles = [gym.make("TensegGym/PrismRoll-v0", **kwargs) for _ in range(2)]
    obs, _ = envs.reset(seed=6)
    np.testing.assert_array_equal(obs, [env.reset(seed=6 + i)[0] for i, env in enumerate(singles)])
    rng = np.random.default_rng(3)
    for _ in range(8):  # to the time limit (the vector env resets after it)
        actions = rng.uniform(-1, 1, (2, 9)).astype(np.float32)
        obs, rewards, *_ = envs.step(actions)
        for i, env in enumerate(singles):
            o, r, *_ = env.step(actions[i])
            np.testing.assert_array_equal(obs[i], o)
            assert rewards[i] == r


def test_rendering_shows_ground_contacts_and_goal():
    env = gym.make("TensegGym/PrismRoll-v0", render_mode="rgb_array", goal_direction=(1, 0))
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (400, 400, 3) and frame.dtype == np.uint8
    green = (frame[..., 1] > 150) & (frame[..., 0] < 80) & (frame[..., 2] < 130)
    blue = (frame[..., 2] > 150) & (frame[..., 0] < 80)
    assert green.sum() > 20 and blue.sum() > 20  # contact points and the goal arrow
    for _ in range(50):
        env.step(-np.ones(9))
    assert env.render().shape == frame.shape
    envs = gym.make_vec(
        "TensegGym/PrismRoll-v0",
        2,
        vectorization_mode="vector_entry_point",
        render_mode="rgb_array",
    )
    envs.reset(seed=0)
    assert len(envs.render()) == 2


def test_gait_refuses_what_it_cannot_plan_on():
    with pytest.raises(ValueError, match="state"):
        RollGait(gym.make("TensegGym/IcosahedronRoll-v0"))
    with pytest.raises(ValueError, match="world"):
        RollGait(gym.make("TensegGym/IcosahedronRoll-v0", observation="state", frame="body"))
    with pytest.raises(ValueError, match="world"):
        RollGait(gym.make("TensegGym/IcosahedronRoll-v0", observation="state", frame="goal"))
    with pytest.raises(ValueError, match="locomotion"):
        RollGait(gym.make("TensegGym/Prism-v0", observation="state"))


@pytest.mark.slow
def test_gait_rolls_the_icosahedron_a_bar_length_in_ten_seconds():
    policy, env, settings = make_policy_and_env("TensegGym/IcosahedronRoll-v0", "roll")
    assert settings["observation"] == "state"
    model = env.unwrapped.task.model
    bar = max(
        np.linalg.norm(model.structure.nodes[m.j] - model.structure.nodes[m.i])
        for m in model.structure.members
        if m.kind == "bar"
    )
    result = evaluate(env, policy, episodes=5, seed=0)
    assert result["episode_length_mean"] == 500  # 10 s, nothing terminated
    distances = np.array(result["forward_speeds"]) * 10.0
    assert np.all(distances >= bar), distances


def test_vector_env_with_estimator_equals_single_envs_with_the_wrapper():
    envs = gym.make_vec(
        "TensegGym/PrismRoll-v0", 2, vectorization_mode="vector_entry_point", estimator="ekf"
    )
    singles = [gym.make("TensegGym/PrismRoll-v0", estimator="ekf") for _ in range(2)]
    obs, _ = envs.reset(seed=3)
    np.testing.assert_array_equal(obs, [env.reset(seed=3 + i)[0] for i, env in enumerate(singles)])
    rng = np.random.default_rng(0)
    for _ in range(20):
        actions = rng.uniform(-1, 1, (2, 9)).astype(np.float32)
        obs, rewards, *_, infos = envs.step(actions)
        for i, env in enumerate(singles):
            o, r, _, _, info = env.step(actions[i])
            np.testing.assert_array_equal(obs[i], o)  # the estimate, then the goal
            assert rewards[i] == r
            np.testing.assert_array_equal(infos["estimate"][i], info["estimate"])
