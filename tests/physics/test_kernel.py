"""The compiled kernel's shared paths give the same bits: the tangent step's state, the
serial and parallel batches, and ``TensegrityModel.step_batch`` against ``simulate``."""

import numpy as np
import pytest

import tenseg_gym as tg
from tenseg_gym.physics import kernel
from tests.tensegrity_helpers import perturbed_state

INTEGRATORS = {"rk4": kernel.RK4, "symplectic-euler": kernel.SYMPLECTIC_EULER}


def test_member_law_is_the_models_arrays():
    model = tg.TensegrityModel(tg.load_structure("prism"), damping="vector")
    law = model.law
    assert isinstance(law, kernel.MemberLaw)
    assert law.pi is model.pi and law.pj is model.pj and law.stiffness is model.stiffness
    assert law.damping is model.damping_coefficient and law.one_sided is model.one_sided
    assert law.axial is False


@pytest.mark.parametrize("integrator", INTEGRATORS)
@pytest.mark.parametrize("name", ["x", "icosahedron", "icosahedron-on-ground"])
def test_tangent_step_advances_the_state_like_step(name, integrator, rng):
    on_ground = name.endswith("-on-ground")
    s = tg.load_structure(name.removesuffix("-on-ground"))
    ground = tg.Ground(height=-0.49) if on_ground else None
    model = tg.TensegrityModel(s, gravity=9.81 if on_ground else None, ground=ground)
    r0, v0 = perturbed_state(s, rng, 0.02)
    r0, v0 = np.ascontiguousarray(r0), np.ascontiguousarray(v0)
    if on_ground:
        assert model.in_contact(r0).any()
    rest = model.rest_lengths(0.01 * rng.standard_normal(model.n_controls))
    method, dt, steps = INTEGRATORS[integrator], 1e-3, 7
    work = np.empty((8, model.n_nodes, model.dim))
    nodes = (model.inv_mass, model.external_forces, model.gravity, model.contact)
    r, v = r0.copy(), v0.copy()
    state = model.initial_contact_state(r0)
    kernel.step_n(r, v, steps, dt, method, model.law, rest, *nodes, state, work)
    rt, vt = r0.copy(), v0.copy()
    size = model.n_nodes * model.dim
    tr = rng.standard_normal((size, 5))
    tv = rng.standard_normal((size, 5))
    state_t = model.initial_contact_state(r0)
    ta = np.zeros((size, 5))
    kernel.step_tangent_n(
        rt, vt, tr, tv, steps, 5, dt, method, model.law, rest, *nodes, state_t, ta,
        np.empty(0, np.int64), work,
    )  # fmt: skip
    np.testing.assert_array_equal(rt, r)
    np.testing.assert_array_equal(vt, v)
    np.testing.assert_array_equal(state_t, state)


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_model_step_batch_matches_simulate_bit_for_bit(integrator, rng):
    s = tg.load_structure("prism")
    model = tg.TensegrityModel(s, gravity=9.81)
    batch, substeps, dt = 20, 3, 1e-3
    r0 = np.stack([perturbed_state(s, rng, 0.02)[0] for _ in range(batch)])
    u = 0.01 * rng.standard_normal((batch, model.n_controls))
    results = []
    for parallel in (False, True):
        r, v = r0.copy(), np.zeros_like(r0)
        model.step_batch(r, v, u, dt, substeps=substeps, integrator=integrator, parallel=parallel)
        results.append((r, v))
    np.testing.assert_array_equal(results[0][0], results[1][0])
    np.testing.assert_array_equal(results[0][1], results[1][1])
    for b in (0, batch - 1):
        trajectory = tg.simulate(
            model, r0[b], None, substeps * dt, dt, integrator=integrator, controls=u[b]
        )
        np.testing.assert_array_equal(results[0][0][b], trajectory.r[-1])
        np.testing.assert_array_equal(results[0][1][b], trajectory.v[-1])
    # one (k,) control for every copy is the same as that row repeated
    r1, v1 = r0.copy(), np.zeros_like(r0)
    model.step_batch(r1, v1, u[0], dt, substeps=substeps, integrator=integrator)
    r2, v2 = r0.copy(), np.zeros_like(r0)
    model.step_batch(
        r2, v2, np.tile(u[0], (batch, 1)), dt, substeps=substeps, integrator=integrator
    )
    np.testing.assert_array_equal(r1, r2)
    np.testing.assert_array_equal(v1, v2)


