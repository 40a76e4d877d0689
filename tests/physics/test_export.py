"""Structures written as MJCF (checked in MuJoCo against simulate), NTRT YAML and the
project's YAML (both read back with load_structure), and ``tenseg export``."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import tenseg_gym as tg
from tenseg_gym.cli import main
from tenseg_gym.physics.export import to_mjcf, to_ntrt_yaml, to_yaml

NTRT = Path(__file__).resolve().parents[1] / "data" / "ntrt" / "resources" / "YamlStructures"
PRISM_3 = NTRT / "BaseStructures" / "3Prism.yaml"
SPINE = NTRT / "Spines" / "TetrahedralSpine.yaml"


def _write(tmp_path: Path, text: str, name: str = "out.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


# ---------------------------------------------------------------- MJCF
@pytest.mark.parametrize("name", ["x", "prism", "icosahedron"])
def test_mjcf_in_mujoco_follows_simulate(name):
    mujoco = pytest.importorskip("mujoco")
    structure = tg.load_structure(name)
    model = tg.TensegrityModel(structure, pairs="members", damping="axial")
    rng = np.random.default_rng(3)
    r0 = structure.nodes + 0.01 * rng.standard_normal(structure.nodes.shape)
    dt, steps = 1e-3, 300
    ours = tg.simulate(model, r0, None, steps * dt, dt, integrator="rk4").r[-1]
    mj = mujoco.MjModel.from_xml_string(to_mjcf(structure, timestep=dt, integrator="RK4"))
    data = mujoco.MjData(mj)
    data.qpos[:] = (r0 - structure.nodes).ravel()  # slide joints: displacement from pos
    for _ in range(steps):
        mujoco.mj_step(mj, data)
    mujoco.mj_kinematics(mj, data)
    theirs = data.site_xpos[:, : structure.dim]
    moved = np.abs(ours - r0).max()
    assert moved > 1e-3  # the check is not trivial: the nodes move
    # the same RK4 on the same forces: agreement to round-off over 0.3 s
    assert np.abs(theirs - ours).max() < 1e-10


def test_mjcf_ground_plane_and_node_spheres():
    mujoco = pytest.importorskip("mujoco")
    structure = dataclasses.replace(tg.load_structure("prism"), node_radius=0.05)
    lifted = dataclasses.replace(structure, nodes=structure.nodes + [0.0, 0.0, 0.3])
    xml = to_mjcf(lifted, ground={"friction": 0.8}, gravity=9.81, timestep=5e-4)
    mj = mujoco.MjModel.from_xml_string(xml)
    assert mj.ngeom == 1 + structure.n_nodes  # the plane and one sphere per node
    assert np.allclose(mj.geom_size[1:, 0], 0.05)
    assert mj.geom_friction[0, 0] == pytest.approx(0.8)
    assert np.allclose(mj.body_mass[1:], structure.masses)  # the geoms add no mass
    data = mujoco.MjData(mj)
    for _ in range(4000):  # 2 s: falls 0.3 m and rests on the plane
        mujoco.mj_step(mj, data)
    mujoco.mj_kinematics(mj, data)
    z = data.site_xpos[:, 2]
    assert z.min() == pytest.approx(0.05, abs=0.01)  # sphere centres one radius above
    no_ground = mujoco.MjModel.from_xml_string(to_mjcf(structure))
    assert no_ground.ngeom == 0


def test_mjcf_default_step_is_stable_for_stiff_rods():
    mujoco = pytest.importorskip("mujoco")
    cube = tg.load_structure(PRISM_3, rod_stiffness=1e7)  # about 4500 rad/s: < 1 ms
    mj = mujoco.MjModel.from_xml_string(to_mjcf(cube))
    assert mj.opt.timestep < 1e-3
    prism = mujoco.MjModel.from_xml_string(to_mjcf(tg.load_structure("prism")))
    assert prism.opt.timestep == pytest.approx(1e-3)
    data = mujoco.MjData(mj)
    data.qpos[:] = 0.01
    for _ in range(2000):
        mujoco.mj_step(mj, data)
    assert np.all(np.isfinite(data.qpos)) and np.abs(data.qpos).max() < 10


def test_mjcf_refuses_bad_options():
    prism = tg.load_structure("prism")
    with pytest.raises(ValueError, match="joint"):
        to_mjcf(prism, joint="ball")
    with pytest.raises(ValueError, match="free joint"):
        to_mjcf(tg.load_structure("x"), joint="free")
    with pytest.raises(ValueError, match="ground: unknown keys"):
        to_mjcf(prism, ground={"mu": 1})
    with pytest.raises(ValueError, match="friction"):
        to_mjcf(prism, ground={"friction": -1})


# ---------------------------------------------------------------- project YAML
@pytest.mark.parametrize("source", ["x-paper", "prism", "icosahedron", "tower-3", PRISM_3, SPINE])
def test_yaml_export_reads_back_equal(tmp_path, source):
    structure = tg.load_structure(source)
    again = tg.load_structure(_write(tmp_path, to_yaml(structure)))
    assert again == structure
    assert again.defaults == structure.defaults and again.name == structure.name


# ---------------------------------------------------------------- NTRT YAML
def _assert_members_close(a: tg.Structure, b: tg.Structure, skip=()) -> None:
    assert a.node_names == b.node_names
    np.testing.assert_allclose(b.nodes, a.nodes, atol=1e-12)
    np.testing.assert_allclose(b.masses, a.masses, rtol=1e-12)
    np.testing.assert_allclose(b.node_radius, a.node_radius, rtol=1e-12)
    assert a.n_members == b.n_members
    for m, n in zip(a.members, b.members, strict=True):
        assert (m.i, m.j, m.kind) == (n.i, n.j, n.kind)
        for field in ("stiffness", "damping", "rest_length", "max_tension", "max_speed"):
            if (m.kind, field) not in skip:
                assert getattr(n, field) == pytest.approx(getattr(m, field), rel=1e-12)


@pytest.mark.parametrize("source", [PRISM_3, SPINE])
def test_ntrt_export_of_an_ntrt_file_reads_back_the_same(tmp_path, source):
    structure = tg.load_structure(source)
    path = _write(tmp_path, to_ntrt_yaml(structure))
    again = tg.load_structure(path)
    renamed = dataclasses.replace(
        structure, node_names=tuple(n.replace(".", "_") for n in structure.node_names)
    )
    _assert_members_close(renamed, again)
    assert [m.group for m in again.members] == [m.group for m in structure.members]


def test_ntrt_export_of_a_library_structure(tmp_path):
    # NTRT has rigid rods (no bar stiffness or rest length) and only actuated cables: the
    # rest reads back the same
    prism = tg.load_structure("prism")
    path = _write(tmp_path, to_ntrt_yaml(prism))
    again = tg.load_structure(path, rod_stiffness=2000.0, rod_damping=2.0)
    _assert_members_close(prism, again, skip={("bar", "rest_length")})
    assert all(m.actuated for m in again.members if m.kind == "cable")
    for m in again.members:
        if m.kind == "bar":
            assert m.rest_length == pytest.approx(
                np.linalg.norm(prism.nodes[m.j] - prism.nodes[m.i])
            )


def test_ntrt_export_spheres_carry_uneven_masses(tmp_path):
    prism = tg.load_structure("prism")
    masses = prism.masses.copy()
    masses[0] += 0.3  # more than its rod can carry (its rod partner stays at 0.2 kg)
    heavy = dataclasses.replace(prism, masses=masses, node_radius=0.04)
    again = tg.load_structure(_write(tmp_path, to_ntrt_yaml(heavy)), rod_stiffness=2000.0)
    np.testing.assert_allclose(again.masses, masses, rtol=1e-12)
    np.testing.assert_allclose(again.node_radius, 0.04)
    with pytest.raises(tg.StructureError, match="cannot be carried by NTRT rods"):
        to_ntrt_yaml(dataclasses.replace(prism, masses=masses))  # radius 0: no sphere
    with pytest.raises(tg.StructureError, match="3-D"):
        to_ntrt_yaml(tg.load_structure("x"))


# ---------------------------------------------------------------- the command
def test_export_command_writes_each_format(tmp_path, capsys):
    for fmt in ("mjcf", "ntrt", "yaml"):
        out = tmp_path / f"prism.{fmt}"
        assert main(["export", "prism", "--format", fmt, "-o", str(out)]) == 0
        assert out.is_file() and f"wrote {out}" in capsys.readouterr().out
    assert tg.load_structure(tmp_path / "prism.yaml") == tg.load_structure("prism")
    assert tg.load_structure(tmp_path / "prism.ntrt", format="ntrt").n_members == 12
    assert main(["export", str(PRISM_3), "--format", "yaml", "-o", str(tmp_path / "3p.yaml")]) == 0
    assert tg.load_structure(tmp_path / "3p.yaml") == tg.load_structure(PRISM_3)


def test_export_command_refuses_before_work(tmp_path, capsys):
    assert main(["export", "prism", "--format", "yaml", "-o", str(tmp_path)]) == 2
    assert "names a folder" in capsys.readouterr().err
    assert main(["export", "no-such", "--format", "yaml", "-o", str(tmp_path / "a")]) == 2
    assert "unknown structure" in capsys.readouterr().err
    assert main(["export", "x", "--format", "ntrt", "-o", str(tmp_path / "x.yaml")]) == 2
    assert "3-D" in capsys.readouterr().err and not (tmp_path / "x.yaml").exists()
    with pytest.raises(SystemExit):
        main(["export", "prism", "--format", "obj", "-o", str(tmp_path / "a")])
    assert "mjcf" in capsys.readouterr().err  # the choices are listed
