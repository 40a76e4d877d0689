"""A training run folder: what ``tenseg train`` writes, and how ``tenseg eval`` reads it
without running any code from it.

Files: ``config.json`` (the run's settings and hyperparameters, JSON),
``normalization.json`` (VecNormalize's observation statistics, JSON), ``model.zip``
(stable-baselines3's archive) and ``monitor/`` (SB3 Monitor CSVs).

RL Zoo's run folders (``logs/ppo/TensegGym-X-v0_1``) are read too: the model
``TensegGym-X-v0.zip`` and, in the subfolder ``TensegGym-X-v0/``, ``config.yml`` (the
hyperparameters, with ``env_kwargs``), ``args.yml`` (the command line: algo, env) and,
when it normalised, ``vecnormalize.pkl``. The two YAML files are read as data (their
only non-standard tag, Python's OrderedDict, is built as a plain mapping; any other tag
is refused).

The trust model. Reading a folder never unpickles: the model is rebuilt from
``config.json`` and only the *weights* are taken from ``model.zip``
(``set_parameters``, which reads the ``.pth`` tensors with ``torch.load(...,
weights_only=True)`` and never the archive's pickled ``data`` entries); the
normalisation statistics are plain JSON numbers. So a folder from anyone can be
evaluated safely. Folders of tenseg-gym 0.1 and RL Zoo's folders store the statistics as
``vecnormalize.pkl`` (a pickle, which runs code when loaded): those load only with
``trust_pickle=True`` (``tenseg eval --trust-pickle``), for folders whose origin you trust.
"""

from __future__ import annotations

import inspect
import json
import pickle
import shutil
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from tenseg_gym import outputs

from .action_hold import check_steps, hold_steps_of

MODEL = "model.zip"
CONFIG = "config.json"
NORMALIZATION = "normalization.json"
LEGACY_PICKLE = "vecnormalize.pkl"
MONITOR = "monitor"
#: RL Zoo's files (in the run folder's parameter subfolder)
ZOO_CONFIG, ZOO_ARGS = "config.yml", "args.yml"
#: keys of an RL Zoo entry that are not the algorithm's keyword arguments
ZOO_KEYS = ("n_envs", "n_timesteps", "policy", "normalize", "env_kwargs", "env_wrapper")
#: RL Zoo keys that change the env or the training in ways a rebuilt model cannot follow
ZOO_UNSUPPORTED = ("frame_stack", "callback", "vec_env_wrapper", "monitor_kwargs")
#: what ``tenseg train`` writes (``--overwrite`` removes these before a new run)
RUN_FILES = (MODEL, CONFIG, NORMALIZATION, LEGACY_PICKLE)
#: SB3 constructor arguments never taken from a folder's config (they write files or
#: choose the device)
_NOT_FROM_CONFIG = {"tensorboard_log", "verbose", "device", "seed", "_init_setup_model", "env"}


def observed(observation: str, estimator: str | None) -> str:
    """What the policy of a run sees (config.json's ``observation``): ``"measurement"``
    (raw readings), ``"state"`` (the true state) or ``"estimate"`` (the estimator's)."""
    return "estimate" if estimator is not None else observation


class RunFolderError(ValueError):
    """A run folder that cannot be read; the message names the file and what is wrong."""


