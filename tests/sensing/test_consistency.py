"""Consistency under the unobservable rigid rotation (issue 14): the second-order quotient
EKF's shape ANEES lies in its 95 % band at >= 80 % of steps on X-v0, Prism-v0 and
Icosahedron-v0 with cable lengths (seeded, zero action), the first-order quotient EKF's on
X-v0, and the quotient update never gains information along the rotation; the plain EKF
fails both. On the ground (robot's suite, 0.2 mm reset noise) the contact anchors as
states (ContactAnchorSystem, with Q from the ground's springs and the predict's mean over
the noise) make the EKF consistent on IcosahedronRoll-v0 and PrismRoll-v0."""

import gymnasium as gym
import numpy as np
import pytest

import tenseg_gym  # noqa: F401 - registers the envs
from estimators import anees_band
from tenseg_gym.sensing import shape_nees


def _shape_anees(
    env_id: str, estimator: str, episodes: int, steps: int, **make: object
) -> tuple[np.ndarray, int]:
    """(ANEES per step (steps,), dof) of the shape NEES of info["estimate"] against
    info["state"] over seeded episodes, zero action (``make``: more gym.make options)."""
    values = np.zeros((episodes, steps))
    dof = 0
    for seed in range(episodes):
        env = gym.make(env_id, estimator=estimator, **make)
        system = env.unwrapped.control_view().system
        _, info = env.reset(seed=seed)
        action = np.zeros(env.action_space.shape)
        for k in range(steps):
            _, _, terminated, truncated, info = env.step(action)
            assert not terminated
            values[seed, k], dof = shape_nees(
                system, info["estimate"], info["covariance"], info["state"]
            )
    return values.mean(axis=0), dof


def _inside(anees: np.ndarray, dof: int, episodes: int) -> float:
    lo, hi = anees_band(dof, episodes)
    return float(np.mean((anees >= lo) & (anees <= hi)))


def test_x_quotient_ekf_is_consistent_in_shape_the_plain_ekf_is_not():
    anees, dof = _shape_anees("TensegGym/X-v0", "quotient-ekf", 20, 100)
    assert dof == 10  # 2 (2 n - 3) for n = 4 nodes in the plane
    assert _inside(anees, dof, 20) >= 0.8
    plain, _ = _shape_anees("TensegGym/X-v0", "ekf", 20, 100)
    assert _inside(plain, dof, 20) < 0.7


@pytest.mark.slow
def test_x_second_order_quotient_ekf_is_consistent_in_shape():
    anees, dof = _shape_anees("TensegGym/X-v0", "quotient-ekf-2", 20, 100)
    assert dof == 10
    assert _inside(anees, dof, 20) >= 0.8


@pytest.mark.slow
def test_prism_second_order_quotient_ekf_is_consistent_in_shape():
    """The first-order quotient EKF is inside at 71 % of these steps: its P is centimetres
    wide along the prism's weakly observable, undamped mechanism mode (2.8 Hz), along which
    the pair distances curve by more than the bar lengths' tens of micrometres allow;
    reporting the shape's second-order moments (quotient-ekf-2) fixes that."""
    # full default episodes (250 steps)
    anees, dof = _shape_anees("TensegGym/Prism-v0", "quotient-ekf-2", 20, 250)
    assert dof == 24  # 2 (3 n - 6) for n = 6
    assert _inside(anees, dof, 20) >= 0.8


@pytest.mark.slow
def test_icosahedron_second_order_quotient_ekf_is_consistent_in_shape():
    anees, dof = _shape_anees("TensegGym/Icosahedron-v0", "quotient-ekf-2", 20, 100)
    assert dof == 60  # 2 (3 n - 6) for n = 12
    assert _inside(anees, dof, 20) >= 0.8


@pytest.mark.parametrize("structure", ["TensegGym/X-v0", "TensegGym/Prism-v0"])
def test_no_spurious_information_along_the_rotation(structure):
    """Along the rigid rotations the sensor cannot see (tangents N, read out by A, from
    ``system.canonical``), an update never shrinks the covariance: the quotient EKF's
    A P+ A^T (at its posterior) equals the predicted A P- A^T (at the prior) to
    round-off; the plain EKF's A P+ A^T at the prior, where it linearised h, shrinks."""
    shrink = {}
    for name in ("quotient-ekf", "ekf"):
        env = gym.make(structure, estimator=name)
        wrapper = env
        while not hasattr(wrapper, "estimator"):
            wrapper = wrapper.env
        est, system = wrapper.estimator, wrapper.system
        env.reset(seed=3)
        worst = 0.0
        for _ in range(40):
            env.step(np.zeros(env.action_space.shape))  # predict, then update
            prior, P_prior, P_post = est.kf.x_prior[:, 0], est.kf.P_prior, est.P_post
            A_prior = system.canonical(prior)[2]
            A_post = system.canonical(est.x_post)[2] if name == "quotient-ekf" else A_prior
            before, after = A_prior @ P_prior @ A_prior.T, A_post @ P_post @ A_post.T
            # smallest eigenvalue of (after - before), relative to the variance
            worst = min(worst, np.linalg.eigvalsh(after - before)[0] / np.trace(before))
        shrink[name] = worst
    assert shrink["quotient-ekf"] >= -1e-9
    assert shrink["ekf"] < -1e-3


