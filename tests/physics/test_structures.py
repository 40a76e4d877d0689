"""Structures: library, force-density prestress, YAML validation errors."""

import dataclasses
import textwrap
from pathlib import Path

import numpy as np
import pytest

import tenseg_gym as tg
from tenseg_gym.physics.form_finding import structure_residual

PRESTRESSED = [
    "x",
    "prism",
    "icosahedron",
    "superball",
    "prism-robot",
    "tower-1",
    "tower-4",
    "tower-10",
]


def test_library_lists_the_shipped_structures():
    names = tg.library_names()
    for name in ["x-paper", "x", "prism", "icosahedron", "superball", "prism-robot", "tower-K"]:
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


# ----------------------------------------------------------- malformed files: keys, bytes, types


def check_duplicate(tmp_path, text, key, line, where):
    path = write(tmp_path, text, "broken.yaml")
    with pytest.raises(tg.StructureError) as info:
        tg.load_structure(path)
    message = str(info.value)
    assert message.startswith(str(path)), message
    assert f"line {line}," in message and f"duplicate key '{key}'" in message, message
    assert where in message, message


def test_error_duplicate_top_level_key(tmp_path):
    # a second dim would silently win; line 14 of the dedented text (it starts with "\n")
    check_duplicate(tmp_path, GOOD + "dim: 3\n", "dim", 14, "at the top level")


def test_error_duplicate_node(tmp_path):
    # a repeated node would move it
    text = GOOD.replace("  c: [0.0, 1.0]\n", "  c: [0.0, 1.0]\n  a: [5.0, 5.0]\n")
    check_duplicate(tmp_path, text, "a", 8, "under nodes")


def test_error_duplicate_group_and_builder(tmp_path):
    # a repeated cable group would drop cables ...
    text = GOOD.replace("  diag: [[b, c]]\n", "  diag: [[b, c]]\n  side: [[b, c]]\n")
    check_duplicate(tmp_path, text, "side", 11, "under pair_groups")
    # ... a repeated builder would change their kind
    bar = "  side: {kind: bar, stiffness: 1.0, rest_length: 1.0}\n"
    text = GOOD.replace("builders:\n", "builders:\n" + bar)
    check_duplicate(tmp_path, text, "side", 13, "under builders")


def test_error_duplicate_field_inside_a_builder(tmp_path):
    text = GOOD.replace("damping: 0.1}\n  diag", "damping: 0.1, kind: bar}\n  diag")
    check_duplicate(tmp_path, text, "kind", 12, "under builders.side")


def test_error_duplicate_with_prestress_names_the_key_not_the_geometry(tmp_path):
    # the shipped X with its bar group given twice: the key is named, not the geometry
    source = (Path(tg.__file__).parent / "physics" / "structures" / "x.yaml").read_text()
    bars = "  bar: [[n1, n4], [n2, n3]]\n"
    text = source.replace(bars, bars + "  bar: [[n1, n4]]\n")
    path = tmp_path / "broken.yaml"
    path.write_text(text)
    with pytest.raises(tg.StructureError, match="duplicate key 'bar' under pair_groups") as info:
        tg.load_structure(path)
    assert "self-stress" not in str(info.value)


def test_error_not_utf8_names_the_file(tmp_path):
    path = tmp_path / "latin1.yaml"
    path.write_bytes(GOOD.replace("side", "s\xefde").encode("latin-1"))
    with pytest.raises(tg.StructureError) as info:
        tg.load_structure(path)
    message = str(info.value)
    assert message.startswith(str(path)) and "not UTF-8" in message and "0xef" in message
    assert "line 9" in message, message


def test_error_yaml_syntax_names_the_file(tmp_path):
    check_error(tmp_path, GOOD.replace("c: [0.0, 1.0]", "c: [0.0, 1.0"), "not valid YAML", "line")


@pytest.mark.parametrize("value", ["2.0", "true", "'2'", "[2]"])
def test_error_dim_must_be_the_integer_2_or_3(tmp_path, value):
    check_error(tmp_path, GOOD.replace("dim: 2", f"dim: {value}"), "dim must be 2 or 3")