@dataclass(frozen=True)
class ObservationNormalizer:
    """VecNormalize's observation normalisation, frozen: clip((obs - mean) /
    sqrt(var + epsilon), -clip_obs, clip_obs) as float32 (the same arithmetic as
    ``VecNormalize.normalize_obs``). mean, var (obs_dim,) in observation units."""

    mean: np.ndarray
    var: np.ndarray
    epsilon: float
    clip_obs: float

    @classmethod
    def from_vec_normalize(cls, venv: Any) -> ObservationNormalizer:
        """The statistics of a trained ``VecNormalize``."""
        rms = venv.obs_rms
        return cls(np.array(rms.mean), np.array(rms.var), float(venv.epsilon), float(venv.clip_obs))

    def to_json(self) -> dict:
        return {
            "mean": self.mean.tolist(),
            "var": self.var.tolist(),
            "epsilon": self.epsilon,
            "clip_obs": self.clip_obs,
        }

    @classmethod
    def from_json(cls, data: Any, source: str) -> ObservationNormalizer:
        """From :meth:`to_json`'s dict; RunFolderError naming ``source`` if malformed."""
        try:
            mean = np.asarray(data["mean"], dtype=np.float64)
            var = np.asarray(data["var"], dtype=np.float64)
            epsilon, clip_obs = float(data["epsilon"]), float(data["clip_obs"])
        except (KeyError, TypeError, ValueError) as exc:
            raise RunFolderError(f"{source}: not normalisation statistics ({exc})") from None
        ok = (
            mean.ndim == 1
            and var.shape == mean.shape
            and np.all(np.isfinite(mean))
            and np.all(np.isfinite(var))
            and np.all(var >= 0)
            and epsilon > 0
            and clip_obs > 0
        )
        if not ok:
            raise RunFolderError(
                f"{source}: mean and var must be finite vectors of one length, var >= 0, "
                "epsilon and clip_obs > 0"
            )
        return cls(mean, var, epsilon, clip_obs)

    def normalize_obs(self, obs: np.ndarray) -> np.ndarray:
        """Normalised observations, float32, same shape as obs (..., obs_dim)."""
        scaled = (obs - self.mean) / np.sqrt(self.var + self.epsilon)
        return np.clip(scaled, -self.clip_obs, self.clip_obs).astype(np.float32)


def clear_run_files(folder: Path) -> None:
    """Remove what an earlier ``tenseg train`` left in ``folder`` (for ``--overwrite``)."""
    for name in RUN_FILES:
        (folder / name).unlink(missing_ok=True)
    shutil.rmtree(folder / MONITOR, ignore_errors=True)


def save_run(
    folder: Path, model: Any, normalizer: ObservationNormalizer | None, config: dict
) -> None:
    """Write model.zip, normalization.json and config.json, each atomically."""
    with outputs.atomic_path(folder / MODEL) as temporary:
        model.save(temporary)
    if normalizer is not None:
        outputs.write_json(folder / NORMALIZATION, normalizer.to_json())
    outputs.write_json(folder / CONFIG, config, indent=2)


class _DataLoader(yaml.SafeLoader):
    """PyYAML's safe loader plus Python's OrderedDict tag (RL Zoo dumps its settings as
    OrderedDicts), built as a plain dict from its list of pairs; nothing is called."""


def _ordered_dict(loader: yaml.SafeLoader, node: yaml.Node) -> dict:
    pairs = loader.construct_sequence(node, deep=True)
    items = pairs[0] if len(pairs) == 1 and isinstance(pairs[0], list) else pairs
    if not all(isinstance(pair, list) and len(pair) == 2 for pair in items):
        raise yaml.constructor.ConstructorError(
            None, None, "an OrderedDict of pairs", node.start_mark
        )
    return {key: value for key, value in items}


_DataLoader.add_constructor(
    "tag:yaml.org,2002:python/object/apply:collections.OrderedDict", _ordered_dict
)


def zoo_parameter_folder(folder: str | Path) -> Path | None:
    """The RL Zoo parameter subfolder of run folder ``folder`` (the one holding
    config.yml and args.yml), or None when ``folder`` is not an RL Zoo run."""
    folder = Path(folder)
    if not folder.is_dir():
        return None
    found = sorted(
        sub for sub in folder.iterdir()
        if sub.is_dir() and (sub / ZOO_CONFIG).is_file() and (sub / ZOO_ARGS).is_file()
    )  # fmt: skip
    return found[0] if len(found) == 1 else None


