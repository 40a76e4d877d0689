"""ShapeTask.control_step: the compiled path after the physics equals the task's methods
called one by one, bit for bit; the command and rest-length rules it is built from."""

import numpy as np
import pytest

from tenseg_gym.envs.locomotion import RollTask
from tenseg_gym.envs.task import ShapeTask, _rows_as_given, action_effort, rate_limited_command
from tenseg_gym.physics.contact import Ground
from tenseg_gym.physics.library import load_structure
from tenseg_gym.physics.model import TensegrityModel


def _copies(task: ShapeTask, batch: int) -> dict:
    """B copies of a reset: states, zero commands, keys, counters, contact states; copy
    3 moves at 2 km/s (it diverges every step and is put back), copy 4 has a cable
    folded to 1e-3 of its length (collapsed)."""
    r = np.stack([task.initial_state(np.random.default_rng(i))[0] for i in range(batch)])
    v = np.stack([task.initial_state(np.random.default_rng(i))[1] for i in range(batch)])
    v[3] = 2.0e3
    cables = np.flatnonzero(task.model.one_sided)
    member = cables[0] if cables.size else 0  # a slack cable: no force, it stays folded
    i, j = task.model.pi[member], task.model.pj[member]
    r[4, j] = r[4, i] + 1e-3 * (r[4, j] - r[4, i])
    keys = np.array([[i, 99] for i in range(batch)], dtype=np.uint64)
    return {
        "r": r,
        "v": v,
        "u": np.zeros((batch, task.n_controls)),
        "keys": keys,
        "steps": np.zeros(batch, dtype=np.int64),
        "contact": task.initial_contact_state(r),
    }


CASES = {  # structure and task options; the prism on the ground: contact states too
    "x": ("x", {}),
    "icosahedron": ("icosahedron", {}),
    "prism on the ground": ("prism", {"gravity": 9.81, "ground": Ground()}),
}


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("batch", [5, 37])  # one thread; lane groups on threads, one partial
def test_fused_control_step_equals_the_methods_one_by_one(case, batch):
    structure, options = CASES[case]
    fused, apart = ShapeTask(structure, **options), ShapeTask(structure, **options)
    apart.fused_step = False
    copies = [_copies(fused, batch), _copies(apart, batch)]
    args = [copies[0][k] for k in ("r", "v", "u")]
    action = np.zeros((batch, fused.n_controls))
    assert fused._fuses(*args, action, copies[0]["keys"], copies[0]["steps"], copies[0]["contact"])
    assert not apart._fuses(
        *args, action, copies[1]["keys"], copies[1]["steps"], copies[1]["contact"]
    )
    rng = np.random.default_rng(5)
    statuses = set()
    for _ in range(12):
        action = rng.uniform(-1.5, 1.5, (batch, fused.n_controls))  # some beyond the clip
        outputs = []
        for task, c in zip((fused, apart), copies, strict=True):
            out = task.control_step(
                c["r"], c["v"], c["u"], action, c["keys"], c["steps"], c["contact"]
            )
            c["u"] = out[0]
            outputs.append(out)
        (u1, s1, rew1, e1, f1, y1), (u2, s2, rew2, e2, f2, y2) = outputs
        for got, expected in ((u1, u2), (rew1, rew2), (e1, e2), (y1, y2)):
            np.testing.assert_array_equal(got, expected)
        assert list(s1) == list(s2)
        assert f1.keys() == f2.keys()
        for name in f1:
            np.testing.assert_array_equal(f1[name], f2[name])
        for name in ("r", "v", "contact", "steps"):
            np.testing.assert_array_equal(copies[0][name], copies[1][name])
        statuses.update(s1)
    # (on the ground the folded cable's node lands inside the floor: it diverges too)
    seen = {"diverged", None} if fused.model.ground is not None else {"diverged", "collapsed", None}
    assert seen <= statuses
    assert np.all(np.isfinite(copies[0]["r"])) and copies[0]["steps"][0] == 12
    if fused.model.ground is not None:  # the contact states moved (and were put back)
        assert np.any(copies[0]["contact"] != fused.initial_contact_state(copies[0]["r"]))