def _rigidly_moved(
    system, x: np.ndarray, R: np.ndarray, shift: np.ndarray, pivot: np.ndarray
) -> np.ndarray:
    """x (dim_x,) with its nodes turned by R (3, 3) about the point ``pivot`` (3,) m and
    moved by ``shift`` (3,) m, velocities turned alike."""
    r, v = system.positions(x)
    return system.states(((r - pivot) @ R.T + pivot + shift)[None], (v @ R.T)[None])[0]


def _turn(axis: int, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    b, d = (axis + 1) % 3, (axis + 2) % 3
    R = np.eye(3)
    R[b, b], R[b, d], R[d, b], R[d, d] = c, -s, s, c
    return R


def test_ground_quotient_removes_only_the_motions_the_ground_allows():
    """On the ground the quotient filters remove the unseen rigid motions that leave the
    dynamics unchanged, not every unseen one: with cable lengths (PrismRoll-v0's default)
    the heading and the horizontal centre of mass, not the tilt or the height, which
    change the contact forces (f commutes with the first, not with the second). Before,
    canonical turned every rotation away, tilting the robot into the ground, and
    quotient-ekf-2 failed in every one of 10 seeded episodes of 100 steps there (its
    covariance checks); it runs now."""
    env = gym.make("TensegGym/PrismRoll-v0")
    system = env.unwrapped.control_view().system
    _, info = env.reset(seed=4)
    x = info["state"]
    x_c, N, A = system.canonical(x)
    assert N.shape == (system.dim_x, 3)  # heading, translation x, translation y
    np.testing.assert_allclose(A @ N, np.eye(3), atol=1e-9)
    u = np.zeros(system.dim_u)
    r, _ = system.positions(x)
    pivot = np.average(r, axis=0, weights=system.model.masses)
    heading, shift = _turn(2, 0.7), np.array([0.3, -0.2, 0.0])
    moved = _rigidly_moved(system, x, heading, shift, pivot)
    np.testing.assert_allclose(system.canonical(moved)[0], x_c, atol=1e-9)
    # the dynamics commutes with that motion ...
    f_x = system.f(x, u)
    gap = system.f(moved, u) - _rigidly_moved(system, f_x, heading, shift, pivot)
    step = np.abs(f_x - x).max()
    assert np.abs(gap).max() <= 1e-9 * step
    # ... not with a tilt or a lift, which the quotient keeps
    for R, shift in ((_turn(0, 0.05), np.zeros(3)), (np.eye(3), np.array([0.0, 0.0, 0.01]))):
        other = _rigidly_moved(system, x, R, shift, pivot)
        gap = system.f(other, u) - _rigidly_moved(system, f_x, R, shift, pivot)
        assert np.abs(gap).max() > 1e-2 * step
        assert np.abs(system.canonical(other)[0] - x_c).max() > 1e-3
    env = gym.make("TensegGym/PrismRoll-v0", estimator="quotient-ekf-2")
    env.reset(seed=4)  # this seed's filter failed at step 16 before
    for _ in range(25):
        _, _, terminated, _, info = env.step(np.zeros(env.action_space.shape))
        assert not terminated and np.isfinite(info["estimate"]).all()


@pytest.mark.parametrize(
    ("options", "removed"),
    [
        ({"sensor": "imu"}, 3),  # the accelerometers see the tilt: heading, x, y
        ({"sensor": "imu+contact"}, 3),  # the contact heights see the height too
        ({"sensor": "node-position"}, 0),  # they see every rigid motion
    ],
)
def test_ground_quotient_keeps_what_the_sensor_sees(options, removed):
    env = gym.make("TensegGym/PrismRoll-v0", **options)
    system = env.unwrapped.control_view().system
    _, info = env.reset(seed=1)
    _, N, A = system.canonical(info["state"])
    assert N.shape == (system.dim_x, removed)
    np.testing.assert_allclose(A @ N, np.eye(removed), atol=1e-9)


def _roll_shape_anees(env_id: str, estimator: str, episodes: int, steps: int):
    """As :func:`_shape_anees` on a locomotion env with the robot's suite (imu+contact);
    an episode whose filter fails (a ValueError from its covariance checks) counts as
    outside the band from that step on (NaN)."""
    values = np.full((episodes, steps), np.nan)
    dof = 0
    for seed in range(episodes):
        env = gym.make(env_id, sensor="imu+contact", estimator=estimator)
        system = env.unwrapped.control_view().system
        env.reset(seed=seed)
        action = np.zeros(env.action_space.shape)
        for k in range(steps):
            try:
                _, _, terminated, _, info = env.step(action)
            except ValueError:
                break
            assert not terminated
            values[seed, k], dof = shape_nees(
                system, info["estimate"], info["covariance"], info["state"]
            )
    return values.mean(axis=0), dof


def _ground_shape_anees(env_id: str, anchors: bool, episodes: int = 20, steps: int = 100):
    """:func:`_shape_anees` of the EKF on a locomotion env with the robot's suite
    (imu+contact) and a 0.2 mm reset noise, with or without the contact anchors as
    states; computed once per argument set (several tests read it)."""
    key = (env_id, anchors, episodes, steps)
    if key not in _GROUND_RUNS:
        options = {"estimator_options": {"contact_anchors": True}} if anchors else {}
        _GROUND_RUNS[key] = _shape_anees(
            env_id, "ekf", episodes, steps, sensor="imu+contact", reset_noise_scale=2e-4,
            **options,
        )  # fmt: skip
    return _GROUND_RUNS[key]


_GROUND_RUNS: dict = {}


@pytest.mark.slow
def test_contact_anchors_bring_the_ground_ekf_to_its_band():
    """With the anchors as states (``contact_anchors=True``) the EKF's accelerometer
    model is the physics': on a resting PrismRoll-v0 (robot's suite, 0.2 mm reset noise,
    seeds 0-19, 100 steps) its shape ANEES is centred in the band (measured: median 23.9
    against 21.06-27.13), where the plain EKF's is 8.7e4."""
    anees, dof = _ground_shape_anees("TensegGym/PrismRoll-v0", True)
    assert dof == 24
    lo, hi = anees_band(dof, 20)
    assert lo <= np.median(anees) <= hi
    plain, _ = _ground_shape_anees("TensegGym/PrismRoll-v0", False)
    assert np.median(plain) > 100 * hi


@pytest.mark.slow
@pytest.mark.parametrize(
    ("env_id", "dof"), [("TensegGym/IcosahedronRoll-v0", 60), ("TensegGym/PrismRoll-v0", 24)]
)
def test_contact_anchors_make_the_robot_ekf_consistent(env_id, dof):
    """The issue's criterion on the ground (robot's suite, 0.2 mm reset noise, seeds
    0-19, 100 steps): with the anchors as states, Q with the ground's springs and the
    predict's mean over the noise (``noise_samples``), the EKF's shape ANEES is inside
    its band at >= 80 % of steps. Measured on 2026-12-22: IcosahedronRoll-v0 (SUPERball,
    end caps that never slip at rest) 94 %, median 60.0 against 55.29-64.89;
    PrismRoll-v0 (light end caps whose feet creep under the noise) 91 %, median 23.9
    against 21.06-27.13 (58-60 % with the noise-free predict and the members-only Q)."""
    anees, found = _ground_shape_anees(env_id, True)
    assert found == dof
    assert _inside(anees, dof, 20) >= 0.8


@pytest.mark.slow
@pytest.mark.parametrize(
    ("env_id", "dof"), [("TensegGym/PrismRoll-v0", 24), ("TensegGym/IcosahedronRoll-v0", 60)]
)
@pytest.mark.xfail(
    strict=True,
    reason="issue 14 open on the ground: with imu+contact the plain EKF's shape ANEES is far "
    "outside its band (PrismRoll-v0, seeds 0-19, 100 steps: inside at 0 % of steps, median "
    "1.7e7 against 21.1-27.1; IcosahedronRoll-v0 not measured in full; see README 'Sensors "
    "and consistency'): it does not know the contact anchors, whose stiff tangential "
    "springs (1e5 N/m) the accelerometers feel. contact_anchors=True carries them "
    "(test above), but at the envs' 5 mm reset noise (a 500 N kick on 0.15 kg end caps "
    "resting 30 um deep) that filter fails too",
)
def test_roll_envs_ekf_is_consistent_in_shape_with_the_robot_suite(env_id, dof):
    anees, measured_dof = _roll_shape_anees(env_id, "ekf", 20, 100)
    assert measured_dof == dof  # 2 (3 n - 6)
    assert _inside(anees, dof, 20) >= 0.8