def read_config(folder: str | Path) -> dict:
    """The settings of a run folder (``tenseg train``'s config.json, or an RL Zoo run's
    config.yml and args.yml), as data only; RunFolderError naming what is wrong."""
    path = Path(folder) / CONFIG
    if not path.is_file():
        params = zoo_parameter_folder(folder)
        if params is not None:
            return _read_zoo_config(Path(folder), params)
        raise RunFolderError(
            f"{folder}: no {CONFIG} (is this a `tenseg train --out` folder?) and no RL Zoo "
            f"parameter folder ({ZOO_CONFIG} and {ZOO_ARGS})"
        )
    try:
        config = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RunFolderError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(config, dict):
        raise RunFolderError(f"{path}: must hold a JSON object")
    required = ("env", "algo", "observation", "hyperparameters")
    missing = [key for key in required if key not in config]
    if missing:
        raise RunFolderError(f"{path}: missing {', '.join(missing)}")
    if config["algo"] not in ("ppo", "sac"):
        raise RunFolderError(f"{path}: algo must be 'ppo' or 'sac', got {config['algo']!r}")
    if not isinstance(config["hyperparameters"], dict):
        raise RunFolderError(f"{path}: hyperparameters must be a JSON object")
    if not isinstance(config.get("env_kwargs", {}), dict):
        raise RunFolderError(f"{path}: env_kwargs must be a JSON object")
    try:
        check_steps(config.get("action_hold", 1))
    except ValueError as exc:
        raise RunFolderError(f"{path}: {exc}") from None
    return config


def _read_yaml(path: Path) -> dict:
    try:
        data = yaml.load(path.read_text(encoding="utf-8"), Loader=_DataLoader)  # noqa: S506
    except (UnicodeDecodeError, yaml.YAMLError) as exc:
        text = " ".join(str(exc).split())[:200]
        raise RunFolderError(f"{path}: not readable as data ({text})") from None
    if not isinstance(data, dict):
        raise RunFolderError(f"{path}: must hold a mapping")
    return data


def _read_zoo_config(folder: Path, params: Path) -> dict:
    """config.json's fields from an RL Zoo run (see the module docstring)."""
    args = _read_yaml(params / ZOO_ARGS)
    entry = _read_yaml(params / ZOO_CONFIG)
    algo, env = args.get("algo"), args.get("env")
    if algo not in ("ppo", "sac"):
        raise RunFolderError(f"{params / ZOO_ARGS}: algo must be 'ppo' or 'sac', got {algo!r}")
    if not isinstance(env, str):
        raise RunFolderError(f"{params / ZOO_ARGS}: env must be an env ID, got {env!r}")
    unsupported = [key for key in ZOO_UNSUPPORTED if entry.get(key)]
    if unsupported:
        raise RunFolderError(f"{params / ZOO_CONFIG}: {', '.join(unsupported)} not supported")
    policy = entry.get("policy", "MlpPolicy")
    for key, value in (
        ("policy_kwargs", entry.get("policy_kwargs")),
        ("normalize", entry.get("normalize")),
    ):
        if isinstance(value, str):
            raise RunFolderError(
                f"{params / ZOO_CONFIG}: {key} is a Python expression ({value!r}); only "
                "mappings are read (evaluating it would run code)"
            )
    try:
        hold = hold_steps_of(entry.get("env_wrapper"))
    except ValueError as exc:
        raise RunFolderError(f"{params / ZOO_CONFIG}: {exc}") from None
    kwargs = args.get("env_kwargs") or entry.get("env_kwargs") or {}
    if not isinstance(kwargs, dict):
        raise RunFolderError(f"{params / ZOO_CONFIG}: env_kwargs must be a mapping")
    estimator = kwargs.get("estimator")
    observation = kwargs.get("observation", "measurement")
    return {
        "layout": "rl-zoo",
        "env": env,
        "env_kwargs": dict(kwargs),
        "observation": observed(observation, estimator),
        "estimator": estimator,
        "frame": kwargs.get("frame", "world"),
        "algo": algo,
        "policy": policy,
        "seed": args.get("seed"),
        "normalize": bool(entry.get("normalize", False)),
        "action_hold": hold,
        "hyperparameters": {k: v for k, v in entry.items() if k not in ZOO_KEYS},
        "model_file": f"{params.name}.zip",
        "normalization_pickle": str(Path(params.name) / LEGACY_PICKLE),
    }