def test_model_step_batch_rejects_bad_inputs():
    model = tg.TensegrityModel(tg.load_structure("x"))
    r = np.zeros((2, model.n_nodes, model.dim))
    with pytest.raises(ValueError, match="shape"):
        model.step_batch(r, np.zeros((3, model.n_nodes, model.dim)), None, 1e-3)
    with pytest.raises(ValueError, match="integrator"):
        model.step_batch(r, r.copy(), None, 1e-3, integrator="euler")


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_a_lone_system_compiled_for_one_lane_equals_it_among_lanes(integrator, rng):
    """kernel.step (``_step_lanes_fixed``, L = 1 known when compiling) gives the bits of
    the same system in lane 3 of step_lanes (L read from the shape), on the ground with
    stick-slip contact (each of the five lanes against its lone run); and a batch of one
    (its group compiled for one lane) equals copy 0 of a batch of LANES + 1 (in a full
    group, L read from the shape)."""
    s = tg.load_structure("prism")
    states = [perturbed_state(s, rng, 0.05) for _ in range(5)]
    r0 = np.stack([np.ascontiguousarray(r) for r, _ in states])
    v0 = np.stack([np.ascontiguousarray(v) for _, v in states])
    ground = tg.Ground(height=float(r0[3, :, 2].min()) + 0.002)  # its lowest nodes sink
    model = tg.TensegrityModel(s, gravity=9.81, ground=ground)
    assert model.in_contact(r0[3]).any()
    rest = model.rest_lengths(0.01 * rng.standard_normal(model.n_controls))
    method, dt, n, dim = INTEGRATORS[integrator], 1e-3, model.n_nodes, model.dim
    ext = 0.5 * rng.standard_normal((5, n, dim))
    nodes = (model.inv_mass,)
    # each a lone system, 20 steps
    lone = []
    for c in range(5):
        r, v = r0[c].copy(), v0[c].copy()
        state = model.initial_contact_state(r)
        for _ in range(20):
            kernel.step(
                r, v, dt, method, model.law, rest, *nodes, ext[c], model.gravity,
                model.contact, state, np.empty((8, n, dim)),
            )  # fmt: skip
        lone.append((r, v, state))
    # the five side by side (copies in the last index)
    rl = np.ascontiguousarray(r0.transpose(1, 2, 0))
    vl = np.ascontiguousarray(v0.transpose(1, 2, 0))
    cl = np.ascontiguousarray(
        np.stack([model.initial_contact_state(x) for x in r0]).transpose(1, 2, 0)
    )
    restl = np.ascontiguousarray(np.repeat(rest[:, None], 5, axis=1))
    extl = np.ascontiguousarray(ext.transpose(1, 2, 0))
    work = np.empty((8, n, dim, 5))
    for _ in range(20):
        kernel.step_lanes(
            rl, vl, dt, method, model.law, restl, *nodes, extl, model.gravity, model.contact,
            cl, work,
        )  # fmt: skip
    assert not np.array_equal(lone[3][2], model.initial_contact_state(r0[3]))  # contact ran
    for c, (r, v, state) in enumerate(lone):
        np.testing.assert_array_equal(rl[..., c], r)
        np.testing.assert_array_equal(vl[..., c], v)
        np.testing.assert_array_equal(cl[..., c], state)
    # the batched stepper: a batch of one (its group compiled for one lane) and the same
    # copy first in a batch of LANES + 1 (a full group, L read from the shape)
    batch = kernel.LANES + 1
    rb = np.repeat(r0[3][None], batch, axis=0)
    rb[1:] += 1e-4 * rng.standard_normal(rb[1:].shape)
    vb = np.repeat(v0[3][None], batch, axis=0)
    u = 0.01 * rng.standard_normal((batch, model.n_controls))
    outs = []
    for rows in (slice(0, 1), slice(0, batch)):
        r_b, v_b = rb[rows].copy(), vb[rows].copy()
        cs = np.stack([model.initial_contact_state(x) for x in r_b])
        model.step_batch(r_b, v_b, u[rows], dt, substeps=7, integrator=integrator, contact_state=cs)
        outs.append((r_b[0], v_b[0], cs[0]))
    assert not np.array_equal(outs[0][2], model.initial_contact_state(rb[0]))
    for one, many in zip(outs[0], outs[1], strict=True):
        np.testing.assert_array_equal(one, many)


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_a_lone_planar_system_with_slack_cables_equals_it_among_lanes(integrator, rng):
    """The one-lane member loop in 2-D (no z rows), with slack cables: kernel.step
    gives the bits of each of three planar X systems stepped side by side in step_lanes,
    the middle one with its cables shortened by 30 % (all taut) and the others lengthened
    by 20 % (slack)."""
    s = tg.load_structure("x")
    model = tg.TensegrityModel(s)
    n, dim = model.n_nodes, model.dim
    assert dim == 2
    method, dt = INTEGRATORS[integrator], 1e-3
    states = [perturbed_state(s, rng, 0.02) for _ in range(3)]
    cables = model.one_sided
    rests = [model.rest_lengths(np.zeros(model.n_controls)) for _ in range(3)]
    for c, factor in enumerate((1.2, 0.7, 1.2)):
        rests[c] = np.where(cables, factor * rests[c], rests[c])
    ext = 0.5 * rng.standard_normal((3, n, dim))
    lone = []
    for c in range(3):
        r, v = states[c][0].copy(), states[c][1].copy()
        delta = r[model.pj] - r[model.pi]
        forces = kernel.member_forces(delta, np.zeros_like(delta), model.law, rests[c])
        slack = cables & ~forces.any(axis=1)
        assert slack.any() if c != 1 else not slack.any()  # slack cables do occur
        state = model.initial_contact_state(r)
        for _ in range(15):
            kernel.step(
                r, v, dt, method, model.law, rests[c], model.inv_mass, ext[c], model.gravity,
                None, state, np.empty((8, n, dim)),
            )  # fmt: skip
        lone.append((r, v))
    rl = np.ascontiguousarray(np.stack([x for x, _ in states], axis=-1))
    vl = np.ascontiguousarray(np.stack([y for _, y in states], axis=-1))
    restl = np.ascontiguousarray(np.stack(rests, axis=-1))
    extl = np.ascontiguousarray(ext.transpose(1, 2, 0))
    cl = np.zeros((n, dim + 1, 3))
    for _ in range(15):
        kernel.step_lanes(
            rl, vl, dt, method, model.law, restl, model.inv_mass, extl, model.gravity, None,
            cl, np.empty((8, n, dim, 3)),
        )  # fmt: skip
    for c, (r, v) in enumerate(lone):
        np.testing.assert_array_equal(rl[..., c], r)
        np.testing.assert_array_equal(vl[..., c], v)


