"""Consistency under the unobservable rigid rotation (issue 14): the shape ANEES of an
estimator in a shape env with its default sensor (cable lengths), as a user sees it.

    python benchmarks/shape_consistency.py --env TensegGym/X-v0 --estimator quotient-ekf
        [--episodes 20] [--steps 250] [--seed0 0] [--diagnose] [--modes]
        [--sensor NAME] [--reset-noise M] [--contact-anchors] [--contact-flags]
        [--oracle-flags] [--feet] [--touching] [--residuals] [--noise-samples M]
        [--members-q | --ground-q]

``gym.make(env, estimator=...)``, seeded resets seed0..seed0+episodes-1, zero action; per
step the shape NEES of ``info["estimate"]`` against ``info["state"]``
(``tenseg_gym.sensing.shape_nees``: every node-pair distance and rate, dof the rank of the
mapped covariance) and the world NEES e^T P^-1 e; ANEES per step over the episodes, its
95 % band (``estimators.anees_band``) and the fraction of steps inside it, too high and
too low. Target (issue 14): shape ANEES inside its band at >= 80 % of steps.
``--sensor`` and ``--reset-noise`` (the env's ``reset_noise_scale``, m) change the env,
``--contact-anchors`` runs the filter with the contact anchors as states (the estimator
option ``contact_anchors=True``, ground envs). A filter that fails (a ValueError from its
covariance checks) leaves the rest of its episode out: the ANEES of a step is then over
the filters still running, against the band of that many (printed when any failed).
``--contact-flags`` (ground envs) also counts how often the physics' stuck/slip flags
change per episode (``env.unwrapped.contact_state``) and, with ``--contact-anchors``, at
what fraction of steps the filter's held flags differ from the truth's.
``--oracle-flags`` (an anchored filter: ``--contact-anchors`` or ``NAME+anchors``)
replaces the filter's own flags (advanced along its mean) by the truth's: after a reset,
and at each predict, which starts from the truth's flags at the step's start and leaves
the truth's at its end. It separates the stick/slip mode
from the rest of the filter: if the ANEES barely moves, the flags are not what breaks it
(with ``--contact-flags`` its "flags differed" line is then 0 % by construction).
``--noise-samples M`` and ``--members-q`` (an anchored filter, as above) set the anchored
filter's ``noise_samples`` (its predict's mean over M noise sequences; default its own)
and ``ground_noise=False`` (the members-only Q; ``--ground-q``: True, the ground's springs
in Q, the EKF's default, not the UKF's): ``--noise-samples 0 --members-q`` is the anchored
EKF as it was before both (README, "Sensors and consistency").
``--feet`` (ground envs) follows the spread of the feet, the nodes touching the ground
in the resting pose: g = the mean distance between every two of them (m). Per block of
10 steps it prints the truth's g minus the resting one (the reset noise in it has zero
mean), the estimate's g minus the truth's (both means over the episodes, mm), and the
mean of (error / the filter's sigma of g)^2 (a NEES of one dof, 1 when consistent;
sigma^2 = w^T J P J^T w with J the shape map's Jacobian and w the averaging weights): a
drift of the feet that the filter's f does not predict shows as a growing error and a
NEES above 1.
``--touching`` (ground envs) checks the filter's contact mode where it has had 20 steps
to settle: over steps 21 on, of the nodes the truth has on the ground (penetration > 0),
the share the estimate puts more than 1 mm above it and the mean distance of the
estimate's node from the ground plane (|penetration|, mm): a filter whose feet hover
while the truth's rest has its contact forces, and so its dynamics, wrong there.
``--residuals`` checks the update against its own linearisation: after each step, the
largest whitened residual of the readings the filter used at its posterior mean,
max_i |y_i - h_i(x+)| / sqrt(R_ii) (h of the filter's own system: the anchored one for
an anchored filter); the median over the episodes, averaged per block of 10 steps.
Where h is linear over the update's move these are of the order of the innovations'
(a few); far above that, the update has moved the mean to where h is not what its
linearisation said (a contact switch crossed, a cable gone slack).

``--diagnose`` (a filter on the slice, ``quotient-ekf``) separates the filter from the
metric. Every 5th step it draws ``--draws`` states from the filter's own Gaussian on the
slice, N(x_hat, Pi P Pi^T) with Pi = I - N A from ``system.canonical`` (the orientation
removed: the metric does not see it), and scores x_hat against them with the same
``shape_nees``: the ANEES a filter would have whose posterior in x is exactly Gaussian with
the covariance it reports. ``shape_nees`` maps P to the shape to first order, so where P
is wide along directions in which the shape map is curved, that "own-Gaussian" ANEES is
above the band although the filter is right by construction. It also prints the fraction
of (episode, step) pairs at which a cable of the truth is slack. The means are printed in
blocks of 10 steps.

``--modes`` prints, and runs nothing else, the non-rigid modes of the linearised step at
the equilibrium (eigenvalues of F): frequency (Hz), decay rate (1/s) and |H v| of the unit
eigenvector (how much the sensor sees it); the rigid modes (|rate| <= 1e-3 1/s) left out.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import tenseg_gym  # noqa: F401  (registers the envs)
from estimators import anees_band
from tenseg_gym.physics.model import TensegrityModel
from tenseg_gym.sensing import node_pairs, shape_map, shape_nees
from tenseg_gym.sensing.anchors import AnchoredFilter


def _wrapper_of(env: gym.Env):
    """The env's ``EstimatorWrapper`` (the outermost wrapper with an ``estimator``)."""
    wrapper = env
    while not hasattr(wrapper, "estimator"):
        wrapper = wrapper.env
    return wrapper


