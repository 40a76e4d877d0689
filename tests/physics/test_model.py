"""The node-distance model: D, N, minimal coordinates, analytic linearisation."""

import dataclasses
import itertools

import numpy as np
import pytest
import scipy.linalg

import tenseg_gym as tg
from tenseg_gym.physics.coordinates import (
    column_space_basis,
    flatten,
    node_distance_matrix,
    pseudo_inverse,
    relative_coordinates,
    unflatten,
)
from tests.tensegrity_helpers import LIBRARY, perturbed_state

OPTIONS = list(itertools.product(["all", "members"], ["axial", "vector"]))


def finite_difference_AB(model, x0, u0, eps=1e-6):
    n, k = len(x0), len(u0)
    A = np.zeros((n, n))
    for c in range(n):
        e = np.zeros(n)
        e[c] = eps
        A[:, c] = (model.minimal_derivative(x0 + e, u0) - model.minimal_derivative(x0 - e, u0)) / (
            2 * eps
        )
    B = np.zeros((n, k))
    for c in range(k):
        e = np.zeros(k)
        e[c] = eps
        B[:, c] = (model.minimal_derivative(x0, u0 + e) - model.minimal_derivative(x0, u0 - e)) / (
            2 * eps
        )
    return A, B


@pytest.mark.parametrize("name", LIBRARY)
@pytest.mark.parametrize("pairs,damping", OPTIONS)
def test_analytic_jacobians_match_finite_differences(name, pairs, damping, rng):
    structure = tg.load_structure(name)
    model = tg.TensegrityModel(structure, pairs=pairs, damping=damping)
    for _ in range(3):
        r, v = perturbed_state(structure, rng, scale=0.03)
        u = 0.01 * rng.standard_normal(model.n_controls)
        lin = model.linearize(r, v, u)
        A_fd, B_fd = finite_difference_AB(model, lin.x0, u)
        assert np.linalg.norm(lin.A - A_fd) <= 1e-6 * np.linalg.norm(lin.A)
        assert np.linalg.norm(lin.B - B_fd) <= 1e-6 * np.linalg.norm(lin.B)
        # affine term: the linear model is exact at the linearisation point
        np.testing.assert_allclose(
            lin.A @ lin.x0 + lin.B @ u + lin.c, model.minimal_derivative(lin.x0, u), atol=1e-9
        )


@pytest.mark.parametrize("basis", ["canonical", "orth"])
@pytest.mark.parametrize("ordering", ["node-major", "axis-major"])
@pytest.mark.parametrize("pairs", ["all", "members"])
@pytest.mark.parametrize("name", LIBRARY)
def test_coordinates_round_trip(name, pairs, ordering, basis, rng):
    s = tg.load_structure(name)
    model = tg.TensegrityModel(s, pairs=pairs, ordering=ordering, basis=basis)
    n, dim = s.n_nodes, s.dim
    assert model.N.shape == (model.D.shape[0], (n - 1) * dim)
    np.testing.assert_allclose(model.N.T @ model.N, np.eye(model.n_z), atol=1e-12)
    assert np.linalg.matrix_rank(model.D) == (n - 1) * dim
    r, v = perturbed_state(s, rng)
    # delta lies in col(D), so delta = N z exactly
    np.testing.assert_allclose(model.N @ model.z(r), model.delta(r), atol=1e-12)
    # the way back: z -> positions relative to the centre of mass -> z
    np.testing.assert_allclose(model.node_positions(model.z(r), model.com(r)), r, atol=1e-12)
    z = model.z(r)
    np.testing.assert_allclose(model.z(model.node_positions(z)), z, atol=1e-12)
    r_back, v_back = model.positions_from_state(model.state(r, v), model.com(r), model.com(v))
    np.testing.assert_allclose(v_back, v, atol=1e-12)
    np.testing.assert_allclose(model.com(model.node_positions(model.z(r))), 0, atol=1e-12)


@pytest.mark.parametrize("ordering", ["node-major", "axis-major"])
@pytest.mark.parametrize("name", ["x-paper", "prism", "icosahedron"])
def test_canonical_basis_is_the_polar_factor_of_D_T(name, ordering):
    """Loewdin: N^T D T is symmetric positive definite, which fixes N uniquely."""
    s = tg.load_structure(name)
    model = tg.TensegrityModel(s, ordering=ordering)
    T = relative_coordinates(s.n_nodes, s.dim, ordering)
    S = model.N.T @ model.D @ T
    np.testing.assert_allclose(S, S.T, atol=1e-12)
    assert np.linalg.eigvalsh(S).min() > 0
    # the same basis from the polar decomposition computed another way (scipy)
    U, _ = scipy.linalg.polar(model.D @ T)
    np.testing.assert_allclose(model.N, U, atol=1e-12)
    # the paper's orth(D) spans the same space, but is another basis on symmetric shapes
    N_orth = tg.TensegrityModel(s, ordering=ordering, basis="orth").N
    np.testing.assert_allclose(N_orth @ N_orth.T, model.N @ model.N.T, atol=1e-12)