def load_model(folder: str | Path, config: dict, env: Any) -> Any:
    """The trained SB3 model of ``folder`` for ``env``, without unpickling anything.

    The algorithm is rebuilt from ``config`` (its recorded hyperparameters, on ``env``'s
    spaces) and the weights are loaded from model.zip by ``set_parameters``.
    """
    from stable_baselines3 import PPO, SAC  # optional dependency (the rl extra)

    folder = Path(folder)
    path = folder / config.get("model_file", MODEL)
    if not path.is_file():
        raise RunFolderError(f"{folder}: no {path.name} (is this a `tenseg train --out` folder?)")
    policy = config.get("policy", "MlpPolicy")
    if not isinstance(policy, str) or "." in policy:
        raise RunFolderError(f"{folder}: policy must be an SB3 policy name, got {policy!r}")
    algorithm = {"ppo": PPO, "sac": SAC}[config["algo"]]
    accepted = set(inspect.signature(algorithm.__init__).parameters) - _NOT_FROM_CONFIG
    hp = {k: v for k, v in config["hyperparameters"].items() if k in accepted}
    if config["algo"] == "sac":
        hp["buffer_size"] = 1  # evaluation needs no replay buffer
    try:
        model = algorithm(policy, env, device="cpu", verbose=0, **hp)
    except (TypeError, ValueError, AssertionError) as exc:
        raise RunFolderError(
            f"{folder / CONFIG}: hyperparameters do not build a model ({exc})"
        ) from None
    try:
        model.set_parameters(str(path), exact_match=True, device="cpu")
    except (zipfile.BadZipFile, ValueError, KeyError, RuntimeError, EOFError, OSError) as exc:
        text = " ".join(str(exc).split())[:300]
        raise RunFolderError(f"{path}: cannot be loaded as this run's weights ({text})") from None
    return model


def load_normalizer(
    folder: str | Path, config: dict, trust_pickle: bool = False
) -> ObservationNormalizer | Any | None:
    """The observation normaliser of a run (None when it did not normalise).

    normalization.json is read as JSON. An old vecnormalize.pkl is unpickled only with
    ``trust_pickle=True``; otherwise RunFolderError says why and how.
    """
    folder = Path(folder)
    if (folder / NORMALIZATION).is_file():
        path = folder / NORMALIZATION
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise RunFolderError(f"{path}: not valid JSON ({exc})") from None
        return ObservationNormalizer.from_json(data, str(path))
    pickled = folder / config.get("normalization_pickle", LEGACY_PICKLE)
    if pickled.is_file():
        if not trust_pickle:
            origin = "an RL Zoo run" if config.get("layout") == "rl-zoo" else "tenseg-gym 0.1"
            raise RunFolderError(
                f"{pickled}: this folder stores its normalisation as a pickle ({origin}), "
                "and loading a pickle runs any code it contains. Pass --trust-pickle "
                "(trust_pickle=True) only if you trust where it came from, or retrain with "
                "`tenseg train` (normalization.json)."
            )
        with open(pickled, "rb") as handle:
            normalizer = pickle.load(handle)  # noqa: S301 - explicitly trusted by the user
        normalizer.training = False
        return normalizer
    if config.get("normalize"):
        raise RunFolderError(
            f"{folder}: its config says normalize, but {NORMALIZATION} (or {pickled.name}) "
            "is missing"
        )
    return None