def _estimator_of(env: gym.Env):
    """The estimator of the env's ``EstimatorWrapper``."""
    return _wrapper_of(env).estimator


def _own_gaussian_nees(system, x_hat, P, rng, draws):
    """Mean shape NEES of x_hat (dim_x,) against ``draws`` states from N(x_hat, Pi P Pi^T)."""
    _, N, A = system.canonical(x_hat)
    Pi = np.eye(x_hat.size) - N @ A
    w, V = np.linalg.eigh(Pi @ P @ Pi.T)
    root = V * np.sqrt(np.clip(w, 0.0, None))
    samples = x_hat + rng.standard_normal((draws, x_hat.size)) @ root.T
    return float(np.mean([shape_nees(system, x_hat, P, x)[0] for x in samples]))


def _print_modes(env_id: str) -> None:
    """The non-rigid modes of F at the equilibrium of ``env_id`` (module docstring)."""
    view = gym.make(env_id).unwrapped.control_view()
    system = view.system
    F = system.F(view.x_eq, np.zeros(system.dim_u))
    H = system.H(view.x_eq)
    eig, vectors = np.linalg.eig(F)
    rate = np.log(eig.astype(complex)) / system.dt
    seen = np.linalg.norm(H @ (vectors / np.linalg.norm(vectors, axis=0)), axis=0)
    rows = sorted(
        {(round(abs(r.imag) / (2 * np.pi), 3), round(-r.real, 3), float(f"{o:.3g}")) for r, o in
         zip(rate, seen, strict=True) if abs(r) > 1e-3}
    )  # fmt: skip
    print(f"{env_id}: non-rigid modes of F at the equilibrium (conjugate pairs once)")
    for freq, decay, observed in rows:
        print(f"  {freq:8.3f} Hz  decay {decay:8.3f} 1/s  |H v| {observed:.3g}")


def _oracle_flags(env: gym.Env, estimator: AnchoredFilter) -> None:
    """Make the anchored ``estimator`` of ``env`` run on the truth's stuck flags
    (``--oracle-flags``; install before the first reset). The wrapper resets and steps the
    env before it resets or predicts the filter, so at each of those calls the env's
    contact state holds the truth's flags: after a reset they replace the filter's own
    (set from its prior mean); a predict starts from the flags it holds (the truth's at
    the step's start) and leaves the truth's at the step's end for the update."""
    unwrapped, plant, inner = env.unwrapped, estimator.plant, estimator.inner
    reset = estimator._reset

    def reset_to_truth(x0: np.ndarray, P0: np.ndarray) -> None:
        reset(x0, P0)
        plant.contact_flags = unwrapped.contact_state[:, -1]

    def predict(u: np.ndarray) -> None:
        inner.predict(u)
        plant.contact_flags = unwrapped.contact_state[:, -1]

    estimator._reset = reset_to_truth
    estimator._predict = predict