def test_canonical_basis_orders_like_the_nodes():
    """node-major and axis-major canonical bases are one basis in two orderings."""
    s = tg.load_structure("prism")
    a = tg.TensegrityModel(s, pairs="members", ordering="node-major")
    b = tg.TensegrityModel(s, pairs="members", ordering="axis-major")
    r = perturbed_state(s, np.random.default_rng(3))[0]
    za, zb = a.z(r), b.z(r)
    np.testing.assert_allclose(
        flatten(unflatten(za, 3, "node-major"), "axis-major"), zb, atol=1e-12
    )


def test_pseudo_inverse_keeps_exactly_the_known_rank():
    rng = np.random.default_rng(0)
    U = np.linalg.qr(rng.standard_normal((6, 6)))[0]
    V = np.linalg.qr(rng.standard_normal((5, 5)))[0]
    s = np.array([3.0, 2.0, 1.0, 1e-14, 0.0])  # one round-off singular value
    M = U[:, :5] * s @ V.T
    expected = V[:, :3] / s[:3] @ U[:, :3].T
    np.testing.assert_allclose(pseudo_inverse(M, 3), expected, atol=1e-12)
    assert np.abs(np.linalg.pinv(M, rcond=1e-15)).max() > 1e10  # a cutoff can keep it
    with pytest.raises(ValueError, match="rank"):
        pseudo_inverse(M, 6)


def test_unknown_basis_and_disconnected_structure_are_named():
    s = tg.load_structure("prism")
    with pytest.raises(ValueError, match="basis must be 'canonical' or 'orth'"):
        tg.TensegrityModel(s, basis="svd")
    D = node_distance_matrix(4, 2, np.array([[0, 1], [2, 3]]), "node-major")
    for basis in ("canonical", "orth"):
        with pytest.raises(ValueError, match="connected"):
            column_space_basis(D, relative_coordinates(4, 2, "node-major"), basis)


def test_axis_major_D_is_block_diagonal_corrected_eq10():
    s = tg.load_structure("prism")
    model = tg.TensegrityModel(s, ordering="axis-major")
    P, n = len(model.pairs), s.n_nodes
    D0 = model.D[:P, :n]
    expected = np.kron(np.eye(3), D0)  # [D0 0 0; 0 D0 0; 0 0 D0], no I in the middle row
    np.testing.assert_array_equal(model.D, expected)
    assert set(np.unique(D0)) == {-1.0, 0.0, 1.0}


def test_node_major_D_is_eq7():
    model = tg.TensegrityModel(tg.load_structure("x-paper"))
    I = np.eye(2)
    O = np.zeros((2, 2))
    eq24 = np.block(
        [
            [-I, I, O, O],
            [-I, O, I, O],
            [-I, O, O, I],
            [O, -I, I, O],
            [O, -I, O, I],
            [O, O, -I, I],
        ]
    )
    np.testing.assert_array_equal(model.D, eq24)


def test_output_matrix_for_the_papers_sensor():
    model = tg.TensegrityModel(tg.load_structure("x-paper"))
    C1 = np.zeros((6, 12))
    C1[:2, :2] = np.eye(2)  # eq. (25): only delta_12
    C = model.output_matrix(C1, np.zeros((6, 12)))
    assert C.shape == (6, 12)
    x = model.state(model.structure.nodes)
    np.testing.assert_allclose(C @ x, [0.5, 0, 0, 0, 0, 0], atol=1e-12)
    with pytest.raises(ValueError, match="12 columns"):
        model.output_matrix(np.zeros((2, 5)))


