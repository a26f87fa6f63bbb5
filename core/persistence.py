"""Saving and loading fitted models: npz arrays plus JSON metadata, never pickle.

File layout (schema ``mixip-model`` version 1): an uncompressed ``.npz`` archive holding
``__mixip__`` (the UTF-8 JSON metadata as a uint8 array), ``weights`` (training weights),
``residual_var``, ``mixture_weights``, ``mixture_means`` and ``mixture_covariances``
(over all agents' weights); a multi-link model also holds ``link{l}_weights``,
``link{l}_means`` and ``link{l}_covariances`` for each link ``l`` and its plan in the
metadata's ``links``. A mixture with a low-rank form (mixture of PPCA) adds
``mixture_noise`` and ``mixture_factors`` (``link{l}_noise``/``link{l}_factors``), and a
calibrated model ``calibration_phases``, ``calibration_scales`` and (files written since
they exist) ``calibration_noise_scales``; ``lengths`` holds the
training demonstrations' numbers of readings.
The metadata holds the agents, the backends (registered name and full parameters), the
scalar settings, ``observation_noise_``, ``noise_correlation_``, ``noise_white_fraction_``,
``rest_tolerance_`` and (optional)
``constructor_params``: the ``*_params`` and ``random_state`` as given, so a loaded
model's ``get_params()`` equals the saved one's. Loading uses
``numpy.load(allow_pickle=False)`` and checks every array's dtype, shape and finiteness.
"""

from __future__ import annotations

import io
import json
import numbers
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .agents import Agent, check_agents
from .calibration import Calibration, check_calibration
from .errors import ModelFileError, UnknownPluginError
from .gaussian import LowRank
from .interfaces import Link, WeightMixture
from .noise import check_correlation, check_white_fraction
from .validation import check_int, check_positive_float

if TYPE_CHECKING:
    from .model import InteractionPrimitives

__all__ = ["save_model", "load_model", "SCHEMA", "SCHEMA_VERSION"]

SCHEMA = "mixip-model"
SCHEMA_VERSION = 1
_META = "__mixip__"
_ARRAYS = ("weights", "residual_var", "mixture_weights", "mixture_means",
           "mixture_covariances")
_KINDS = ("basis", "mixture", "phase", "strategy")
_ZIP_MAGIC = b"PK\x03\x04"
_NPY_MAGIC = b"\x93NUMPY"


def _is_model_file(path: Path) -> bool:
    import zipfile  # zipfile, zlib and secrets: imported when a file is touched

    try:
        with zipfile.ZipFile(path) as zf:
            return f"{_META}.npy" in zf.namelist()
    except (zipfile.BadZipFile, OSError):
        return False


def _json_default(obj: Any) -> Any:
    """Turn numpy scalars and arrays (legal parameter values) into JSON values."""
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"{type(obj).__name__} {obj!r} is not JSON serialisable")