def _feet_weights(r_rest: np.ndarray, model: TensegrityModel) -> np.ndarray:
    """(2 P,) the weights w of g = w . s (s the shape map: the P pair distances, then
    their rates): the mean distance (m) between every two nodes touching the ground at
    r_rest (n, dim)."""
    feet = np.flatnonzero(model.in_contact(r_rest))
    if feet.size < 2:
        raise ValueError(f"--feet needs two or more nodes on the ground at rest, got {feet}")
    pi, pj = node_pairs(model.n_nodes)  # the shape map's pair order
    among = np.isin(pi, feet) & np.isin(pj, feet)
    w = np.zeros(2 * pi.size)
    w[: pi.size][among] = 1.0 / among.sum()
    return w


def touching_heights(model: TensegrityModel, r: np.ndarray, r_hat: np.ndarray) -> np.ndarray:
    """(t,) m: the height above the ground (minus the penetration, as the physics reads
    it) that the estimate r_hat (n, dim) gives each node the truth r (n, dim) has on the
    ground (``--touching``), in node order; (0,) when none touches."""
    return -model.penetration(r_hat)[model.in_contact(r)]


def posterior_residual(env: gym.Env, observation: np.ndarray, info: dict) -> float:
    """max_i |y_i - h_i(x+)| / sqrt(R_ii) over the readings the env's filter used in its
    last update (``est.rows``: finite and within its ``measurement_bound``;
    ``--residuals``), h and R its own system's, x+ its posterior mean (an anchored
    filter's: with the anchors); NaN when it used none."""
    wrapper = _wrapper_of(env)
    estimator = wrapper.estimator
    plant = getattr(estimator, "plant", wrapper.system)
    inner = getattr(estimator, "inner", estimator)
    if estimator.rows is None:  # no update ran (every reading dropped)
        return float("nan")
    used = estimator.rows  # the readings it used: finite and within measurement_bound
    y = wrapper._reading(observation, info)
    error = (y - plant.h(inner.x_post))[used] / np.sqrt(np.diag(plant.R)[used])
    return float(np.abs(error).max())


def _summary(values: np.ndarray, running: np.ndarray, dof: int):
    """(ANEES per step (T,) over the filters still running (NaN where none), and the
    fractions of steps inside, above and below the band of that many): values (M, T),
    NaN after a filter failed; a step with no filter running counts as outside."""
    with np.errstate(invalid="ignore"):
        a = np.nansum(values, axis=0) / np.where(running > 0, running, np.nan)
    inside = above = below = 0
    for k, count in enumerate(running):
        if count == 0:
            continue
        lo, hi = anees_band(dof, int(count))
        inside += lo <= a[k] <= hi
        above += a[k] > hi
        below += a[k] < lo
    return a, inside / a.size, above / a.size, below / a.size