@pytest.mark.parametrize(
    ("old", "new", "fragments"),
    [
        ("node_mass: 1.0", "masses: [1, 2]", ["masses must be a mapping", "list"]),
        ("node_mass: 1.0", "node_mass: heavy", ["node_mass must be a number", "heavy"]),
        ("node_mass: 1.0", "node_mass: [1.0]", ["node_mass must be a number"]),
        ("node_mass: 1.0", "node_mass: 1.0\nmasses: {a: true}", ["mass of node 'a'", "number"]),
        ("nodes:\n  a: [0.0, 0.0]", "nodes:\n  yes: [0.0, 0.0]", ["node name", "True"]),
        ("b: [1.0, 0.0]", "b: {x: 1.0, y: 0.0}", ["node 'b' needs 2 coordinates"]),
        ("b: [1.0, 0.0]", "b: [one, 0.0]", ["node 'b' coordinate must be a number"]),
        ("diag: [[b, c]]", "diag: [[b, [c]]]", ["group 'diag'", "node name"]),
        ("diag: [[b, c]]", "diag: [b, c]", ["group 'diag': pair 'b' is not [node, node]"]),
        ("diag: [[b, c]]", "diag: {b: c}", ["group 'diag': expected a list"]),
        ("stiffness: 100.0", "stiffness: '100 N/m'", ["builders 'diag'", "stiffness", "number"]),
        ("damping: 0.1}\n  diag", "damping: 0.1, actuated: 1}\n  diag", ["actuated must be true"]),
        ("kind: bar", "kind: [bar]", ["builders 'diag'", "kind must be one of"]),
        ("dim: 2", "dim: 2\nname: [x]", ["name must be a non-empty string"]),
        ("dim: 2", "dim: 2\ndefaults: [axial]", ["defaults must be a mapping"]),
        ("dim: 2", "dim: 2\ndefaults: {damping: [axial]}", ["defaults: damping must be one of"]),
    ],
)
def test_error_wrong_types(tmp_path, old, new, fragments):
    assert old in GOOD
    check_error(tmp_path, GOOD.replace(old, new, 1), *fragments)


def test_error_pair_groups_must_be_a_mapping(tmp_path):
    text = GOOD.replace("  side: [[a, b], [a, c]]\n  diag: [[b, c]]\n", "  - [[a, b]]\n")
    check_error(tmp_path, text, "pair_groups must be a mapping", "list")


def test_error_prestress_types(tmp_path):
    text = GOOD.replace(", rest_length: 0.9", "").replace(", rest_length: 1.5", "")
    check_error(tmp_path, text + "prestress: [side, 1.0]\n", "prestress must be a mapping")
    check_error(
        tmp_path, text + "prestress: {group: side, force_density: -1.0}\n", "force_density", "> 0"
    )


def test_structure_refuses_a_float_dim():
    s = tg.load_structure("x")
    with pytest.raises(tg.StructureError, match=r"dim must be 2 or 3 \(an integer\), got 2.0"):
        dataclasses.replace(s, dim=2.0)


def test_merge_keys_may_be_overridden(tmp_path):
    # YAML's merge key: explicit keys override merged ones; that is not a duplicate
    text = GOOD.replace(
        "builders:\n  side: {kind: cable, stiffness: 10.0, rest_length: 0.9, damping: 0.1}",
        "builders:\n  side: &cable {kind: cable, stiffness: 10.0, rest_length: 0.9, damping: 0.1}",
    ).replace("  diag: {kind: bar,", "  diag: {<<: *cable, kind: bar,")
    s = tg.load_structure(write(tmp_path, text))
    assert s.members[2].kind == "bar" and s.members[2].stiffness == 100.0


def test_node_radius_default_scalar_and_per_node(tmp_path):
    assert np.array_equal(tg.load_structure(write(tmp_path, GOOD)).node_radius, np.zeros(3))
    s = tg.load_structure(write(tmp_path, GOOD + "node_radius: 0.05\nradii: {b: 0.08}\n"))
    assert np.array_equal(s.node_radius, [0.05, 0.08, 0.05])
    assert s != tg.load_structure(write(tmp_path, GOOD + "node_radius: 0.05\n"))


def test_error_bad_node_radius(tmp_path):
    check_error(tmp_path, GOOD + "radii: {b: -0.1}\n", "node 'b'", "radius", ">= 0")
    check_error(tmp_path, GOOD + "radii: {d: 0.1}\n", "radii", "unknown node 'd'")
    with pytest.raises(
        tg.StructureError, match=r"node_radius must be a number or have shape \(3,\)"
    ):
        s = tg.load_structure(write(tmp_path, GOOD))
        dataclasses.replace(s, node_radius=[0.1, 0.2])


def test_robot_structures_carry_their_documented_figures():
    ball = tg.load_structure("superball")
    model = tg.TensegrityModel(ball)
    lengths = np.linalg.norm(ball.nodes[model.pj] - ball.nodes[model.pi], axis=1)
    bars = ~model.one_sided
    # NTRT's SUPERball: 1.684 m rods of 3.5 kg, 24 actuated cables of 613 N/m at 245.2 N
    np.testing.assert_allclose(lengths[bars], 1.684, rtol=1e-4)
    assert ball.masses.sum() == pytest.approx(6 * 3.5)
    assert model.n_controls == 24 and np.all(model.one_sided[model.actuated])
    np.testing.assert_allclose(model.stiffness[model.one_sided], 613.0)
    tension = model.stiffness * (lengths - model.rest_length)
    np.testing.assert_allclose(tension[model.one_sided], 245.2, rtol=1e-3)
    np.testing.assert_allclose(ball.node_radius, 0.031)
    assert structure_residual(ball) <= 1e-9 * 245.2
    prism = tg.load_structure("prism-robot")
    model = tg.TensegrityModel(prism)
    lengths = np.linalg.norm(prism.nodes[model.pj] - prism.nodes[model.pi], axis=1)
    np.testing.assert_allclose(lengths[~model.one_sided], 0.36, rtol=1e-9)
    assert model.n_controls == int(model.one_sided.sum()) == 9  # every cable actuated
    assert structure_residual(prism) <= 1e-9