def test_control_step_calls_the_methods_where_it_cannot_fuse():
    batch = 6
    cases = {
        "a sensor that reads no lengths": ShapeTask("x", sensor="node-positions"),
        "a sensor suite": ShapeTask("prism", sensor="imu"),
        "no process noise": ShapeTask("x", process_noise=0.0),
        "free fall": ShapeTask("x", gravity=9.81),
        "a task with its own reward": RollTask("prism-robot"),
    }
    for name, task in cases.items():
        c = _copies(task, batch)
        c["v"][3] = 0.0
        c["r"][4] = task.initial_state(np.random.default_rng(4))[0]
        action = np.zeros((batch, task.n_controls))
        fuses = task._fuses(c["r"], c["v"], c["u"], action, c["keys"], c["steps"], c["contact"])
        assert not fuses, name
        features = np.stack([task.episode_features(np.random.default_rng(b)) for b in range(batch)])
        out = task.control_step(
            c["r"], c["v"], c["u"], action, c["keys"], c["steps"], c["contact"], features
        )
        assert out[5].shape == (batch, task.dim_y) and np.all(c["steps"] == 1), name
    # arrays the envs do not hold (float32 actions, strided states): the methods, with
    # the numbers of the compiled path on the env's own arrays
    task = ShapeTask("x")
    c, same = _copies(task, batch), _copies(task, batch)
    action = np.random.default_rng(2).uniform(-1, 1, (batch, task.n_controls))
    wide = np.zeros((batch, *task.r_eq.shape[:-1], 2 * task.r_eq.shape[-1]))
    strided = wide[..., ::2]
    strided[...] = c["r"]
    for r, a in ((strided, action), (c["r"], action.astype(np.float32))):
        assert not task._fuses(r, c["v"], c["u"], a, c["keys"], c["steps"], c["contact"])
    out = task.control_step(strided, c["v"], c["u"], action, c["keys"], c["steps"], c["contact"])
    expected = task.control_step(
        same["r"], same["v"], same["u"], action, same["keys"], same["steps"], same["contact"]
    )
    np.testing.assert_array_equal(out[5], expected[5])
    np.testing.assert_array_equal(strided, same["r"])


# NumPy sums 8 or more terms pairwise, in 8 running sums up to 128, splitting above
@pytest.mark.parametrize("k", [*range(1, 41), 127, 128, 129, 200, 300, 1031])
def test_action_effort_is_numpys_mean_of_the_clipped_squares(k):
    action = np.random.default_rng(k).uniform(-1.5, 1.5, (200, k))
    expected = np.mean(np.clip(action, -1.0, 1.0) ** 2, axis=-1)
    np.testing.assert_array_equal(action_effort(action), expected)
    # one action (k,), a strided batch, and a NaN entry (it stays NaN)
    np.testing.assert_array_equal(action_effort(action[0]), expected[0])
    strided = np.random.default_rng(k).uniform(-1.5, 1.5, (50, 2 * k))[:, ::2]
    np.testing.assert_array_equal(
        action_effort(strided), np.mean(np.clip(strided, -1.0, 1.0) ** 2, axis=-1)
    )
    assert isinstance(action_effort(action[0]), np.float64)
    # the numbers do not depend on the layout (a column-major copy), float32 is float64
    np.testing.assert_array_equal(action_effort(np.asfortranarray(action)), expected)
    single = action.astype(np.float32)
    np.testing.assert_array_equal(action_effort(single), action_effort(single.astype(float)))
    with pytest.raises(TypeError, match="real"):
        action_effort(action + 0j)
    np.testing.assert_array_equal(  # leading axes kept, an empty batch
        action_effort(action[:12].reshape(3, 4, k)), expected[:12].reshape(3, 4)
    )
    assert action_effort(np.zeros((0, k))).shape == (0,)
    action[3, 0] = np.nan
    effort = action_effort(action)
    assert np.isnan(effort[3]) and np.isfinite(np.delete(effort, 3)).all()
    with pytest.raises(ValueError, match="k >= 1"):
        action_effort(np.zeros((4, 0)))


