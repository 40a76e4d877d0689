"""Large structures: a model is linear in members until a dense map is asked for.

tower-1000 (3003 nodes, 9003 members) loads, is form-found and steps 1000 RK4 steps within
a memory bound checked here (tracemalloc in this process, peak RSS in a fresh one); the
time goes to ``benchmarks/large.py``. The dense maps are built on first access, equal to
the sparse D, and a filter on a structure that size is refused with what it would cost.
"""

import itertools
import json
import subprocess
import sys
import textwrap
import tracemalloc

import numpy as np
import pytest

import tenseg_gym as tg
from tenseg_gym.physics.coordinates import node_distance_matrix, sparse_node_distance_matrix
from tenseg_gym.physics.form_finding import equilibrium_matrix, structure_residual
from tenseg_gym.physics.model import ALL_PAIRS_MAX_NODES, DENSE_MAPS
from tenseg_gym.sensing.sensors import CableLengthSensor, structure_size
from tenseg_gym.sensing.system import TensegritySystem, estimated_bytes
from tests.tensegrity_helpers import LIBRARY

#: MB of Python/NumPy allocations allowed for loading tower-1000 and for stepping it
#: (linear: its member arrays are ~0.1 MB each; the dense maps would be 0.65-1.95 GB each)
LOAD_MB, STEP_MB = 60.0, 120.0


@pytest.fixture(scope="module")
def tower_1000():
    tracemalloc.start()
    structure = tg.load_structure("tower-1000")
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return structure, peak / 1e6


def test_tower_1000_loads_form_found_within_memory(tower_1000):
    structure, peak_mb = tower_1000
    assert (structure.n_nodes, structure.n_members) == (3003, 9003)
    assert peak_mb < LOAD_MB, f"loading tower-1000 allocated {peak_mb:.0f} MB"
    # the prestress (force-density form finding) holds at that size too
    assert structure_residual(structure) < 1e-9
    rest, length = structure.member_array("rest_length"), structure.member_lengths()
    cable = structure.member_array("kind") == "cable"
    assert np.all(rest > 0)
    assert np.all(rest[cable] < length[cable]) and np.all(rest[~cable] > length[~cable])


def test_tower_1000_steps_within_memory_and_builds_no_dense_map(tower_1000):
    structure, _ = tower_1000
    model = tg.TensegrityModel(structure, pairs="members")
    rng = np.random.default_rng(3)
    r = np.ascontiguousarray(structure.nodes[None] + 1e-3 * rng.standard_normal((1, 3003, 3)))
    v = np.zeros_like(r)
    v[0] = 0.01 * rng.standard_normal((3003, 3))
    v[0] -= model.com(v[0])  # no net momentum
    sensor = CableLengthSensor()
    tracemalloc.start()
    model.step_batch(r, v, None, 1e-3, substeps=1000)
    y = sensor.value(model, r[0], v[0])
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak / 1e6 < STEP_MB, f"1000 RK4 steps of tower-1000 allocated {peak / 1e6:.0f} MB"
    assert model.built_maps() == ()
    assert np.all(np.isfinite(r)) and np.all(np.isfinite(v)) and np.all(np.isfinite(y))
    # it moved, and internal forces kept the total momentum (an independent check)
    assert np.abs(r[0] - structure.nodes).max() > 1e-3
    assert np.abs(model.linear_momentum(v[0])).max() < 1e-10


def test_tower_1000_peak_rss_in_a_fresh_process_under_1_gb():
    # numba's first compilation of the kernels (LLVM) takes several hundred MB once per
    # install, whatever the structure: run the same script on tower-2 first (it compiles
    # and caches every kernel the script uses), then measure tower-1000 in a fresh process
    script = textwrap.dedent(
        """
        import json, sys
        import numpy as np
        import tenseg_gym as tg
        s = tg.load_structure(sys.argv[1])
        m = tg.TensegrityModel(s, pairs="members")
        r = np.ascontiguousarray(s.nodes[None].copy()); v = np.zeros_like(r)
        m.step_batch(r, v, None, 1e-3, substeps=1000)
        # VmHWM, this process's own peak (getrusage's ru_maxrss keeps the forking
        # parent's: pytest's, after the suite, is over 1 GB)
        status = open("/proc/self/status").read().split("VmHWM:")[1].split()
        rss = int(status[0]) * 1024
        print(json.dumps({"rss": rss, "finite": bool(np.isfinite(r).all())}))
        """
    )
    command = [sys.executable, "-c", script]
    subprocess.run([*command, "tower-2"], capture_output=True, timeout=600, check=True)
    done = subprocess.run(
        [*command, "tower-1000"], capture_output=True, text=True, timeout=600, check=True
    )
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["finite"]
    assert out["rss"] < 1e9, f"peak RSS {out['rss'] / 1e6:.0f} MB"


