"""The paper's simulation study (Section VI, Fig. 2) as a reproducible computation.

Planar X (``x-paper``), linearised at the given configuration with zero velocity and
u = 0; only delta_12 is measured (C1 of eq. 25, C2 = 0, y has 6 rows of which 4 are
zero); Q = 100 I_12, R = 2 I_6; observer gain from python-control ``lqe``; the
estimation error of the linear closed loop obeys e' = (A - L C) e (the plant's B u
and c cancel), from e(0) = 0.03 in every minimal coordinate.
"""

from __future__ import annotations

import csv
import io
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.linalg

from estimators import LinearSystem, Luenberger, observer_gain, zoh

from .. import outputs
from ..physics.coordinates import Basis
from ..physics.library import load_structure
from ..physics.model import TensegrityModel

ASSUMPTIONS = {
    "masses": "1 kg per node (the paper gives no masses)",
    "members": "all six node pairs are two-sided springs (eq. 4): mu = 0.5 N/m, rho = 1 m, "
    "gamma = 0.2 N s/m; bars 1-4 and 2-3, cables 1-2, 1-3, 2-4, 3-4",
    "damping": "vector damping, -gamma * delta_dot, as eq. (4) prints it",
    "coordinates": "pairs='all' in the paper's order (1,2),(1,3),(1,4),(2,3),(2,4),(3,4), "
    "node-major ordering (eq. 5-7), N the canonical (Loewdin) basis "
    "D T (T^T D^T D T)^(-1/2), T the node coordinates relative to node 1, unique and the "
    "same on every machine (--basis orth: the paper's orth(D), which is not)",
    "linearisation point": "the given node positions (not an equilibrium, so c != 0), "
    "zero velocity, rest lengths as given (u = 0)",
    "observer": "x^' = A x^ + B u + L (y - C x^) + c (eq. 22 corrected); "
    "L = P C^T R^-1 from control.lqe(A, I, C, Q, R), i.e. Q and R read as process and "
    "measurement noise intensities of the dual (Kalman) problem",
    "measurement": "y = C1 delta + C2 delta_dot with C1 = [I 0 ... 0; 0 ...] (eq. 25), C2 = 0",
    "initial error": "e_i = 0.03 in each of the 12 minimal coordinates (z and z_dot)",
    "simulation": "the error of the linear closed loop, e(t) = expm((A - L C) t) e(0); "
    "also run through the discrete (zero-order-hold) Luenberger observer for a check",
    "basis dependence": "the curve depends on N (e(0) = 0.03 is basis dependent); the "
    "eigenvalues of A - L C do not: 'error_norm_rotated_basis' repeats the curve "
    "with N replaced by N Theta for a random rotation Theta",
}


@dataclass(frozen=True)
class PaperStudy:
    """Results of the Section VI study; arrays as documented in :func:`run_paper_study`."""

    A: np.ndarray
    C: np.ndarray
    L: np.ndarray
    P: np.ndarray
    t: np.ndarray
    error_norm: np.ndarray
    error_norm_discrete: np.ndarray
    error_norm_rotated: np.ndarray
    open_loop_eigenvalues: np.ndarray
    closed_loop_eigenvalues: np.ndarray
    closed_loop_eigenvalues_rotated: np.ndarray
    basis: str

    def to_json(self) -> dict:
        return {
            "open_loop_eigenvalues": _pairs(self.open_loop_eigenvalues),
            "closed_loop_eigenvalues": _pairs(self.closed_loop_eigenvalues),
            "closed_loop_eigenvalues_rotated_basis": _pairs(self.closed_loop_eigenvalues_rotated),
            "observer_gain": self.L.tolist(),
            "error_norm": {"t": self.t.tolist(), "norm": self.error_norm.tolist()},
            "error_norm_discrete_observer": self.error_norm_discrete.tolist(),
            "error_norm_rotated_basis": self.error_norm_rotated.tolist(),
            "basis": self.basis,
            "assumptions": ASSUMPTIONS,
        }


def sorted_eigenvalues(matrix: np.ndarray) -> np.ndarray:
    """Eigenvalues sorted by real part (rounded to 1e-9), then imaginary part.

    The rounding makes the order of eigenvalues with equal real parts (the X has four
    pairs at -0.4) follow their imaginary parts, not round-off that changes with the BLAS
    kernel.
    """
    values = np.linalg.eigvals(matrix)
    return values[np.lexsort((values.imag, np.round(values.real, 9)))]


def _pairs(values: np.ndarray) -> list[list[float]]:
    return [[float(v.real), float(v.imag)] for v in values]


def paper_measurement(model: TensegrityModel) -> tuple[np.ndarray, np.ndarray]:
    """C1, C2 (6, 12) of eq. (25)-(26): only delta_12 is measured."""
    rows, cols = model.D.shape[0] // 2, model.D.shape[0]
    C1 = np.zeros((rows, cols))
    C1[:2, :2] = np.eye(2)
    return C1, np.zeros((rows, cols))


