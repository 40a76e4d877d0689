"""NASA NTRT structure files read unchanged (tenseg_gym.physics.ntrt).

The copies in tests/data/ntrt (Apache 2.0, see its README) are checked always; all 48
YAML files of an NTRT checkout are checked when the mirror is present (a bare git dir:
``TENSEG_NTRT_REPO`` or the default path below). Expected values are computed here from
the file contents and NTRT's rules (mass = density x volume, rest length L - T/k), not
from the importer.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml

import tenseg_gym as tg
from tenseg_gym.physics.equilibrium import force_residual, residual_tolerance, stiffness_matrix
from tenseg_gym.physics.ntrt import yaml_cpp_text

DATA = Path(__file__).resolve().parents[1] / "data" / "ntrt"
BASE = DATA / "resources" / "YamlStructures" / "BaseStructures"
SPINES = DATA / "resources" / "YamlStructures" / "Spines"
DEV = DATA / "src" / "dev"
MIRROR = Path(
    os.environ.get(
        "TENSEG_NTRT_REPO", "/work/.mirror/NASA-Tensegrity-Robotics-Toolkit+NTRTsim/repo"
    )
)
COPIES = sorted(p for p in DATA.rglob("*.yaml"))
#: files of the NTRT checkout that cannot load, and the feature their message names
REFUSED = {
    # NTRT itself throws: L/2 of a pentagon edge < pretension / stiffness = 3
    "resources/YamlStructures/Spines/5PrismSpine.yaml": "shortens the rest length past zero",
    # rods of density 0: fixed bodies in Bullet
    "src/dev/ultra-spine/SpineKinematicsTest/SpineOnlyTest.yaml": "zero mass",
    "src/dev/ultra-spine/SpineKinematicsTest/TetrahedralSpineKinematicsTest.yaml": "zero mass",
    # its builders follow a '%' line, which ends what yaml-cpp reads: no builder for 'rodFixed'
    "src/dev/ultra-spine/SpineKinematicsTest/TetrahedronSymmetricFixed.yaml": "rodFixed",
    # names ./Tetrahedron.yaml, which is not in that folder (NTRT: YAML::BadFile)
    "src/dev/ultra-spine/SpineKinematicsTest/TwoSegSpine.yaml": "no such file",
}


def _ntrt(path: Path) -> dict:
    return yaml.safe_load(yaml_cpp_text(path.read_text()))


def _z_up(xyz) -> np.ndarray:
    x, y, z = np.asarray(xyz, dtype=float)
    return np.array([x, -z, y])


def _settles(structure: tg.Structure) -> np.ndarray:
    """find_equilibrium with gravity off; returns the equilibrium (checked here too: the
    accepted residual, 1e-8 N or round-off of the stiffest member; no energy gained; no
    negative stiffness beyond round-off, mechanisms being neutral)."""
    model = tg.TensegrityModel(structure, pairs="members")
    r = tg.find_equilibrium(model)
    assert np.all(np.isfinite(r))
    assert force_residual(model, r) <= residual_tolerance(model, structure.nodes)
    zero = np.zeros_like(r)
    assert model.energy(r, zero) <= model.energy(structure.nodes, zero) + 1e-9
    lowest, highest = np.linalg.eigvalsh(stiffness_matrix(model, r).toarray())[[0, -1]]
    assert lowest >= -1e-10 * highest
    return r


# ---------------------------------------------------------------- the copies
@pytest.mark.parametrize("path", COPIES, ids=lambda p: str(p.relative_to(DATA)))
def test_every_copy_loads_and_settles(path):
    structure = tg.load_structure(path)
    assert structure.dim == 3
    _settles(structure)


def test_3prism_maps_rods_cables_and_axes():
    path = BASE / "3Prism.yaml"
    spec = _ntrt(path)
    s = tg.load_structure(path)
    nodes = spec["nodes"]
    assert s.node_names == tuple(nodes)  # the file's order
    for name, xyz in nodes.items():
        np.testing.assert_allclose(s.nodes[s.node_names.index(name)], _z_up(xyz), atol=1e-12)
    rod = spec["builders"]["prism_rod"]["parameters"]
    for a, b in spec["pair_groups"]["prism_rod"]:
        length = np.linalg.norm(np.subtract(nodes[a], nodes[b]))
        # every node is the end of exactly one rod: half of that rod's mass
        expected = rod["density"] * math.pi * rod["radius"] ** 2 * length / 2
        assert s.masses[s.node_names.index(a)] == pytest.approx(expected, rel=1e-12)
    cables = [m for m in s.members if m.kind == "cable"]
    bars = [m for m in s.members if m.kind == "bar"]
    assert len(bars) == 3 and len(cables) == 9
    assert all(m.actuated and m.one_sided for m in cables)
    assert max(m.stiffness for m in cables) == 1000
    for m in bars:  # rigid rods: stiff bars at their length
        assert m.stiffness == 100 * 1000
        assert m.rest_length == pytest.approx(np.linalg.norm(s.nodes[m.i] - s.nodes[m.j]))
    for m in cables:
        p = spec["builders"][m.group]["parameters"]
        length = np.linalg.norm(s.nodes[m.i] - s.nodes[m.j])
        assert m.rest_length == pytest.approx(length - p["pretension"] / p["stiffness"])
        assert (m.stiffness, m.damping) == (p["stiffness"], p["damping"])
        assert (m.max_tension, m.max_speed) == (1000.0, 100.0)  # NTRT's defaults


def test_scale_scales_lengths_and_forces_not_mass_or_stiffness():
    one = tg.load_structure(BASE / "3Prism.yaml")
    tenth = tg.load_structure(BASE / "3Prism.yaml", scale=0.1)
    np.testing.assert_allclose(tenth.nodes, 0.1 * one.nodes, rtol=1e-12)
    np.testing.assert_allclose(tenth.masses, one.masses, rtol=1e-12)
    for a, b in zip(one.members, tenth.members, strict=True):
        assert b.stiffness == a.stiffness and b.kind == a.kind
        assert b.rest_length == pytest.approx(0.1 * a.rest_length, rel=1e-12)
        if a.kind == "cable":
            assert b.max_tension == pytest.approx(0.1 * a.max_tension)
            assert b.max_speed == pytest.approx(0.1 * a.max_speed)
    with pytest.raises(tg.StructureError, match="scale"):
        tg.load_structure(BASE / "3Prism.yaml", scale=-1.0)


def test_limits_and_explicit_rod_stiffness():
    path = SPINES / "TetrahedralSpine.yaml"
    s = tg.load_structure(path, rod_stiffness=5e4, rod_damping=3.0)
    cables = [m for m in s.members if m.kind == "cable"]
    assert {(m.max_tension, m.max_speed) for m in cables} == {(7000.0, 12.0)}
    assert {(m.stiffness, m.damping) for m in s.members if m.kind == "bar"} == {(5e4, 3.0)}


def test_rigid_compound_is_braced_and_internal_cables_dropped():
    # the tetrahedron: four rods from one centre node are one rigid body in NTRT
    s = tg.load_structure(BASE / "Tetrahedron.yaml")
    assert s.n_nodes == 5
    groups = sorted(m.group for m in s.members)
    assert groups.count("rod") == 4 and groups.count("rigid") == 6
    lin = tg.TensegrityModel(s, pairs="members").linearize(s.nodes)
    # braced: only the 3 rigid rotations are free (6 zero eigenvalues of A), no mechanism
    eig = np.abs(np.linalg.eigvals(lin.A))
    assert np.sum(eig < 1e-6 * eig.max()) == 6


def test_substructure_series_offset_and_bonds():
    path = SPINES / "TetrahedralSpine.yaml"
    spec = _ntrt(path)
    base = _ntrt(BASE / "Tetrahedron.yaml")
    s = tg.load_structure(path)
    offset = np.array(spec["substructures"]["t1/t2/t3/t4/t5/t6"]["offset"])
    for k in range(6):  # child k+1 is moved by k * offset (NTRT's series index)
        for name, xyz in base["nodes"].items():
            got = s.nodes[s.node_names.index(f"t{k + 1}.{name}")]
            np.testing.assert_allclose(got, _z_up(np.add(xyz, k * offset)), atol=1e-12)
    bonds = spec["bond_groups"]["string"]["t1/t2/t3/t4/t5/t6/node_node"]
    cables = {(s.node_names[m.i], s.node_names[m.j]) for m in s.members if m.kind == "cable"}
    assert len(cables) == 5 * len(bonds)
    for k in range(1, 6):
        for a, b in bonds:
            assert (f"t{k}.{a}", f"t{k + 1}.{b}") in cables


def test_node_edge_bond_moves_the_next_prism_onto_the_edges():
    s = tg.load_structure(SPINES / "3PrismSpine.yaml")
    bonds = _ntrt(SPINES / "3PrismSpine.yaml")["bond_groups"]["horizontal_string"]
    ((key, pairs),) = bonds.items()
    names = key.split("/")[:-1]
    for one, two in zip(names[:-1], names[1:], strict=True):
        # NTRT aligns the centroid of the nodes of `one` with that of the edge midpoints
        # of `two` (rotateAndTranslate): check that
        ligands = [s.nodes[s.node_names.index(f"{one}.{a}")] for a, _ in pairs]
        mids = []
        for _, edge in pairs:
            p, q = edge.split("/")
            mids.append(
                (
                    s.nodes[s.node_names.index(f"{two}.{p}")]
                    + s.nodes[s.node_names.index(f"{two}.{q}")]
                )
                / 2
            )
        np.testing.assert_allclose(np.mean(ligands, 0), np.mean(mids, 0), atol=1e-9)
    # the edges' old cables are replaced by edge-node-edge cables
    cables = {frozenset((s.node_names[m.i], s.node_names[m.j])) for m in s.members}
    a, edge = pairs[0]
    p, q = edge.split("/")
    assert frozenset((f"{names[1]}.{p}", f"{names[1]}.{q}")) not in cables
    assert frozenset((f"{names[1]}.{p}", f"{names[0]}.{a}")) in cables


def test_rotation_and_scale_keep_the_shape():
    cube = tg.load_structure(DEV / "mcdaly" / "12BarTensegrity" / "12BarCube.yaml")
    orient = tg.load_structure(DEV / "mcdaly" / "12BarTensegrity" / "12BarOrient.yaml")
    names = [f"12BarCube.{n}" for n in cube.node_names]
    order = [orient.node_names.index(n) for n in names]
    d_cube = np.linalg.norm(cube.nodes[:, None] - cube.nodes[None], axis=2)
    r = orient.nodes[order]
    d_orient = np.linalg.norm(r[:, None] - r[None], axis=2)
    np.testing.assert_allclose(d_orient, 2 * d_cube, atol=1e-9)
    # angle 0: no turn; scale 2 about the centroid, then translation [0, 25, 0] (y up)
    centre = cube.nodes.mean(0)
    np.testing.assert_allclose(r, centre + 2 * (cube.nodes - centre) + [0, 0, 25], atol=1e-9)
    # rods keep their radius under NTRT's scale: twice the length, twice the mass
    assert orient.masses.sum() == pytest.approx(2 * cube.masses.sum(), rel=1e-12)


def test_box_with_a_tab_and_sphere_spec():
    box = tg.load_structure(DEV / "ultra-spine" / "HorizontalSpine" / "BoxDemo.yaml")
    p = {"width": 0.5, "height": 5, "density": 0.014}  # from the file
    length = 8.0
    assert box.masses.sum() == pytest.approx(p["density"] * length * 4 * p["width"] * p["height"])
    ball = tg.load_structure(DEV / "apsabelhaus" / "YAMLtests" / "stick_with_ball.yaml")
    k = ball.node_names.index("endpoint")  # the sphere's node sits on it: one node
    assert ball.n_nodes == 2 and ball.node_radius[k] == 2.0 and ball.node_radius[1 - k] == 0
    sphere = 0.5 * 4 / 3 * math.pi * 2**3
    stick = 0.5 * 10 * 4 * 0.5 * 0.5
    assert ball.masses[k] == pytest.approx(sphere + stick / 2)


def test_percent_line_ends_what_yaml_cpp_reads():
    path = DEV / "ultra-spine" / "SpineKinematicsTest" / "TetrahedronSymmetric.yaml"
    assert "density: 0.0" in path.read_text()  # after the '%' line: not read
    s = tg.load_structure(path)
    lengths = [np.linalg.norm(s.nodes[m.i] - s.nodes[m.j]) for m in s.members if m.group == "rod"]
    # NTRT's default rod builder: density 1, radius 0.5
    assert s.masses.sum() == pytest.approx(sum(math.pi * 0.25 * L for L in lengths))


def test_format_detection_and_choice():
    path = BASE / "3Prism.yaml"
    assert tg.load_structure(path, format="ntrt") == tg.load_structure(path)
    with pytest.raises(tg.StructureError, match="missing key 'dim'"):
        tg.load_structure(path, format="tenseg")
    with pytest.raises(tg.StructureError, match="format"):
        tg.load_structure(path, format="mjcf")
    with pytest.raises(tg.StructureError, match="library structure"):
        tg.load_structure("prism", scale=0.5)
    with pytest.raises(tg.StructureError, match="NTRT files only"):
        tg.load_structure(Path(tg.physics.__file__).parent / "structures" / "prism.yaml", scale=0.5)


@pytest.mark.parametrize(
    ("text", "feature"),
    [
        ("nodes: {a: [0, 0, 0]}\nwheels: 4\n", "invalid key: wheels"),
        ("builders:\n  rod: {class: tgWheelInfo}\n", "unsupported builder class: tgWheelInfo"),
        ("builders:\n  rod: {class: tgRodInfo, parameters: {mass: 2}}\n", "parameter: mass"),
        ("builders:\n  rod: {parameters: {density: 2}}\n", "class not supplied"),
        (
            "nodes: {a: [0, 0, 0], b: [0, 1, 0], c: [1, 0, 0]}\n"
            "pair_groups: {rod: [[a, b]], string: [[b, c]]}\n",
            "'c' is on no rod",
        ),
        (
            "nodes: {a: [0, 0, 0], b: [0, 1, 0]}\npair_groups: {rod: [[a, b]]}\n"
            "builders:\n  rod: {class: tgRodInfo, parameters: {density: 0}}\n",
            "zero mass",
        ),
        ("substructures:\n  s1/s2: {path: missing.yaml}\n", "no such file"),
        ("bond_groups:\n  string:\n    a/b/glue: [[x, y]]\n", "unsupported bond type: glue"),
        (
            "bond_groups:\n  string:\n    a/b/node_node: [[x, y]]\n",
            "child structure not found: 'a'",
        ),
    ],
)
def test_refusals_name_the_file_and_the_feature(tmp_path, text, feature):
    path = tmp_path / "robot.yaml"
    path.write_text(text)
    with pytest.raises(tg.StructureError) as info:
        tg.load_structure(path, format="ntrt")
    message = str(info.value)
    assert str(path) in message and feature in message


def test_unsupported_bond_type(tmp_path):
    child = tmp_path / "c.yaml"
    child.write_text("nodes: {a: [0, 0, 0], b: [0, 1, 0]}\npair_groups: {rod: [[a, b]]}\n")
    path = tmp_path / "top.yaml"
    path.write_text(
        "substructures:\n  c1/c2: {path: c.yaml, offset: [2, 0, 0]}\n"
        "bond_groups:\n  string:\n    c1/c2/glue: [[a, a]]\n"
    )
    with pytest.raises(tg.StructureError, match="unsupported bond type: glue"):
        tg.load_structure(path)


# ---------------------------------------------------------------- all 48
def _mirror_files(tmp_path: Path) -> list[Path]:
    if not MIRROR.is_dir():
        pytest.skip(f"no NTRT mirror at {MIRROR} (set TENSEG_NTRT_REPO to an NTRTsim git dir)")
    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    names = subprocess.run(
        ["git", "-C", str(MIRROR), "ls-tree", "-r", "--name-only", "HEAD"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.split()
    wanted = [n for n in names if n.endswith(".yaml") and n.startswith(("resources/", "src/dev/"))]
    archive = subprocess.run(
        ["git", "-C", str(MIRROR), "archive", "HEAD", *wanted], check=True, capture_output=True
    ).stdout
    subprocess.run(["tar", "x", "-C", str(tmp_path)], input=archive, check=True)
    return [tmp_path / n for n in wanted]


@pytest.mark.slow
def test_all_ntrt_files_load_or_name_the_feature(tmp_path):
    files = _mirror_files(tmp_path)
    assert len(files) == 48
    loaded = []
    for path in files:
        relative = str(path.relative_to(tmp_path))
        if relative in REFUSED:
            with pytest.raises(tg.StructureError) as info:
                tg.load_structure(path)
            assert str(path) in str(info.value) and REFUSED[relative] in str(info.value)
            continue
        structure = tg.load_structure(path)
        _settles(structure)
        loaded.append(relative)
    assert len(loaded) == 48 - len(REFUSED)


def test_rotation_about_a_reference_then_translation(tmp_path):
    (tmp_path / "rod.yaml").write_text(
        "nodes: {a: [1, 0, 0], b: [2, 0, 0]}\npair_groups: {rod: [[a, b]]}\n"
    )
    path = tmp_path / "top.yaml"
    path.write_text(
        "substructures:\n"
        "  r1/r2:\n    path: rod.yaml\n    translation: [0, 0, 5]\n    offset: [0, 3, 0]\n"
        "  r2:\n    rotation: {axis: [0, 0, 1], angle: 90, reference: [0, 0, 0]}\n"
        "bond_groups:\n  string:\n    r1/r2/node_node: [[b, a]]\n"
    )
    s = tg.load_structure(path)
    # r1: translated only; r2: turned 90 degrees about z (NTRT frame) around the origin,
    # then offset once and translated
    expected = {
        "r1.a": [1, 0, 5],
        "r1.b": [2, 0, 5],
        "r2.a": [0, 1 + 3, 5],
        "r2.b": [0, 2 + 3, 5],
    }
    for name, xyz in expected.items():
        np.testing.assert_allclose(s.nodes[s.node_names.index(name)], _z_up(xyz), atol=1e-12)