@pytest.mark.parametrize(
    "name, pairs, ordering",
    list(itertools.product(LIBRARY, ["all", "members"], ["node-major", "axis-major"])),
)
def test_sparse_D_equals_dense_D(name, pairs, ordering):
    model = tg.TensegrityModel(tg.load_structure(name), pairs=pairs, ordering=ordering)
    dense = node_distance_matrix(model.n_nodes, model.dim, model.pairs, ordering)
    sparse = sparse_node_distance_matrix(model.n_nodes, model.dim, model.pairs, ordering)
    assert sparse.nnz == 2 * dense.shape[0]
    np.testing.assert_array_equal(sparse.toarray(), dense)
    np.testing.assert_array_equal(model.D_sparse.toarray(), model.D)
    r = model.structure.nodes
    np.testing.assert_array_equal(model.D_sparse @ model.flatten(r), model.delta(r))


def test_maps_built_on_first_use_and_costed():
    model = tg.TensegrityModel(tg.load_structure("tower-2"), pairs="members")
    assert model.built_maps() == ()
    cost = model.map_cost()
    assert model.N.shape == (model.n_members * 3, model.n_z)
    assert model.built_maps() == ("D", "N")
    assert set(model.map_cost(unbuilt_only=True)) == {*DENSE_MAPS[2:], "total"}
    model.linearize(model.structure.nodes)
    assert model.built_maps() == DENSE_MAPS
    for name in DENSE_MAPS:
        assert getattr(model, name).nbytes == cost[name], name
    assert cost["total"] == sum(cost[name] for name in DENSE_MAPS)
    assert model.map_cost(unbuilt_only=True) == {"total": 0.0}
    # later accesses return the same arrays, not a rebuild
    assert model.N is model.N and model.force_map is model.force_map


def test_pairs_all_refused_above_the_node_limit():
    small = tg.load_structure(f"tower-{(ALL_PAIRS_MAX_NODES - 3) // 3}")  # <= the limit
    assert small.n_nodes <= ALL_PAIRS_MAX_NODES
    tg.TensegrityModel(small, pairs="all")
    big = tg.load_structure(f"tower-{ALL_PAIRS_MAX_NODES // 3}")
    assert big.n_nodes > ALL_PAIRS_MAX_NODES
    with pytest.raises(ValueError, match="pairs='members'"):
        tg.TensegrityModel(big, pairs="all")
    tg.TensegrityModel(big, pairs="members")


def test_bad_pairs_and_basis_are_refused_at_construction():
    s = tg.load_structure("x")
    with pytest.raises(ValueError, match="pairs"):
        tg.TensegrityModel(s, pairs="some")
    with pytest.raises(ValueError, match="basis"):
        tg.TensegrityModel(s, basis="qr")


def test_filter_on_tower_1000_is_refused_with_its_cost(tower_1000):
    structure, _ = tower_1000
    model = tg.TensegrityModel(structure, pairs="members")
    cost = estimated_bytes(model)
    assert cost["per_covariance"] == 8.0 * (2 * model.n_z) ** 2
    assert cost["total"] > 20e9
    with pytest.raises(ValueError, match=r"dim_x = 18012\).* GB.*max_bytes"):
        TensegritySystem(model, 0.01, CableLengthSensor(), substeps=10)
    assert model.built_maps() == ()  # refused before building anything


def test_system_size_check_passes_small_structures_and_explicit_bounds():
    model = tg.TensegrityModel(tg.load_structure("tower-10"), pairs="members")
    TensegritySystem(model, 0.01, CableLengthSensor(), substeps=10)
    with pytest.raises(ValueError, match="max_bytes"):
        TensegritySystem(model, 0.01, CableLengthSensor(), substeps=10, max_bytes=1e3)
    with pytest.raises(ValueError, match="max_bytes must be"):
        TensegritySystem(model, 0.01, CableLengthSensor(), substeps=10, max_bytes=-1)


def test_equilibrium_matrix_is_sparse_and_exact():
    s = tg.load_structure("prism")
    pairs = np.array([[m.i, m.j] for m in s.members])
    E = equilibrium_matrix(s.nodes, pairs)
    assert E.nnz == 2 * len(pairs) * s.dim
    dense = np.zeros((s.n_nodes * s.dim, len(pairs)))  # column k: +delta at i, -delta at j
    for k, (i, j) in enumerate(pairs):
        d = s.nodes[j] - s.nodes[i]
        dense[i * s.dim : (i + 1) * s.dim, k] += d
        dense[j * s.dim : (j + 1) * s.dim, k] -= d
    np.testing.assert_array_equal(E.toarray(), dense)


def test_structure_size_in_blocks_equals_all_pairs():
    model = tg.TensegrityModel(tg.load_structure("tower-100"), pairs="members")
    nodes = model.structure.nodes
    full = np.linalg.norm(nodes[:, None] - nodes[None], axis=-1).max()
    assert structure_size(model) == full