@pytest.mark.parametrize("env_id", ["TensegGym/Icosahedron-v0", "TensegGym/PrismRoll-v0"])
def test_force_noise_drawn_in_the_kernel_equals_the_forces_drawn_apart(env_id):
    """A ``ForceNoise``: the parallel kernel draws each lane group's node forces in its
    own thread (``kernel.step_batch_parallel`` with keys), the serial path draws them first;
    both step exactly as the forces of ``process_forces`` do, over a batch with a
    partial lane group, on the ground too (contact states advanced alike)."""
    import gymnasium as gym

    from tenseg_gym.physics.model import ForceNoise
    from tenseg_gym.physics.philox import draw_key

    task = gym.make(env_id).unwrapped.task
    model, rng, batch = task.model, np.random.default_rng(2), kernel.LANES + 5
    states = [task.initial_state(rng) for _ in range(batch)]
    r0, v0 = np.array([s[0] for s in states]), np.array([s[1] for s in states])
    keys = np.stack([draw_key(rng) for _ in range(batch)])
    steps = rng.integers(0, 500, batch)
    u = 0.002 * rng.uniform(-1, 1, (batch, task.n_controls))
    forces, noise = task.process_forces(keys, steps), task.force_noise(keys, steps)
    assert isinstance(noise, ForceNoise)

    def step(f, parallel):
        r, v = r0.copy(), v0.copy()
        contact = task.initial_contact_state(r0)
        model.step_batch(
            r, v, u, task.system.physics_dt, substeps=task.frame_skip, forces=f,
            integrator=task.system.integrator, parallel=parallel, contact_state=contact,
        )  # fmt: skip
        return r, v, contact

    apart = step(forces, False)
    for f, parallel in ((forces, True), (noise, False), (noise, True)):
        for got, want in zip(step(f, parallel), apart, strict=True):
            np.testing.assert_array_equal(got, want)
    assert not np.array_equal(step(None, True)[0], apart[0])  # the noise moved the nodes
    # given forces need not be contiguous on the parallel path (a broadcast array)
    r, v = r0.copy(), v0.copy()
    model.step_batch(
        r, v, u, task.system.physics_dt, substeps=task.frame_skip, parallel=True,
        forces=np.broadcast_to(forces[:1], forces.shape), integrator=task.system.integrator,
        contact_state=task.initial_contact_state(r0),
    )  # fmt: skip
    assert np.isfinite(r).all()
    for std, match in (
        (-1.0, "a real number >= 0"),
        (np.nan, "a real number >= 0"),
        (np.inf, "finite"),
    ):
        with pytest.raises(ValueError, match=f"ForceNoise std must be {match}"):
            ForceNoise(keys, steps, std)
    with pytest.raises(ValueError, match="ForceNoise has 36 keys for 37 copies"):
        model.step_batch(
            r0.copy(), v0.copy(), u, 1e-3, forces=ForceNoise(keys[1:], steps[1:], 1.0),
            parallel=True,
        )  # fmt: skip