def _blocks(values: np.ndarray) -> str:
    """Means of ``values`` (T,) over blocks of 10 steps, NaN ignored."""
    return " ".join(f"{np.nanmean(values[k : k + 10]):.1f}" for k in range(0, values.size, 10))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="TensegGym/X-v0", help="a registered env id")
    parser.add_argument("--estimator", default="quotient-ekf", help="the env's estimator= name")
    parser.add_argument("--episodes", type=int, default=20, help="seeded episodes")
    parser.add_argument("--steps", type=int, default=250, help="steps an episode")
    parser.add_argument("--seed0", type=int, default=0, help="the first episode's seed")
    parser.add_argument(
        "--diagnose", action="store_true", help="the filter's own-Gaussian ANEES (quotient-ekf)"
    )
    parser.add_argument("--draws", type=int, default=20, help="draws per --diagnose check")
    parser.add_argument("--modes", action="store_true", help="print the linear modes only")
    parser.add_argument("--sensor", default=None, help="the env's sensor (default its own)")
    parser.add_argument("--reset-noise", type=float, default=None, help="reset_noise_scale, m")
    parser.add_argument(
        "--contact-anchors", action="store_true", help="the anchored filter (ground envs)"
    )
    parser.add_argument(
        "--contact-flags", action="store_true", help="count the stuck/slip flags' changes"
    )
    parser.add_argument(
        "--oracle-flags", action="store_true", help="the truth's flags in an anchored filter"
    )
    parser.add_argument("--feet", action="store_true", help="the feet's spread and its 1-dof NEES")
    parser.add_argument(
        "--touching", action="store_true", help="how often the truth's feet hover in the estimate"
    )
    parser.add_argument(
        "--residuals", action="store_true", help="the readings' whitened residuals at x+"
    )
    parser.add_argument(
        "--noise-samples", type=int, default=None, help="an anchored filter's noise_samples"
    )
    parser.add_argument(
        "--members-q", action="store_true", help="ground_noise=False (members-only Q)"
    )
    parser.add_argument(
        "--ground-q", action="store_true", help="ground_noise=True (the ground's Q)"
    )
    args = parser.parse_args()
    if args.modes:
        _print_modes(args.env)
        return
    if args.episodes < 1 or args.steps < 1 or args.draws < 1:
        parser.error("--episodes, --steps and --draws must be >= 1")
    if args.touching and args.steps <= 20:
        parser.error("--touching reads steps 21 on: it needs --steps > 20")
    options = {}
    if args.sensor is not None:
        options["sensor"] = args.sensor
    if args.reset_noise is not None:
        options["reset_noise_scale"] = args.reset_noise
    estimator_options: dict = {"contact_anchors": True} if args.contact_anchors else {}
    if args.noise_samples is not None:
        estimator_options["noise_samples"] = args.noise_samples
    if args.members_q and args.ground_q:
        parser.error("--members-q and --ground-q exclude each other")
    if args.members_q or args.ground_q:
        estimator_options["ground_noise"] = args.ground_q
    anchored = args.contact_anchors or args.estimator.endswith("+anchors")
    if "noise_samples" in estimator_options or "ground_noise" in estimator_options:
        if not anchored:
            parser.error("--noise-samples, --members-q and --ground-q need an anchored filter")
    if estimator_options:
        options["estimator_options"] = estimator_options
    shape = np.full((args.episodes, args.steps), np.nan)
    world = np.full_like(shape, np.nan)
    failed = 0
    flag_changes = np.zeros(args.episodes, dtype=int)
    flag_mismatch: list[float] = []
    own = np.full_like(shape, np.nan)
    feet = np.full((3, args.episodes, args.steps), np.nan)  # drift, error, NEES of g
    slack = np.zeros_like(shape, dtype=bool)
    touching: list[np.ndarray] = []  # the estimate's heights of the truth's touching nodes
    residuals = np.full_like(shape, np.nan)  # the largest whitened residual at x+
    rng = np.random.default_rng(12345)
    dof = 0
    for episode in range(args.episodes):
        env = gym.make(args.env, estimator=args.estimator, **options)
        system = env.unwrapped.control_view().system
        model = system.model
        estimator = _estimator_of(env)
        if args.diagnose and not hasattr(
            getattr(estimator, "inner", estimator), "orbit_covariance"
        ):
            parser.error("--diagnose needs a filter on the slice (quotient-ekf)")
        cables = model.one_sided
        if args.oracle_flags:
            if not isinstance(estimator, AnchoredFilter):
                parser.error(
                    "--oracle-flags needs an anchored filter (a ground env with "
                    "--contact-anchors, or --estimator NAME+anchors)"
                )
            _oracle_flags(env, estimator)
        _, info = env.reset(seed=args.seed0 + episode)
        action = np.zeros(env.action_space.shape)
        watch = args.contact_flags and env.unwrapped.contact_state is not None
        flags = env.unwrapped.contact_state[:, -1] if watch else None
        if args.touching and model.ground is None:
            parser.error("--touching needs a ground env")
        if args.feet:
            if model.ground is None:
                parser.error("--feet needs a ground env")
            r_rest, _ = system.positions(system.reference_state)
            w = _feet_weights(r_rest, model)
            g_rest = w @ shape_map(system, system.reference_state, jacobian=False)[0]
        for k in range(args.steps):
            try:
                observation, _, _, _, info = env.step(action)
            except ValueError as exc:
                failed += 1
                print(f"episode {episode}: the filter failed at step {k + 1}: {exc}")
                break
            x_hat, P, x = info["estimate"], info["covariance"], info["state"]
            if watch:
                now = env.unwrapped.contact_state[:, -1]
                flag_changes[episode] += int(np.sum(now != flags))
                flags = now
                plant = getattr(_estimator_of(env), "plant", None)  # an anchored filter's
                if plant is not None:
                    flag_mismatch.append(float(np.any(plant.contact_flags != now)))
            shape[episode, k], dof = shape_nees(system, x_hat, P, x)
            if args.feet:
                s_hat, J = shape_map(system, x_hat)
                g_true = w @ shape_map(system, x, jacobian=False)[0]
                error = w @ s_hat - g_true
                wJ = w @ J
                feet[:, episode, k] = g_true - g_rest, error, error**2 / (wJ @ P @ wJ)
            if args.touching and k >= 20:
                r_true, _ = system.positions(x)
                r_hat, _ = system.positions(x_hat)
                touching.append(touching_heights(model, r_true, r_hat))
            if args.residuals:
                residuals[episode, k] = posterior_residual(env, observation, info)
            e = x_hat - x
            world[episode, k] = e @ np.linalg.solve(P, e)
            if args.diagnose:
                r, _ = system.positions(x)
                length = np.linalg.norm(r[model.pj] - r[model.pi], axis=1)
                slack[episode, k] = bool(np.any(length[cables] < model.rest_length[cables]))
                if k % 5 == 0:
                    own[episode, k] = _own_gaussian_nees(system, x_hat, P, rng, args.draws)
    first, last = args.seed0, args.seed0 + args.episodes - 1
    if failed:
        print(f"{failed} of {args.episodes} filters failed (left out from their failure on)")
    running = np.sum(~np.isnan(shape), axis=0)  # filters still running at each step
    for name, values, n in (("shape", shape, dof), ("world", world, system.dim_x)):
        a, inside, above, below = _summary(values, running, n)
        lo, hi = anees_band(n, args.episodes)
        print(
            f"{args.env} {args.estimator} {name}: dof {n}, ANEES step 1 {a[0]:.3g}, median "
            f"{np.nanmedian(a):.3g}, last {a[-1]:.3g}; band {lo:.2f}-{hi:.2f}; inside at "
            f"{inside:.0%} of {args.steps} steps (above {above:.0%}, below "
            f"{below:.0%}; {args.episodes} episodes, seeds {first}-{last})"
        )
    if failed:
        print(
            f"(ANEES over the filters still running, {running.min()}-{running.max()} of "
            f"{args.episodes}, each step against the band of that many)"
        )
    print(f"shape ANEES per 10 steps:        {_blocks(_summary(shape, running, dof)[0])}")
    if args.contact_flags:
        print(
            f"the physics' stuck/slip flags changed {flag_changes.mean():.0f} times an episode "
            f"({flag_changes.min()}-{flag_changes.max()}) in {args.steps} steps"
        )
        if flag_mismatch:
            share = np.mean(flag_mismatch)
            print(f"the filter's flags differed from the truth's at {share:.0%} of steps")
    if args.feet:
        drift, error, nees = (1e3 * feet[0], 1e3 * feet[1], feet[2])
        print(f"feet: truth's spread - resting, mm:  {_blocks(np.nanmean(drift, axis=0))}")
        print(f"feet: estimate - truth, mm:          {_blocks(np.nanmean(error, axis=0))}")
        print(f"feet: NEES of the spread (dof 1):    {_blocks(np.nanmean(nees, axis=0))}")
    if args.touching:
        heights = np.concatenate(touching) if touching else np.zeros(0)
        if heights.size:
            print(
                f"steps 21-{args.steps}: of the truth's {heights.size} touching node-steps the "
                f"estimate puts {np.mean(heights > 1e-3):.1%} more than 1 mm above the ground; "
                f"mean |height| {1e3 * np.mean(np.abs(heights)):.2f} mm"
            )
        else:
            print(f"steps 21-{args.steps}: no node of the truth touched the ground")
    if args.residuals:
        with np.errstate(all="ignore"):
            median = np.nanmedian(residuals, axis=0)
        print(f"largest whitened residual at x+, median per 10 steps: {_blocks(median)}")
    if args.diagnose:
        print(f"own-Gaussian ANEES per 10 steps: {_blocks(own.mean(axis=0))}")
        print(f"a cable of the truth slack at {slack.mean():.1%} of episode steps")


if __name__ == "__main__":
    main()
