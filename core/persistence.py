"""Saving and loading fitted models: npz arrays plus JSON metadata, never pickle.

File layout (schema ``mixip-model`` version 1): an uncompressed ``.npz`` archive holding
``__mixip__`` (the UTF-8 JSON metadata as a uint8 array), ``weights`` (training weights),
``residual_var``, ``mixture_weights``, ``mixture_means`` and ``mixture_covariances``.
Loading uses ``numpy.load(allow_pickle=False)``.
"""

from __future__ import annotations

import io
import json
import os
import tempfile
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .agents import Agent
from .errors import ModelFileError
from .interfaces import WeightMixture

if TYPE_CHECKING:
    from .model import InteractionPrimitives

__all__ = ["save_model", "load_model", "SCHEMA", "SCHEMA_VERSION"]

SCHEMA = "mixip-model"
SCHEMA_VERSION = 1
_META = "__mixip__"
_ARRAYS = ("weights", "residual_var", "mixture_weights", "mixture_means",
           "mixture_covariances")


def _is_model_file(path: Path) -> bool:
    try:
        with zipfile.ZipFile(path) as zf:
            return f"{_META}.npy" in zf.namelist()
    except (zipfile.BadZipFile, OSError):
        return False


def save_model(model: InteractionPrimitives, path: str | Path, *,
               overwrite: bool = False) -> None:
    """Write a fitted model to ``path``.

    Parameters
    ----------
    model : InteractionPrimitives
        A fitted model whose backends are registered by name.
    path : str or Path
        Destination, written as given (no suffix is added).
    overwrite : bool
        Replace an existing mixip model file. A file that is not a mixip model is never
        replaced.

    Raises
    ------
    FileExistsError
        When ``path`` exists and ``overwrite`` is false, or it is not a mixip model file.
    ValueError
        When a backend was given as an unregistered object (it could not be rebuilt).
    """
    model._check_fitted("save")
    path = Path(path)
    if path.exists():
        if path.is_dir():
            raise FileExistsError(f"'{path}' is a folder; give a file name to save the model")
        if not _is_model_file(path):
            raise FileExistsError(f"refusing to overwrite '{path}': it is not a mixip model "
                                  f"file")
        if not overwrite:
            raise FileExistsError(f"'{path}' already exists; pass overwrite=True to replace it")
    backends = {}
    for kind, (name, obj) in model.backends_.items():
        if not name:
            raise ValueError(f"cannot save a model whose {kind} is an unregistered object "
                             f"({type(obj).__name__}); register it through a plugin")
        backends[kind] = {"name": name, "params": obj.params()}
    meta = {
        "schema": SCHEMA,
        "version": SCHEMA_VERSION,
        "agents": [[a.name, a.dofs] for a in model.agents_],
        "observed": model.observed,
        "backends": backends,
        "observation_noise": model.observation_noise,
        "observation_noise_": model.observation_noise_,
        "ridge": model.ridge,
        "prediction": model.prediction,
        "n_basis": model.n_basis,
    }
    arrays = {
        _META: np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8),
        "weights": model.weights_, "residual_var": model.residual_var_,
        "mixture_weights": model.mixture_.weights, "mixture_means": model.mixture_.means,
        "mixture_covariances": model.mixture_.covariances,
    }
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    folder = path.parent if str(path.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=folder)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(buf.getvalue())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _read(path: Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    if not path.exists():
        raise FileNotFoundError(f"model file '{path}' does not exist")
    try:
        with np.load(path, allow_pickle=False) as data:
            names = set(data.files)
            if _META not in names:
                raise ModelFileError(f"'{path}' is not a mixip model file (no mixip metadata)")
            arrays = {n: data[n] for n in names}
    except ModelFileError:
        raise
    except (zipfile.BadZipFile, EOFError) as exc:
        raise ModelFileError(f"'{path}' is truncated or corrupted ({exc})") from exc
    except ValueError as exc:
        raise ModelFileError(f"'{path}' is not a mixip model file ({exc})") from exc
    except OSError as exc:
        raise ModelFileError(f"'{path}' cannot be read as a mixip model ({exc})") from exc
    try:
        meta = json.loads(arrays.pop(_META).tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelFileError(f"'{path}' has corrupted metadata ({exc})") from exc
    if not isinstance(meta, dict) or meta.get("schema") != SCHEMA:
        raise ModelFileError(f"'{path}' is not a mixip model file (schema "
                             f"{meta.get('schema') if isinstance(meta, dict) else None!r})")
    if not isinstance(meta.get("version"), int) or meta["version"] > SCHEMA_VERSION:
        raise ModelFileError(f"'{path}' was written by a newer mixip (schema version "
                             f"{meta.get('version')}); this mixip reads version "
                             f"{SCHEMA_VERSION}")
    missing = [n for n in _ARRAYS if n not in arrays]
    if missing:
        raise ModelFileError(f"'{path}' is corrupted: missing arrays {missing}")
    return meta, arrays


def load_model(path: str | Path) -> InteractionPrimitives:
    """Load a model written by :meth:`InteractionPrimitives.save`.

    Raises
    ------
    FileNotFoundError
        When ``path`` does not exist.
    ModelFileError
        When the file is truncated, corrupted, not a mixip model, or from a newer schema.
    """
    from .model import InteractionPrimitives
    from .registry import default_registries

    path = Path(path)
    meta, arrays = _read(path)
    try:
        agents = tuple(Agent(str(n), int(d)) for n, d in meta["agents"])
        backends = meta["backends"]
        regs = default_registries()
        built = {kind: (spec["name"], getattr(regs, kind).create(spec["name"],
                                                                 **spec["params"]))
                 for kind, spec in backends.items()}
        model = InteractionPrimitives(
            observed=meta["observed"], basis=backends["basis"]["name"],
            n_basis=int(meta["n_basis"]), mixture=backends["mixture"]["name"],
            phase=backends["phase"]["name"], strategy=backends["strategy"]["name"],
            observation_noise=meta["observation_noise"], ridge=float(meta["ridge"]),
            prediction=meta["prediction"],
            basis_params=backends["basis"]["params"],
            mixture_params=backends["mixture"]["params"],
            phase_params=backends["phase"]["params"],
            strategy_params=backends["strategy"]["params"])
        mixture = WeightMixture(arrays["mixture_weights"], arrays["mixture_means"],
                                arrays["mixture_covariances"])
        n_weights = sum(a.dofs for a in agents) * built["basis"][1].n_basis
        for name in ("weights", "mixture_means"):
            if arrays[name].ndim != 2 or arrays[name].shape[1] != n_weights:
                raise ModelFileError(f"'{path}' is corrupted: array {name!r} has shape "
                                     f"{arrays[name].shape}, expected (*, {n_weights})")
        links = built["strategy"][1].plan(tuple(a.name for a in agents), meta["observed"])
        model._set_fitted(agents, built, links, arrays["weights"], arrays["residual_var"],
                          mixture)
    except ModelFileError:
        raise
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelFileError(f"'{path}' is corrupted: {type(exc).__name__}: {exc}") from exc
    if meta.get("observation_noise") is None:
        model.observation_noise_ = float(meta["observation_noise_"])
    return model