def _constructor_params(model: InteractionPrimitives,
                        backends: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The ``*_params`` and ``random_state`` as the user gave them (see ``get_params``)."""
    params: dict[str, Any] = {}
    for kind in _KINDS:
        if isinstance(getattr(model, kind), str):
            params[f"{kind}_params"] = getattr(model, f"{kind}_params")
        else:  # an object was given: rebuild it through its registered name and params
            params[f"{kind}_params"] = backends[kind]["params"]
    seed = model.random_state
    is_seed = isinstance(seed, numbers.Integral) and not isinstance(seed, bool)
    params["random_state"] = int(seed) if is_seed else None  # a Generator is not saved
    return params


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
    NotFittedError
        When the model is not fitted.
    FileExistsError
        When ``path`` exists and ``overwrite`` is false, is a folder, or is not a mixip
        model file.
    FileNotFoundError
        When the folder of ``path`` does not exist.
    ValueError
        When a backend was given as an unregistered object (it could not be rebuilt), or
        its parameters cannot be written as JSON.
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
    folder = path.parent
    if not folder.is_dir():
        raise FileNotFoundError(f"cannot save the model to '{path}': folder '{folder}' "
                                f"does not exist")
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
        "noise_correlation": model.noise_correlation,
        "noise_correlation_": model.noise_correlation_,
        "noise_white_fraction": model.noise_white_fraction,
        "noise_white_fraction_": model.noise_white_fraction_,
        "rest_tolerance_": model.rest_tolerance_,
        "supervised_": model.supervised_,
        "ridge": model.ridge,
        "prediction": model.prediction,
        "n_basis": model.n_basis,
        "calibration": model.calibration,
        "constructor_params": _constructor_params(model, backends),
    }
    arrays = {
        "weights": model.weights_, "residual_var": model.residual_var_,
        "mixture_weights": model.mixture_.weights, "mixture_means": model.mixture_.means,
        "mixture_covariances": model.mixture_.covariances,
    }
    _add_low_rank(arrays, "mixture", model.mixture_)
    if model.lengths_ is not None:
        arrays["lengths"] = model.lengths_.astype(np.float64)
    if model.calibration_ is not None:
        arrays["calibration_phases"] = model.calibration_.phases
        arrays["calibration_scales"] = model.calibration_.scales
        if model.calibration_.noise_scales is not None:
            arrays["calibration_noise_scales"] = model.calibration_.noise_scales
    if len(model.links_) > 1:
        meta["links"] = [[link.observed, list(link.controlled)] for link in model.links_]
        for number, mixture in enumerate(model.link_mixtures_):
            arrays.update({f"link{number}_weights": mixture.weights,
                           f"link{number}_means": mixture.means,
                           f"link{number}_covariances": mixture.covariances})
            _add_low_rank(arrays, f"link{number}", mixture)
    try:
        text = json.dumps(meta, default=_json_default, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"cannot save the model: its parameters cannot be written as JSON "
                         f"({exc})") from exc
    arrays[_META] = np.frombuffer(text.encode(), dtype=np.uint8)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    # write next to the destination, then rename: a crash never leaves half a model file.
    # open(..., "xb") (not mkstemp) so the file gets the usual permissions (umask), not 0600
    import secrets

    tmp = folder / f".{path.name}.{secrets.token_hex(6)}.tmp"
    try:
        with open(tmp, "xb") as fh:
            fh.write(buf.getvalue())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _add_low_rank(arrays: dict[str, np.ndarray], prefix: str, mixture: WeightMixture) -> None:
    """Store a mixture's low-rank form as ``{prefix}_noise`` and ``{prefix}_factors``."""
    if mixture.low_rank is not None:
        arrays[f"{prefix}_noise"] = mixture.low_rank.noise
        arrays[f"{prefix}_factors"] = mixture.low_rank.factors


def _mixture(arrays: dict[str, np.ndarray], prefix: str, weights: str, means: str,
             covariances: str) -> WeightMixture:
    """Rebuild a mixture, with its low-rank form when the file holds one."""
    low_rank = None
    if f"{prefix}_noise" in arrays or f"{prefix}_factors" in arrays:
        low_rank = LowRank(arrays[f"{prefix}_noise"], arrays[f"{prefix}_factors"])
    return WeightMixture(arrays[weights], arrays[means], arrays[covariances], low_rank)


def _open_error(path: Path, exc: Exception) -> ModelFileError:
    """The clear error for a file ``numpy.load`` cannot open as an npz archive."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(8)
    except OSError as err:
        return ModelFileError(f"'{path}' cannot be read as a mixip model ({err})")
    if head.startswith(_ZIP_MAGIC):
        return ModelFileError(f"'{path}' is truncated or corrupted (a damaged archive: "
                              f"{exc})")
    if not head:
        return ModelFileError(f"'{path}' is empty (0 bytes), not a mixip model file")
    return ModelFileError(f"'{path}' is not a mixip model file (not an .npz archive)")


def _read(path: Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    if not path.exists():
        raise FileNotFoundError(f"model file '{path}' does not exist")
    if path.is_dir():
        raise ModelFileError(f"'{path}' is a folder, not a mixip model file")
    import zipfile
    import zlib

    damaged = (zipfile.BadZipFile, EOFError, zlib.error, NotImplementedError, RuntimeError)
    try:
        with open(path, "rb") as fh:
            head = fh.read(len(_NPY_MAGIC))
        if head == _NPY_MAGIC:
            raise ModelFileError(f"'{path}' is a single .npy array, not a mixip model file "
                                 f"(an .npz archive)")
        try:
            data = np.load(path, allow_pickle=False)
        except (ValueError, *damaged) as exc:  # not an archive (numpy then tries pickle)
            raise _open_error(path, exc) from exc
        with data:
            if _META not in data.files:
                raise ModelFileError(f"'{path}' is not a mixip model file (no mixip metadata)")
            missing = [n for n in _ARRAYS if n not in data.files]
            if missing:
                raise ModelFileError(f"'{path}' is corrupted: missing arrays {missing}")
            contents = {}
            extra = sorted(n for n in data.files if n.startswith(("link", "calibration_"))
                           or n in ("mixture_noise", "mixture_factors", "lengths"))
            for name in (_META, *_ARRAYS, *extra):
                try:
                    contents[name] = data[name]
                except ValueError as exc:
                    what = ("holds pickled Python objects, which mixip never loads"
                            if "pickle" in str(exc) else f"cannot be read ({exc})")
                    raise ModelFileError(f"'{path}' is corrupted: array {name!r} "
                                         f"{what}") from exc
    except ModelFileError:
        raise
    except damaged as exc:
        raise ModelFileError(f"'{path}' is truncated or corrupted ({exc})") from exc
    except OSError as exc:
        raise ModelFileError(f"'{path}' cannot be read as a mixip model ({exc})") from exc
    raw_meta = contents.pop(_META)
    arrays = contents
    if not isinstance(raw_meta, np.ndarray) or raw_meta.dtype != np.uint8:
        raise ModelFileError(f"'{path}' has corrupted metadata (expected a uint8 array "
                             f"holding JSON)")
    try:
        meta = json.loads(raw_meta.tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelFileError(f"'{path}' has corrupted metadata ({exc})") from exc
    if not isinstance(meta, dict) or meta.get("schema") != SCHEMA:
        raise ModelFileError(f"'{path}' is not a mixip model file (schema "
                             f"{meta.get('schema') if isinstance(meta, dict) else None!r}, "
                             f"expected {SCHEMA!r})")
    version = meta.get("version")
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise ModelFileError(f"'{path}' has an invalid schema version {version!r} "
                             f"(this mixip reads version {SCHEMA_VERSION})")
    if version > SCHEMA_VERSION:
        raise ModelFileError(f"'{path}' was written by a newer mixip (schema version "
                             f"{version}); this mixip reads version {SCHEMA_VERSION}")
    for name, arr in arrays.items():
        if not isinstance(arr, np.ndarray) or arr.dtype.kind != "f":
            what = f"dtype {arr.dtype}" if isinstance(arr, np.ndarray) else "not an array"
            raise ModelFileError(f"'{path}' is corrupted: array {name!r} has {what}, "
                                 f"expected floating point")
        if not np.all(np.isfinite(arr)):
            raise ModelFileError(f"'{path}' is corrupted: array {name!r} holds NaN or inf")
    return meta, arrays


def _check_shapes(path: Path, arrays: dict[str, np.ndarray], n_dofs: int,
                  n_weights: int) -> None:
    """Check the arrays' shapes against the agents and the basis (``None``: any size)."""
    def fail(name: str, shape: tuple) -> ModelFileError:
        want = ", ".join("n_demos" if e is None else str(e) for e in shape)
        comma = "," if len(shape) == 1 else ""
        return ModelFileError(f"'{path}' is corrupted: array {name!r} has shape "
                              f"{arrays[name].shape}, expected ({want}{comma})")

    if arrays["mixture_weights"].ndim != 1 or arrays["mixture_weights"].size < 1:
        raise ModelFileError(f"'{path}' is corrupted: array 'mixture_weights' has shape "
                             f"{arrays['mixture_weights'].shape}, expected (n_components,)")
    k = arrays["mixture_weights"].shape[0]
    expected = {"weights": (None, n_weights), "residual_var": (n_dofs,),
                "mixture_means": (k, n_weights), "mixture_covariances": (k, n_weights, n_weights)}
    for name, shape in expected.items():
        got = arrays[name].shape
        if len(got) != len(shape) or any(e is not None and e != g
                                         for e, g in zip(shape, got, strict=True)):
            raise fail(name, shape)


def _link_mixtures(path: Path, meta: dict[str, Any], arrays: dict[str, np.ndarray],
                   links: list[Link]) -> list[WeightMixture]:
    """The per-link mixtures of a saved model (one link: the saved mixture itself)."""
    if len(links) == 1:
        return [_mixture(arrays, "mixture", "mixture_weights", "mixture_means",
                         "mixture_covariances")]
    saved = [[str(obs), [str(c) for c in ctl]] for obs, ctl in meta.get("links", [])]
    planned = [[link.observed, list(link.controlled)] for link in links]
    if saved != planned:
        raise ModelFileError(f"'{path}' is corrupted: its links {saved} differ from the "
                             f"strategy's plan {planned}")
    mixtures = []
    for number in range(len(links)):
        names = [f"link{number}_{part}" for part in ("weights", "means", "covariances")]
        missing = [n for n in names if n not in arrays]
        if missing:
            raise ModelFileError(f"'{path}' is corrupted: missing arrays {missing}")
        mixtures.append(_mixture(arrays, f"link{number}", *names))
    return mixtures


def _lengths(path: Path, arrays: dict[str, np.ndarray]) -> np.ndarray | None:
    """The training demonstrations' lengths (``None`` in files written without them)."""
    if "lengths" not in arrays:
        return None
    lengths = arrays["lengths"]
    if (lengths.ndim != 1 or lengths.shape[0] != arrays["weights"].shape[0]
            or np.any(lengths < 1) or np.any(lengths != np.round(lengths))):
        raise ModelFileError(f"'{path}' is corrupted: array 'lengths' must hold one whole "
                             f"number >= 1 per training demonstration")
    return lengths.astype(np.int64)


def load_model(path: str | Path) -> InteractionPrimitives:
    """Load a model written by :meth:`InteractionPrimitives.save`.

    Raises
    ------
    FileNotFoundError
        When ``path`` does not exist.
    ModelFileError
        When the file is truncated, corrupted, not a mixip model, or from a newer schema.
    UnknownPluginError
        When a backend the model needs is not installed.
    """
    from .model import InteractionPrimitives
    from .registry import default_registries

    path = Path(path)
    meta, arrays = _read(path)
    try:
        agents = check_agents(Agent(str(n), int(d)) for n, d in meta["agents"])
        backends = meta["backends"]
        regs = default_registries()
        built = {}
        for kind in _KINDS:
            name, params = backends[kind]["name"], backends[kind]["params"]
            if not isinstance(name, str) or not isinstance(params, dict):
                raise ModelFileError(f"'{path}' is corrupted: invalid {kind} backend "
                                     f"{backends[kind]!r}")
            try:
                built[kind] = (name, getattr(regs, kind).create(name, **params))
            except UnknownPluginError as exc:
                raise UnknownPluginError(f"'{path}' needs the {kind} {name!r}, which no "
                                         f"installed plugin provides: {exc}") from exc
        ctor = meta.get("constructor_params")
        if ctor is None:  # files written before constructor_params was stored
            ctor = {f"{kind}_params": backends[kind]["params"] for kind in _KINDS}
        noise = meta["observation_noise"]
        model = InteractionPrimitives(
            observed=meta["observed"], basis=backends["basis"]["name"],
            n_basis=check_int(meta["n_basis"], "n_basis", minimum=2),
            mixture=backends["mixture"]["name"], phase=backends["phase"]["name"],
            strategy=backends["strategy"]["name"],
            observation_noise=None if noise is None else check_positive_float(
                noise, "observation_noise"),
            noise_correlation=None if meta.get("noise_correlation") is None
            else check_correlation(meta["noise_correlation"]),
            noise_white_fraction=None if meta.get("noise_white_fraction") is None
            else check_white_fraction(meta["noise_white_fraction"]),
            ridge=check_positive_float(meta["ridge"], "ridge", allow_zero=True),
            prediction=meta["prediction"],
            basis_params=ctor["basis_params"], mixture_params=ctor["mixture_params"],
            phase_params=ctor["phase_params"], strategy_params=ctor["strategy_params"],
            calibration=meta.get("calibration"), random_state=ctor.get("random_state"))
        if model.prediction not in ("soft", "hard"):
            raise ValueError(f"prediction must be 'soft' or 'hard', got {model.prediction!r}")
        alpha = check_positive_float(meta["observation_noise_"], "observation_noise_")
        # files written before the noise correlation existed used white noise
        rho = check_correlation(meta.get("noise_correlation_", 0.0), "noise_correlation_")
        # and before its white part existed, a plain autoregression
        white = check_white_fraction(meta.get("noise_white_fraction_", 0.0),
                                     "noise_white_fraction_")
        tolerance = meta.get("rest_tolerance_")     # absent in older files: untrimmed
        if tolerance is not None:
            tolerance = check_positive_float(tolerance, "rest_tolerance_", allow_zero=True)
        n_dofs = sum(a.dofs for a in agents)
        _check_shapes(path, arrays, n_dofs, n_dofs * built["basis"][1].n_basis)
        links = built["strategy"][1].plan(tuple(a.name for a in agents), meta["observed"])
        model._set_fitted(agents, built, links, arrays["weights"], arrays["residual_var"],
                          _link_mixtures(path, meta, arrays, links), _lengths(path, arrays))
        if check_calibration(model.calibration) is not None:
            model.calibration_ = Calibration(arrays["calibration_phases"],
                                             arrays["calibration_scales"],
                                             arrays.get("calibration_noise_scales"))
            if model.calibration_.scales.shape[1] != model.n_controlled_dofs:
                raise ValueError(f"calibration scales for "
                                 f"{model.calibration_.scales.shape[1]} DOFs, the model "
                                 f"controls {model.n_controlled_dofs}")
    except (ModelFileError, UnknownPluginError):
        raise
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
        raise ModelFileError(f"'{path}' is corrupted: {type(exc).__name__}: {exc}") from exc
    model.observation_noise_ = alpha  # the value the saved model used, exactly
    model.noise_correlation_ = rho
    model.noise_white_fraction_ = white
    model.rest_tolerance_ = tolerance
    supervised = meta.get("supervised_")             # absent in older files: unknown
    model.supervised_ = None if supervised is None else bool(supervised)
    model._restore_regularisation()
    model._build_fitted()
    return model