def run_paper_study(
    t_final: float = 20.0, dt: float = 0.01, seed: int = 0, basis: Basis = "canonical"
) -> PaperStudy:
    """Reproduce Fig. 2: error norm |e(t)| on a grid of ``dt`` s up to ``t_final`` s.

    ``basis`` chooses N (:class:`TensegrityModel`): the curve depends on it, the
    eigenvalues do not.
    """
    if not (np.isfinite(dt) and np.isfinite(t_final) and 0 < dt < t_final):
        raise ValueError(f"need 0 < dt < t_final (s), got dt={dt!r}, t_final={t_final!r}")
    structure = load_structure("x-paper")
    model = TensegrityModel(
        structure, pairs="all", ordering="node-major", damping="vector", basis=basis
    )
    lin = model.linearize(structure.nodes)
    C = model.output_matrix(*paper_measurement(model))
    n, p = lin.A.shape[0], C.shape[0]
    Q, R = 100.0 * np.eye(n), 2.0 * np.eye(p)
    L, P = observer_gain(lin.A, C, Q, R)
    t = np.arange(int(round(t_final / dt)) + 1) * dt
    e0 = np.full(n, 0.03)
    step = scipy.linalg.expm((lin.A - L @ C) * dt)
    error = np.empty((len(t), n))
    error[0] = e0
    for k in range(1, len(t)):
        error[k] = step @ error[k - 1]

    # the same through the discrete (ZOH) observer of the estimators package
    plant = LinearSystem(A=lin.A, B=lin.B, C=C, c=lin.c)
    observer = Luenberger(plant, Q=Q, R=R, dt=dt, L=L, x0=lin.x0 + e0)
    plant_step, _, plant_offset = zoh(lin.A, lin.B, lin.c, dt)
    x = lin.x0.copy()
    discrete = [np.linalg.norm(e0)]
    for _ in range(1, len(t)):
        observer.update(C @ x)
        observer.predict(np.zeros(lin.B.shape[1]))
        x = plant_step @ x + plant_offset
        discrete.append(np.linalg.norm(observer.x - x))

    # another orthonormal basis of col(D): N Theta
    rotation = np.linalg.qr(np.random.default_rng(seed).standard_normal((n // 2, n // 2)))[0]
    T = scipy.linalg.block_diag(rotation, rotation)  # x' = T^T x
    A_rot, C_rot = T.T @ lin.A @ T, C @ T
    L_rot, _ = observer_gain(A_rot, C_rot, Q, R)
    step_rot = scipy.linalg.expm((A_rot - L_rot @ C_rot) * dt)
    rotated = [np.linalg.norm(e0)]
    e = e0.copy()
    for _ in range(1, len(t)):
        e = step_rot @ e
        rotated.append(np.linalg.norm(e))

    return PaperStudy(
        A=lin.A,
        C=C,
        L=L,
        P=P,
        t=t,
        error_norm=np.linalg.norm(error, axis=1),
        error_norm_discrete=np.array(discrete),
        error_norm_rotated=np.array(rotated),
        open_loop_eigenvalues=sorted_eigenvalues(lin.A),
        closed_loop_eigenvalues=sorted_eigenvalues(lin.A - L @ C),
        closed_loop_eigenvalues_rotated=sorted_eigenvalues(A_rot - L_rot @ C_rot),
        basis=basis,
    )


def write_paper_outputs(study: PaperStudy, out_dir: Path, json_path: Path | None = None) -> dict:
    """Write fig2.png, fig2.csv and the JSON file, each atomically; returns the paths."""
    json_path = json_path or out_dir / "paper.json"
    outputs.write_json(json_path, study.to_json())
    table = io.StringIO(newline="")
    writer = csv.writer(table)
    writer.writerow(["t", "error_norm", "error_norm_discrete_observer", "error_norm_rotated"])
    for row in zip(
        study.t, study.error_norm, study.error_norm_discrete, study.error_norm_rotated, strict=True
    ):
        writer.writerow([f"{v:.10g}" for v in row])
    outputs.write_text(out_dir / "fig2.csv", table.getvalue())
    from matplotlib.figure import Figure  # here: matplotlib loads in ~0.3 s

    fig = Figure(figsize=(6, 3.6))  # no pyplot: the caller's backend is left alone
    ax = fig.subplots()
    label = "canonical N" if study.basis == "canonical" else "N = orth(D)"
    ax.plot(study.t, study.error_norm, label=f"|e(t)|, {label}")
    ax.plot(study.t, study.error_norm_discrete, "--", label="discrete ZOH observer")
    ax.plot(study.t, study.error_norm_rotated, ":", label="|e(t)|, N rotated")
    ax.set_xlabel("t, s")
    ax.set_ylabel("state estimation error norm")
    ax.set_title("X tensegrity, Luenberger observer (paper Fig. 2)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    with outputs.atomic_path(out_dir / "fig2.png") as temporary:
        fig.savefig(temporary, dpi=120, format="png")
    return {"png": out_dir / "fig2.png", "csv": out_dir / "fig2.csv", "json": json_path}


def run(args) -> int:
    """``tenseg paper``: run the study, write the outputs, print a summary."""
    try:  # checked before the study runs
        out_dir = outputs.check_output_folder(args.out, "--out")
        json_path = outputs.check_output_file(args.json, "--json") if args.json else None
    except outputs.OutputPathError as exc:
        print(f"tenseg paper: error: {exc}", file=sys.stderr)
        return 2
    study = run_paper_study(t_final=args.t_final, dt=args.dt, basis=args.basis)
    paths = write_paper_outputs(study, out_dir, json_path)
    print(f"Paper Section VI (X tensegrity, Luenberger observer, basis {study.basis})")
    print(f"  open-loop eigenvalues: max real part {study.open_loop_eigenvalues.real.max():+.4f}")
    print(
        "  closed-loop eigenvalues (A - L C): max real part "
        f"{study.closed_loop_eigenvalues.real.max():+.4f}"
    )
    print(
        f"  |e(0)| = {study.error_norm[0]:.4f}, |e({study.t[-1]:g} s)| = {study.error_norm[-1]:.3e}"
    )
    for kind, path in paths.items():
        print(f"  wrote {kind}: {path}")
    return 0