def test_rate_limited_command_is_the_clip_rule_for_any_shapes():
    rng = np.random.default_rng(0)
    k = 4
    max_change, max_rate = rng.uniform(0.05, 0.2, k), rng.uniform(0.001, 0.02, k)

    def rule(a, u):  # the documented rule, in NumPy
        a = np.asarray(a, dtype=float)
        return u + np.clip(np.clip(a, -1.0, 1.0) * max_change - u, -max_rate, max_rate)

    u = rng.uniform(-0.1, 0.1, (6, k))
    for action in (rng.uniform(-2, 2, (6, k)), rng.uniform(-2, 2, k), rng.uniform(-2, 2, (1, k))):
        np.testing.assert_array_equal(
            rate_limited_command(action, u, max_change, max_rate), rule(action, u)
        )
    # an env's step, (B, k) C-contiguous float64 with (k,) limits, takes the rows as they
    # are (the same numbers as the broadcast path); a NaN passes through there too
    action = rng.uniform(-2, 2, (6, k))
    action[2, 1] = np.nan
    assert _rows_as_given(action, u, max_change, max_rate)
    assert not _rows_as_given(action[:, ::-1], u, max_change, max_rate)
    assert not _rows_as_given(action.astype(np.float32), u, max_change, max_rate)
    got = rate_limited_command(action, u, max_change, max_rate)
    np.testing.assert_array_equal(got, rule(action, u))
    assert np.isnan(got[2, 1]) and np.isfinite(np.delete(got.ravel(), 2 * k + 1)).all()
    one = rng.uniform(-2, 2, k)
    got = rate_limited_command(one, np.zeros(k), max_change, max_rate)
    assert got.shape == (k,)
    np.testing.assert_array_equal(got, rule(one, np.zeros(k)))
    strided = rng.uniform(-2, 2, (6, 2 * k))[:, ::2]
    np.testing.assert_array_equal(
        rate_limited_command(strided, u, max_change, max_rate), rule(strided, u)
    )
    # limits broadcast too: a scalar rate limit, per-copy limits (B, k)
    np.testing.assert_array_equal(
        rate_limited_command(u, u, max_change, 0.01),
        u + np.clip(np.clip(u, -1, 1) * max_change - u, -0.01, 0.01),
    )
    per_copy = rng.uniform(0.05, 0.2, (6, k))
    np.testing.assert_array_equal(
        rate_limited_command(u, u, per_copy, max_rate),
        u + np.clip(np.clip(u, -1, 1) * per_copy - u, -max_rate, max_rate),
    )
    nan = np.array([[np.nan, 0.5, 0.0, 2.0]])
    assert np.isnan(rate_limited_command(nan, np.zeros((1, k)), max_change, max_rate)[0, 0])
    with pytest.raises(ValueError, match="broadcast"):
        rate_limited_command(np.zeros((6, 3)), np.zeros((6, 3)), max_change, max_rate)


def test_batch_rest_lengths_add_each_copys_changes_to_the_actuated_members():
    model = TensegrityModel(load_structure("prism"))
    rng = np.random.default_rng(1)
    u = rng.uniform(-0.01, 0.01, (5, model.n_controls))
    expected = np.tile(model.rest_length, (5, 1))
    expected[:, model.actuated] += u
    np.testing.assert_array_equal(model.batch_rest_lengths(u, 5), expected)
    np.testing.assert_array_equal(model.batch_rest_lengths(u[:1], 5), np.tile(expected[0], (5, 1)))
    np.testing.assert_array_equal(model.batch_rest_lengths(u[0], 5), np.tile(expected[0], (5, 1)))
    np.testing.assert_array_equal(
        model.batch_rest_lengths(None, 2), np.tile(model.rest_length, (2, 1))
    )
    np.testing.assert_array_equal(
        model.batch_rest_lengths(0.01, 2),
        model.batch_rest_lengths(np.full(model.n_controls, 0.01), 2),
    )
    with pytest.raises(ValueError, match=r"u must have shape"):
        model.batch_rest_lengths(u, 4)
    with pytest.raises(TypeError, match="real"):
        model.batch_rest_lengths(u + 1j, 5)
