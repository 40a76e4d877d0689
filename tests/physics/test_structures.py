"""Structures: library, force-density prestress, YAML validation errors."""

import dataclasses
import textwrap

import numpy as np
import pytest

import tenseg_gym as tg
from tenseg_gym.physics.form_finding import structure_residual

PRESTRESSED = ["x", "prism", "icosahedron", "tower-1", "tower-4", "tower-10"]


def test_library_lists_the_shipped_structures():
    names = tg.library_names()
    for name in ["x-paper", "x", "prism", "icosahedron", "tower-K"]:
        assert name in names


@pytest.mark.parametrize("name", PRESTRESSED)
def test_prestressed_equilibrium(name):
    s = tg.load_structure(name)
    residual = structure_residual(s)
    assert residual <= 1e-9
    # and the model agrees: zero acceleration at rest in the reference configuration
    model = tg.TensegrityModel(s)
    assert np.abs(model.accelerations(s.nodes)).max() * s.masses.max() <= 1e-9
    tension = -np.einsum("ka,ka->k", model.member_forces(s.nodes), model.member_vectors(s.nodes))
    kinds = s.member_array("kind")
    assert np.all(tension[kinds == "cable"] > 0), "cables must be in tension"
    assert np.all(tension[kinds == "bar"] < 0), "bars must be in compression"


def test_x_paper_is_the_papers_model():
    s = tg.load_structure("x-paper")
    assert s.dim == 2
    np.testing.assert_array_equal(s.nodes, [[0, 0], [0.5, 0], [0, 0.8], [0.5, 0.8]])
    assert {(m.i, m.j) for m in s.members} == {(0, 1), (0, 2), (1, 3), (2, 3), (0, 3), (1, 2)}
    for m in s.members:
        assert (m.stiffness, m.rest_length, m.damping) == (0.5, 1.0, 0.2)
        assert not m.one_sided
    assert s.defaults["damping"] == "vector"
    np.testing.assert_array_equal(s.masses, np.ones(4))
    # eq. (23): the paper's delta in pair order (1,2),(1,3),(1,4),(2,3),(2,4),(3,4)
    model = tg.TensegrityModel(s)
    np.testing.assert_allclose(
        model.delta(s.nodes), [0.5, 0, 0, 0.8, 0.5, 0.8, -0.5, 0.8, 0, 0.8, 0.5, 0]
    )


def test_structure_is_immutable_and_replace_works():
    s = tg.load_structure("prism")
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.dim = 2
    with pytest.raises(ValueError):
        s.nodes[0, 0] = 1.0  # read-only array
    heavier = dataclasses.replace(s, masses=2 * s.masses)
    assert heavier.masses[0] == 2 * s.masses[0] and s.masses[0] == 0.2
    stiffer = dataclasses.replace(s.members[0], stiffness=1.0)
    assert stiffer.stiffness == 1.0 and s.members[0].stiffness != 1.0
    with pytest.raises(tg.StructureError, match="stiffness must be > 0"):
        dataclasses.replace(
            s, members=(dataclasses.replace(s.members[0], stiffness=0.0),) + s.members[1:]
        )


def test_unknown_structure_name_lists_choices():
    with pytest.raises(tg.StructureError, match="x-paper"):
        tg.load_structure("no-such-thing")
    with pytest.raises(tg.StructureError, match="K >= 1"):
        tg.load_structure("tower-0")


GOOD = """
dim: 2
node_mass: 1.0
nodes:
  a: [0.0, 0.0]
  b: [1.0, 0.0]
  c: [0.0, 1.0]
pair_groups:
  side: [[a, b], [a, c]]
  diag: [[b, c]]
builders:
  side: {kind: cable, stiffness: 10.0, rest_length: 0.9, damping: 0.1}
  diag: {kind: bar, stiffness: 100.0, rest_length: 1.5, damping: 0.1}
"""


def write(tmp_path, text, name="s.yaml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def test_good_file_loads(tmp_path):
    s = tg.load_structure(write(tmp_path, GOOD))
    assert s.n_nodes == 3 and s.n_members == 3 and s.name == "s"
    assert s.members[2].kind == "bar" and s.members[0].group == "side"


def check_error(tmp_path, text, *fragments):
    path = write(tmp_path, text, "broken.yaml")
    with pytest.raises(tg.StructureError) as info:
        tg.load_structure(path)
    message = str(info.value)
    assert "broken.yaml" in message, message
    for fragment in fragments:
        assert fragment in message, message


def test_error_unknown_node(tmp_path):
    check_error(tmp_path, GOOD.replace("[[b, c]]", "[[b, d]]"), "diag", "unknown node 'd'")


def test_error_duplicate_member(tmp_path):
    check_error(tmp_path, GOOD.replace("[[b, c]]", "[[b, a]]"), "duplicates member 0", "b-a")


def test_error_self_loop(tmp_path):
    check_error(tmp_path, GOOD.replace("[[b, c]]", "[[c, c]]"), "c-c", "self-loop")


def test_error_zero_length(tmp_path):
    check_error(tmp_path, GOOD.replace("c: [0.0, 1.0]", "c: [1.0, 0.0]"), "b-c", "zero length")


def test_error_non_positive_mass(tmp_path):
    check_error(tmp_path, GOOD + "masses: {b: 0.0}\n", "node 'b'", "mass", "> 0")


def test_error_non_positive_stiffness(tmp_path):
    check_error(tmp_path, GOOD.replace("stiffness: 100.0", "stiffness: -5"), "b-c", "stiffness")


def test_error_negative_damping(tmp_path):
    check_error(
        tmp_path,
        GOOD.replace("damping: 0.1}\n  diag", "damping: -0.1}\n  diag"),
        "a-b",
        "damping must be >= 0",
    )


def test_error_nan_and_inf(tmp_path):
    check_error(
        tmp_path, GOOD.replace("rest_length: 0.9", "rest_length: .nan"), "rest_length", "finite"
    )
    check_error(tmp_path, GOOD.replace("b: [1.0, 0.0]", "b: [.inf, 0.0]"), "node 'b'", "finite")


def test_error_wrong_dimension(tmp_path):
    check_error(
        tmp_path, GOOD.replace("b: [1.0, 0.0]", "b: [1.0, 0.0, 2.0]"), "node 'b'", "2 coordinates"
    )
    check_error(tmp_path, GOOD.replace("dim: 2", "dim: 4"), "dim must be 2 or 3")


def test_error_not_connected(tmp_path):
    text = GOOD.replace("  c: [0.0, 1.0]", "  c: [0.0, 1.0]\n  d: [5.0, 5.0]")
    check_error(tmp_path, text, "not connected", "rank D = 4 < (n-1)*dim = 6", "'d'")


def test_error_missing_and_unknown_fields(tmp_path):
    check_error(tmp_path, GOOD.replace("stiffness: 10.0, ", ""), "builders 'side'", "stiffness")
    check_error(tmp_path, GOOD.replace("kind: cable", "kind: rope"), "kind must be one of")
    check_error(tmp_path, GOOD + "colour: red\n", "unknown keys ['colour']")


def test_error_prestress_without_self_stress(tmp_path):
    text = GOOD.replace(", rest_length: 0.9", "").replace(", rest_length: 1.5", "")
    text += "prestress: {group: side, force_density: 1.0}\n"
    # a triangle of two cables and a bar admits no self-stress
    check_error(tmp_path, text, "no self-stress")
