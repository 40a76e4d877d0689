"""A Structure written as MuJoCo MJCF, as an NTRT structure file, or as this project's YAML.

- :func:`to_mjcf`: point masses joined by spatial-tendon springs (the model that
  ``benchmarks/physics.py`` checks against ``simulate``). One body per node carrying the
  node mass (an explicit ``<inertial>`` with a negligible rotational inertia) and a site
  at its origin; one ``<spatial>`` tendon per member with ``stiffness``, ``damping`` and
  ``springlength`` = rest length (a one-sided cable uses the dead band
  ``springlength="0 rho"``: no spring force while 0 <= L <= rho). Nodes move on slide
  joints (exactly a point mass, any dim) or, in 3-D, on a free joint. Tendon damping acts
  on the length rate, so it matches ``damping="axial"``; MuJoCo still damps a slack cable,
  which ``simulate`` does not. Without ``ground``, gravity, contacts and constraints are
  off. With ``ground`` a plane z = 0 (``height``) with ``friction`` is added, contacts are
  on and each node of ``node_radius`` > 0 gets a massless sphere geom of that radius (a
  node of radius 0 is a point and does not collide).
- :func:`to_ntrt_yaml`: NTRT's format (3-D only): bars become tgRodInfo rods whose
  densities carry the node masses (a rod's mass is lumped half at each end on reading;
  what the rods cannot carry, and a tenth of the mass of a node with a contact radius,
  goes to a tgSphereInfo sphere of the node's radius; bars of group ``rigid``, which the
  NTRT reader adds itself, are not written), cables
  become tgBasicActuatorInfo with ``pretension`` = k (L - rest length) at the reference
  geometry, ``max_tension`` / ``target_velocity`` from the member limits (``.inf`` for
  none). z-up is turned back to NTRT's y-up, lengths in m (read it back with
  ``scale=1``). NTRT has no bar stiffness or bar rest length (its rods are rigid) and
  every NTRT cable is an actuator:
  reading the file back gives the same nodes, masses, radii and cables, bars on the same
  pairs at their geometric length with the reader's stiffness rule (or ``rod_stiffness``
  / ``rod_damping``), and every cable actuated. Node names are made NTRT-safe ('.', '/'
  and spaces become '_'). A group whose members need different pretensions or rod
  densities gets one extra tag per member (``group m7``) and reads back as that label.
  Brace bars of the NTRT reader: written back they are rebuilt, not written.
- :func:`to_yaml`: this project's format (:mod:`tenseg_gym.physics.library`); reading it
  back gives an equal Structure (members in group order).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence

import numpy as np
import yaml
from scipy.optimize import linprog

from .model import TensegrityModel
from .stability import max_stable_step
from .structure import Structure, StructureError

#: radius (m) written for every NTRT rod: it only sets the density for the rod's mass
NTRT_ROD_RADIUS = 0.01
_Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def _vec(x: Sequence[float]) -> str:
    return " ".join(repr(float(a)) for a in x)


def to_mjcf(
    structure: Structure,
    joint: str = "slide",
    timestep: float | None = None,
    integrator: str = "RK4",
    ground: dict | None = None,
    gravity: float = 0.0,
) -> str:
    """MJCF text of ``structure`` (see the module docstring).

    joint: ``"slide"`` (one slide joint per axis) or ``"free"`` (3-D only; the rotation is
        inert since the sites sit at the body origins and carry no moment).
    timestep: s; default 1e-3 s, or half the largest stable RK4 step of ``simulate`` for
        the structure (:func:`.stability.max_stable_step`, axial damping) when that is
        smaller (stiff NTRT rods). integrator: MuJoCo's (``"RK4"``, ``"Euler"``, ...).
    ground: None (no ground) or ``{"friction": mu or (slide, spin, roll), "height": z}``.
    gravity: m/s^2 along -z (0: off).
    """
    if joint not in ("slide", "free"):
        raise ValueError(f"joint must be 'slide' or 'free', got {joint!r}")
    if joint == "free" and structure.dim != 3:
        raise ValueError("a free joint would let a 2-D structure leave its plane; use 'slide'")
    if timestep is None:
        model = TensegrityModel(structure, pairs="members", damping="axial")
        timestep = min(1e-3, 0.5 * max_stable_step(model, "rk4"))
    if not (isinstance(timestep, int | float) and timestep > 0 and math.isfinite(timestep)):
        raise ValueError(f"timestep must be a finite number > 0 s, got {timestep!r}")
    if not math.isfinite(gravity):
        raise ValueError(f"gravity must be finite, got {gravity!r}")
    plane = None
    if ground is not None:
        unknown = set(ground) - {"friction", "height"}
        if unknown:
            raise ValueError(f"ground: unknown keys {sorted(unknown)}; allowed friction, height")
        friction = np.atleast_1d(np.asarray(ground.get("friction", 1.0), dtype=float))
        if friction.size == 1:
            friction = np.array([friction[0], 0.005, 0.0001])  # MuJoCo's spin/roll defaults
        if friction.shape != (3,) or not np.all(np.isfinite(friction)) or np.any(friction < 0):
            raise ValueError(f"ground: friction must be >= 0 (1 or 3 numbers), got {friction}")
        height = float(ground.get("height", 0.0))
        plane = (friction, height)
    flags = ['frictionloss="disable"', 'limit="disable"', 'equality="disable"']
    flags += ['actuation="disable"', 'sensor="disable"']
    if plane is None:
        flags = ['contact="disable"', 'constraint="disable"', *flags]
    if gravity == 0.0:
        flags.append('gravity="disable"')
    lines = [
        f'<mujoco model="{_xml_name(structure.name)}">',
        f'  <option integrator="{integrator}" timestep="{timestep!r}"'
        f' gravity="0 0 {-float(gravity)!r}">',
        f"    <flag {' '.join(flags)}/>",
        "  </option>",
        '  <default><joint damping="0" armature="0" stiffness="0"/></default>',
        "  <worldbody>",
    ]
    if plane is not None:
        friction, height = plane
        lines.append(
            f'    <geom name="ground" type="plane" size="0 0 1" pos="0 0 {height!r}"'
            f' contype="2" conaffinity="1" friction="{_vec(friction)}"/>'
        )
    axes = ("1 0 0", "0 1 0", "0 0 1")[: structure.dim]
    for k, (position, mass) in enumerate(zip(structure.nodes, structure.masses, strict=True)):
        pos = np.zeros(3)
        pos[: structure.dim] = position
        radius = float(structure.node_radius[k])
        # a node with an end cap on the ground is a solid sphere (its spin under friction
        # needs a real inertia); otherwise a point mass (the rotation is inert)
        inertia = 0.4 * float(mass) * radius**2 if plane is not None and radius > 0 else 1e-9
        lines.append(f'    <body name="node{k}" pos="{_vec(pos)}">')
        lines.append(
            f'      <inertial pos="0 0 0" mass="{float(mass)!r}"'
            f' diaginertia="{inertia!r} {inertia!r} {inertia!r}"/>'
        )
        if joint == "free":
            lines.append("      <freejoint/>")
        else:
            for a, axis in enumerate(axes):
                lines.append(f'      <joint name="node{k}_{"xyz"[a]}" type="slide" axis="{axis}"/>')
        lines.append(f'      <site name="site{k}" size="0.001"/>')
        if plane is not None and radius > 0:  # caps touch the ground, not each other
            lines.append(
                f'      <geom name="cap{k}" type="sphere" size="{radius!r}" mass="0"'
                f' contype="1" conaffinity="2" friction="{_vec(plane[0])}"/>'
            )
        lines.append("    </body>")
    lines += ["  </worldbody>", "  <tendon>"]
    for k, member in enumerate(structure.members):
        rho = float(member.rest_length)
        spring = f"0 {rho!r}" if member.one_sided else repr(rho)
        lines.append(
            f'    <spatial name="member{k}" stiffness="{float(member.stiffness)!r}"'
            f' damping="{float(member.damping)!r}" springlength="{spring}">'
            f'<site site="site{member.i}"/><site site="site{member.j}"/></spatial>'
        )
    lines += ["  </tendon>", "</mujoco>"]
    return "\n".join(lines) + "\n"


def _xml_name(text: str) -> str:
    return re.sub(r'[<>&"]', "_", text)


# ------------------------------------------------------------------ NTRT
def _ntrt_names(names: Sequence[str]) -> list[str]:
    out: list[str] = []
    for name in names:
        safe = re.sub(r"[.\s/]+", "_", name) or "node"
        candidate, k = safe, 1
        while candidate in out:
            k += 1
            candidate = f"{safe}_{k}"
        out.append(candidate)
    return out


def _uniform(values: list[float]) -> bool:
    return max(values) - min(values) <= 1e-12 * max(1.0, max(abs(v) for v in values))


def _tag(text: str) -> str:
    return re.sub(r"[\s/]+", "_", text) or "group"


def to_ntrt_yaml(structure: Structure) -> str:
    """NTRT structure-file text of a 3-D ``structure`` (see the module docstring)."""
    where = f"structure '{structure.name}'"
    if structure.dim != 3:
        raise StructureError(f"{where}: NTRT files are 3-D; this structure has dim 2")
    names = _ntrt_names(structure.node_names)
    r = structure.nodes @ _Z_UP_TO_Y_UP.T
    # bars of group "rigid" are the ones the NTRT reader adds to brace rods that share a
    # node (one rigid body in NTRT): they are not written, reading builds them again
    bars = [k for k, m in enumerate(structure.members) if m.kind == "bar" and m.group != "rigid"]
    springs = [k for k, m in enumerate(structure.members) if m.kind == "spring"]
    if springs:
        raise StructureError(
            f"{where}: {structure.member_label(springs[0])} is a spring: NTRT's YAML has rods "
            "and one-sided cables only"
        )
    if not bars:
        raise StructureError(f"{where}: has no bars; NTRT needs rods to carry the mass")
    n = structure.n_nodes
    incidence = np.zeros((n, len(bars)))
    for col, k in enumerate(bars):
        incidence[structure.members[k].i, col] = 0.5
        incidence[structure.members[k].j, col] = 0.5
    # rod masses M >= 0 whose halves give every node of radius 0 exactly its mass; a node
    # with a contact radius keeps at least a tenth of its mass for a sphere of that radius
    has_radius = structure.node_radius > 0
    scale = float(structure.masses.max())
    solution = linprog(
        -np.ones(len(bars)),
        A_ub=incidence[has_radius] if has_radius.any() else None,
        b_ub=0.9 * structure.masses[has_radius] if has_radius.any() else None,
        A_eq=incidence[~has_radius] if (~has_radius).any() else None,
        b_eq=structure.masses[~has_radius] if (~has_radius).any() else None,
        bounds=(0, None),
        method="highs",
    )
    if not solution.success:
        raise StructureError(
            f"{where}: the node masses cannot be carried by NTRT rods (half a rod's mass at "
            "each end) and spheres on the nodes with a contact radius; give the nodes that "
            "need more mass a node_radius for a sphere"
        )
    rod_mass = solution.x
    residual = structure.masses - incidence @ rod_mass
    residual[np.abs(residual) <= 1e-12 * scale] = 0.0
    for col, k in enumerate(bars):
        if rod_mass[col] <= 1e-12 * scale:
            raise StructureError(
                f"{where}: {structure.member_label(k)} would carry no mass as an NTRT rod "
                "(NTRT fixes a rod of density 0); node masses this uneven cannot be written"
            )
    spheres = {}
    for node in range(n):
        radius = float(structure.node_radius[node])
        if residual[node] > 0 or radius > 0:
            if radius <= 0 or residual[node] <= 0:
                raise StructureError(
                    f"{where}: node '{structure.node_names[node]}' needs a sphere (mass "
                    f"{residual[node]:.6g} kg beyond its rods, radius {radius:.6g} m); an NTRT "
                    "sphere needs both a radius > 0 and a mass > 0"
                )
            spheres[node] = (radius, residual[node] / (4.0 / 3.0 * math.pi * radius**3))

    pair_groups: dict[str, list[list[str]]] = {}
    builders: dict[str, dict] = {}

    def add_group(group: str, members: list[int], cls: str, params: list[dict]) -> None:
        tag = _tag(group)
        same_keys = len({tuple(sorted(p)) for p in params}) == 1
        if same_keys and all(_uniform([p[key] for p in params]) for key in params[0]):
            pair_groups.setdefault(tag, []).extend(
                [names[structure.members[k].i], names[structure.members[k].j]] for k in members
            )
            builders[tag] = {"class": cls, "parameters": params[0]}
            return
        for k, p in zip(members, params, strict=True):  # one extra tag per member
            key = f"{tag} m{k}"
            pair_groups[key] = [[names[structure.members[k].i], names[structure.members[k].j]]]
            builders[f"m{k}"] = {"class": cls, "parameters": p}

    groups: dict[str, list[int]] = {}
    for k, member in enumerate(structure.members):
        groups.setdefault(member.group or member.kind, []).append(k)
    lengths = structure.member_lengths()
    for group, members in groups.items():
        kinds = {structure.members[k].kind for k in members}
        if group == "rigid" and kinds == {"bar"}:
            continue
        if kinds == {"bar"}:
            params = [
                {
                    "radius": NTRT_ROD_RADIUS,
                    "density": float(
                        rod_mass[bars.index(k)] / (math.pi * NTRT_ROD_RADIUS**2 * lengths[k])
                    ),
                }
                for k in members
            ]
            add_group(group, members, "tgRodInfo", params)
        elif kinds == {"cable"}:
            params = []
            for k in members:
                m = structure.members[k]
                p = {
                    "stiffness": float(m.stiffness),
                    "damping": float(m.damping),
                    "pretension": float(m.stiffness * (lengths[k] - m.rest_length)),
                }
                # no limit is .inf (yaml-cpp reads it); leaving it out would give NTRT's
                # defaults, 1000 and 100
                p["max_tension"] = float(m.max_tension)
                p["target_velocity"] = float(m.max_speed)
                params.append(p)
            add_group(group, members, "tgBasicActuatorInfo", params)
        else:
            raise StructureError(f"{where}: group '{group}' mixes bars and cables")
    nodes = {names[k]: [float(c) for c in r[k]] for k in range(n)}
    for node, (radius, density) in spheres.items():
        # a sphere builder matches a node by its tag (name): a second, coincident node
        sphere = f"{names[node]}_sphere"
        nodes[sphere] = [float(c) for c in r[node]]
        builders[sphere] = {
            "class": "tgSphereInfo",
            "parameters": {"radius": radius, "density": float(density)},
        }
    bar_members = [structure.members[k] for k in bars]
    header = (
        f"# {structure.name}: written by tenseg-gym (tenseg export --format ntrt); lengths in m,\n"
        "# y up. NTRT rods are rigid: tenseg-gym modelled these bars with stiffness "
        f"{sorted({float(m.stiffness) for m in bar_members})} N/m and damping "
        f"{sorted({float(m.damping) for m in bar_members})} N s/m.\n"
    )
    body = {"nodes": nodes, "pair_groups": pair_groups, "builders": builders}
    return header + yaml.safe_dump(body, sort_keys=False, default_flow_style=None, width=100)


# ------------------------------------------------------------------ project YAML
def to_yaml(structure: Structure) -> str:
    """This project's structure-file text of ``structure``; it reads back equal."""
    nodes = {
        name: [float(c) for c in xyz]
        for name, xyz in zip(structure.node_names, structure.nodes, strict=True)
    }
    groups: dict[str, list[int]] = {}
    for k, member in enumerate(structure.members):
        groups.setdefault(member.group, []).append(k)
    if "" in groups:
        raise StructureError(
            f"structure '{structure.name}': members without a group cannot be written "
            "(the format names every group)"
        )
    pair_groups = {}
    builders = {}
    for group, members in groups.items():
        kinds = {structure.members[k].kind for k in members}
        actuated = {bool(structure.members[k].actuated) for k in members}
        if len(kinds) > 1 or len(actuated) > 1:
            raise StructureError(
                f"structure '{structure.name}': group '{group}' mixes kinds or actuation; the "
                "format gives one kind and one actuated flag per group"
            )
        pair_groups[group] = [
            [
                structure.node_names[structure.members[k].i],
                structure.node_names[structure.members[k].j],
            ]
            for k in members
        ]
        builder: dict = {"kind": kinds.pop()}
        for field in ("stiffness", "damping", "rest_length", "max_tension", "max_speed"):
            values = [float(getattr(structure.members[k], field)) for k in members]
            if field.startswith("max_") and all(math.isinf(v) for v in values):
                continue
            if any(math.isinf(v) for v in values):
                raise StructureError(
                    f"structure '{structure.name}': group '{group}' has {field} inf for some "
                    "members only; the format cannot write inf"
                )
            builder[field] = values[0] if len(set(values)) == 1 else values
        builder["actuated"] = actuated.pop()
        builders[group] = builder
    data: dict = {"name": structure.name, "dim": int(structure.dim)}
    data["masses"] = dict(zip(structure.node_names, map(float, structure.masses), strict=True))
    if np.any(structure.node_radius > 0):
        data["radii"] = dict(
            zip(structure.node_names, map(float, structure.node_radius), strict=True)
        )
    data.update(nodes=nodes, pair_groups=pair_groups, builders=builders)
    if structure.defaults:
        data["defaults"] = dict(structure.defaults)
    header = f"# {structure.name}: written by tenseg-gym (tenseg export --format yaml)\n"
    return header + yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=100)