def test_slack_cable_carries_no_force():
    s = tg.load_structure("x")
    model = tg.TensegrityModel(s)
    r = np.array(s.nodes)
    r[1, 0] -= 0.2  # shorten the n1-n2 cable (0.5 m, rest 0.45 m) to 0.3 m: slack
    k = next(i for i, m in enumerate(s.members) if (m.i, m.j) == (0, 1))
    v = np.zeros_like(r)
    v[1, 0] = 1.0  # even while it moves
    f = model.member_forces(r, v)
    np.testing.assert_array_equal(f[k], 0.0)
    lin = model.linearize(r, v)
    from tenseg_gym.physics import kernel

    jd, jv, jr = kernel.member_jacobians(
        model.member_vectors(r), v[model.pj] - v[model.pi], model.law, model.rest_length
    )
    assert not jd[k].any() and not jv[k].any() and not jr[k].any()
    # the same cable stretched pulls
    r[1, 0] = 0.6
    assert np.linalg.norm(model.member_forces(r)[k]) > 0
    assert lin.B.shape == (model.state_dim, 4)


def test_bad_inputs_raise_clear_errors():
    s = tg.load_structure("prism")
    model = tg.TensegrityModel(s)
    with pytest.raises(ValueError, match=r"shape \(6, 3\)"):
        model.accelerations(np.zeros((5, 3)))
    with pytest.raises(ValueError, match="finite"):
        model.accelerations(np.full((6, 3), np.nan))
    with pytest.raises(ValueError, match=r"control u must have shape \(3,\)"):
        model.linearize(s.nodes, u=np.zeros(2))
    with pytest.raises(ValueError, match="finite"):
        model.linearize(s.nodes, u=np.array([0.0, np.nan, 0.0]))
    with pytest.raises(ValueError, match="pairs"):
        tg.TensegrityModel(s, pairs="some")
    with pytest.raises(ValueError, match="damping"):
        tg.TensegrityModel(s, damping="viscous")


def test_negative_or_zero_rest_length_is_refused():
    s = tg.load_structure("x")
    for rest in (-0.3, 0.0):
        member = dataclasses.replace(s.members[2], rest_length=rest)
        with pytest.raises(tg.StructureError, match=r"member 2 \(n2-n4.*rest_length must be > 0"):
            dataclasses.replace(s, members=s.members[:2] + (member,) + s.members[3:])
    model = tg.TensegrityModel(s)
    u = np.zeros(model.n_controls)
    u[1] = -model.rest_length[model.actuated[1]]  # rest + u = 0
    pattern = r"u\[1\] = .* leaves member 1 \(n1-n3, group 'cable'\) a rest length of 0 m"
    with pytest.raises(ValueError, match=pattern):
        model.rest_lengths(u)
    u[1] -= 0.1  # and below
    for call in (
        lambda: model.accelerations(s.nodes, u=u),
        lambda: model.member_forces(s.nodes, u=u),
        lambda: model.linearize(s.nodes, u=u),
        lambda: tg.simulate(model, s.nodes, None, t_final=0.1, dt=0.01, controls=u),
        lambda: tg.simulate(model, s.nodes, None, t_final=0.1, dt=0.01, controls=lambda t: u),
    ):
        with pytest.raises(ValueError, match=r"u\[1\] = .*rest lengths must stay > 0"):
            call()


def test_centre_of_mass_is_the_mass_weighted_mean_for_any_leading_axes(rng):
    """The compiled formula (nodes added in order) against the weighted mean written
    out, to the bit (the numbers of the einsum it replaced), for every batch shape, a
    strided array and integer input; a wrong node count is a clear error."""
    from tenseg_gym.physics.model import centre_of_mass

    masses = rng.uniform(0.1, 2.0, 7)
    weights = masses / masses.sum()
    for shape in [(7, 3), (5, 7, 3), (2, 4, 7, 2), (0, 7, 3)]:
        r = rng.normal(size=shape) * 10.0
        expected = np.einsum("n,...na->...a", weights, r)
        got = centre_of_mass(r, masses)
        assert got.shape == shape[:-2] + shape[-1:]
        np.testing.assert_array_equal(got, expected)
    strided = rng.normal(size=(6, 14, 3))[:, ::2]
    np.testing.assert_array_equal(
        centre_of_mass(strided, masses), np.einsum("n,...na->...a", weights, strided)
    )
    whole = np.arange(21).reshape(7, 3)
    np.testing.assert_array_equal(
        centre_of_mass(whole, masses), np.einsum("n,na->a", weights, whole.astype(float))
    )
    layouts = rng.normal(size=(5, 7, 3))  # the numbers do not depend on the layout
    np.testing.assert_array_equal(
        centre_of_mass(np.asfortranarray(layouts), masses), centre_of_mass(layouts, masses)
    )
    with pytest.raises(TypeError, match="real"):
        centre_of_mass(layouts + 0j, masses)
    with pytest.raises(ValueError, match=r"r must have shape \(\.\.\., 7, dim\)"):
        centre_of_mass(np.zeros((5, 6, 3)), masses)
