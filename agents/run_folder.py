"""A training run folder: what ``tenseg train`` writes, and how ``tenseg eval`` reads it
without running any code from it.

Files: ``config.json`` (the run's settings and hyperparameters, JSON),
``normalization.json`` (VecNormalize's observation statistics, JSON), ``model.zip``
(stable-baselines3's archive) and ``monitor/`` (SB3 Monitor CSVs).

The trust model. Reading a folder never unpickles: the model is rebuilt from
``config.json`` and only the *weights* are taken from ``model.zip``
(``set_parameters``, which reads the ``.pth`` tensors with ``torch.load(...,
weights_only=True)`` and never the archive's pickled ``data`` entries); the
normalisation statistics are plain JSON numbers. So a folder from anyone can be
evaluated safely. Folders of tenseg-gym 0.1 stored the statistics as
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

from tenseg_gym import outputs

MODEL = "model.zip"
CONFIG = "config.json"
NORMALIZATION = "normalization.json"
LEGACY_PICKLE = "vecnormalize.pkl"
MONITOR = "monitor"
#: what ``tenseg train`` writes (``--overwrite`` removes these before a new run)
RUN_FILES = (MODEL, CONFIG, NORMALIZATION, LEGACY_PICKLE)
#: SB3 constructor arguments never taken from a folder's config (they write files or
#: choose the device)
_NOT_FROM_CONFIG = {"tensorboard_log", "verbose", "device", "seed", "_init_setup_model", "env"}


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


def read_config(folder: str | Path) -> dict:
    """config.json of a run folder (JSON only); RunFolderError naming what is wrong."""
    path = Path(folder) / CONFIG
    if not path.is_file():
        raise RunFolderError(f"{folder}: no {CONFIG} (is this a `tenseg train --out` folder?)")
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
    return config


def load_model(folder: str | Path, config: dict, env: Any) -> Any:
    """The trained SB3 model of ``folder`` for ``env``, without unpickling anything.

    The algorithm is rebuilt from ``config`` (its recorded hyperparameters, on ``env``'s
    spaces) and the weights are loaded from model.zip by ``set_parameters``.
    """
    from stable_baselines3 import PPO, SAC  # optional dependency (the rl extra)

    folder = Path(folder)
    path = folder / MODEL
    if not path.is_file():
        raise RunFolderError(f"{folder}: no {MODEL} (is this a `tenseg train --out` folder?)")
    algorithm = {"ppo": PPO, "sac": SAC}[config["algo"]]
    accepted = set(inspect.signature(algorithm.__init__).parameters) - _NOT_FROM_CONFIG
    hp = {k: v for k, v in config["hyperparameters"].items() if k in accepted}
    if config["algo"] == "sac":
        hp["buffer_size"] = 1  # evaluation needs no replay buffer
    try:
        model = algorithm("MlpPolicy", env, device="cpu", verbose=0, **hp)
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
    if (folder / LEGACY_PICKLE).is_file():
        if not trust_pickle:
            raise RunFolderError(
                f"{folder / LEGACY_PICKLE}: this folder stores its normalisation as a pickle "
                "(tenseg-gym 0.1), and loading a pickle runs any code it contains. Pass "
                "--trust-pickle (trust_pickle=True) only if you trust where it came from, or "
                "retrain with this version (normalization.json)."
            )
        with open(folder / LEGACY_PICKLE, "rb") as handle:
            normalizer = pickle.load(handle)  # noqa: S301 - explicitly trusted by the user
        normalizer.training = False
        return normalizer
    if config.get("normalize"):
        raise RunFolderError(
            f"{folder}: config.json says normalize, but {NORMALIZATION} is missing"
        )
    return None
