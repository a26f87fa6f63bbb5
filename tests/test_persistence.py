"""Saving and loading fitted models (npz + JSON, never pickle) and every bad model file."""

from __future__ import annotations

import io
import json
import os
import re
import sys
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import mixip
import mixip.datasets
from mixip import InteractionPrimitives, ModelFileError, NotFittedError, UnknownPluginError
from mixip.persistence import SCHEMA, SCHEMA_VERSION

AT = np.linspace(0.0, 1.0, 9)


def _exact(message: str) -> str:
    return f"^{re.escape(message)}$"


@pytest.fixture(scope="module")
def demos():
    return mixip.datasets.synthetic_handover(20, rng=0).demonstrations()


@pytest.fixture(scope="module")
def two_task_demos():
    return mixip.datasets.synthetic_handover(40, n_tasks=2, rng=0).demonstrations()


@pytest.fixture(scope="module")
def model(demos):
    return InteractionPrimitives(observed="leader", n_basis=8).fit(demos)


@pytest.fixture(scope="module")
def model_bytes(model, tmp_path_factory) -> bytes:
    path = tmp_path_factory.mktemp("saved") / "model.npz"
    model.save(path)
    return path.read_bytes()


@pytest.fixture
def saved(model_bytes, tmp_path) -> Path:
    path = tmp_path / "model.npz"
    path.write_bytes(model_bytes)
    return path


def _observation(demos, index=3, n_rows=25):
    rows = demos[index][:n_rows, demos.columns("leader")]
    return rows, demos.phases(index)[:n_rows]


def _assert_same_model(original, loaded, demos):
    assert isinstance(loaded, InteractionPrimitives)
    assert loaded.is_fitted
    assert loaded.get_params() == original.get_params()
    assert loaded.observation_noise_ == original.observation_noise_
    assert loaded.agents_ == original.agents_
    assert loaded.controlled_ == original.controlled_
    assert loaded.dof_names_ == original.dof_names_
    assert type(loaded.basis_) is type(original.basis_)
    assert loaded.basis_.params() == original.basis_.params()
    for kind in ("basis", "mixture", "phase", "strategy"):
        assert loaded.backends_[kind][0] == original.backends_[kind][0]
        assert loaded.backends_[kind][1].params() == original.backends_[kind][1].params()
    np.testing.assert_array_equal(loaded.weights_, original.weights_)
    np.testing.assert_array_equal(loaded.residual_var_, original.residual_var_)
    for field in ("weights", "means", "covariances"):
        np.testing.assert_array_equal(getattr(loaded.mixture_, field),
                                      getattr(original.mixture_, field))
    for index, n_rows in ((3, 25), (0, 1), (5, 0)):
        rows, phases = _observation(demos, index, n_rows)
        expected = original.predict(rows, phases=phases, at=AT)
        got = loaded.predict(rows, phases=phases, at=AT)
        np.testing.assert_allclose(got.mean, expected.mean, rtol=0, atol=1e-12)
        np.testing.assert_allclose(got.cov, expected.cov, rtol=0, atol=1e-12)
        np.testing.assert_allclose(got.responsibilities, expected.responsibilities,
                                   rtol=0, atol=1e-12)
    for joint in (False, True):
        mean, cov = original.trajectory_distribution(AT, joint=joint)
        mean2, cov2 = loaded.trajectory_distribution(AT, joint=joint)
        np.testing.assert_allclose(mean2, mean, rtol=0, atol=1e-12)
        np.testing.assert_allclose(cov2, cov, rtol=0, atol=1e-12)


def _round_trip(model, path):
    model.save(path)
    return mixip.load_model(path)


# -------------------------------------------------------------------------- round trips
def test_round_trip_of_a_fitted_model(model, demos, tmp_path):
    loaded = _round_trip(model, tmp_path / "model.npz")
    assert model.observation_noise is None
    _assert_same_model(model, loaded, demos)
    assert mixip.load_model(str(tmp_path / "model.npz")).observation_noise_ == \
        model.observation_noise_


@pytest.mark.parametrize("params", [
    {"observation_noise": 0.01},
    {"basis": "vonmises"},
    {"basis": "gaussian", "basis_params": {"width": 0.02, "normalize": True}},
    {"mixture_params": {"covariance_floor": 0.1}, "ridge": 1e-4, "prediction": "hard"},
    {"random_state": 7},
    # numpy scalars are legal parameter values and must be written as JSON numbers
    {"n_basis": np.int64(6), "observation_noise": np.float32(0.02), "ridge": np.float64(0)},
], ids=["noise", "vonmises", "basis_params", "mixture_ridge_hard", "seed", "numpy_scalars"])
def test_round_trip_with_parameters(params, demos, tmp_path):
    params = {"n_basis": 8, **params}
    original = InteractionPrimitives(observed="leader", **params).fit(demos)
    loaded = _round_trip(original, tmp_path / "model.npz")
    _assert_same_model(original, loaded, demos)
    if "observation_noise" in params:
        assert loaded.observation_noise_ == float(params["observation_noise"])


def test_round_trip_with_labels(two_task_demos, tmp_path):
    assert two_task_demos.labels is not None
    original = InteractionPrimitives(observed="leader", n_basis=8).fit(two_task_demos)
    assert original.mixture_.n_components == 2
    loaded = _round_trip(original, tmp_path / "tasks.npz")
    assert loaded.mixture_.n_components == 2
    _assert_same_model(original, loaded, two_task_demos)
    rows, phases = _observation(two_task_demos, 0, 40)
    resp = loaded.predict(rows, phases=phases, at=AT).responsibilities
    assert resp.shape == (2,)


def test_round_trip_of_a_registered_backend_object(demos, tmp_path):
    basis_type = type(mixip.default_registries().basis.create("gaussian", n_basis=8))
    original = InteractionPrimitives(observed="leader", n_basis=8,
                                     basis=basis_type(n_basis=8, width=0.03)).fit(demos)
    loaded = _round_trip(original, tmp_path / "object.npz")
    assert loaded.basis == "gaussian"
    assert loaded.basis_params == original.basis_.params()
    rows, phases = _observation(demos)
    np.testing.assert_array_equal(loaded.predict(rows, phases=phases, at=AT).mean,
                                  original.predict(rows, phases=phases, at=AT).mean)
    refit = InteractionPrimitives(**loaded.get_params()).fit(demos)  # rebuilds the same basis
    np.testing.assert_array_equal(refit.weights_, original.weights_)


@settings(max_examples=8, deadline=None)
@given(n_basis=st.integers(3, 10), noise=st.none() | st.floats(1e-6, 1.0),
       basis=st.sampled_from(["gaussian", "vonmises"]))
def test_round_trip_property(demos, n_basis, noise, basis):
    original = InteractionPrimitives(observed="leader", n_basis=n_basis, basis=basis,
                                     observation_noise=noise).fit(demos)
    with tempfile.TemporaryDirectory() as tmp:
        loaded = _round_trip(original, Path(tmp) / "m")
    _assert_same_model(original, loaded, demos)


def test_loaded_model_refits_like_the_original(model, demos, saved):
    loaded = mixip.load_model(saved)
    loaded.fit(demos)
    np.testing.assert_array_equal(loaded.weights_, model.weights_)
    assert loaded.observation_noise_ == model.observation_noise_


def test_path_is_written_as_given(model, tmp_path):
    path = tmp_path / "model.mixip"  # no .npz added
    model.save(path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.mixip"]
    assert mixip.load_model(path).is_fitted


# ------------------------------------------------------------------- file contents
def test_file_holds_no_pickled_objects(saved):
    with zipfile.ZipFile(saved) as zf:
        names = sorted(zf.namelist())
        assert names == sorted(["__mixip__.npy", "weights.npy", "residual_var.npy",
                                "mixture_weights.npy", "mixture_means.npy",
                                "mixture_covariances.npy", "lengths.npy"])
        for name in names:
            arr = np.load(io.BytesIO(zf.read(name)), allow_pickle=False)
            assert arr.dtype != object
            assert arr.dtype.kind in "fu"
    with np.load(saved, allow_pickle=False) as data:
        meta = json.loads(data["__mixip__"].tobytes().decode())
        assert data["__mixip__"].dtype == np.uint8
    assert meta["schema"] == SCHEMA == "mixip-model"
    assert meta["version"] == SCHEMA_VERSION == 1
    assert meta["agents"] == [["leader", 6], ["follower", 6]]
    assert meta["backends"]["basis"]["name"] == "gaussian"


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX permissions")
def test_saved_file_gets_the_usual_permissions(model, tmp_path):
    umask = os.umask(0o022)
    try:
        model.save(tmp_path / "model.npz")
    finally:
        os.umask(umask)
    assert (tmp_path / "model.npz").stat().st_mode & 0o777 == 0o644  # not mkstemp's 0600


# ---------------------------------------------------------------------- save errors
def test_unfitted_model_cannot_be_saved(tmp_path):
    with pytest.raises(NotFittedError, match=_exact(
            "this InteractionPrimitives is not fitted yet; call fit(demos) before save")):
        InteractionPrimitives(observed="leader").save(tmp_path / "model.npz")
    assert list(tmp_path.iterdir()) == []


def test_refuses_to_overwrite_without_overwrite(model, demos, tmp_path):
    path = tmp_path / "model.npz"
    model.save(path)
    before = path.read_bytes()
    with pytest.raises(FileExistsError, match=_exact(
            f"'{path}' already exists; pass overwrite=True to replace it")):
        model.save(path)
    assert path.read_bytes() == before
    other = InteractionPrimitives(observed="leader", n_basis=5).fit(demos)
    other.save(path, overwrite=True)
    assert mixip.load_model(path).n_basis == 5
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.npz"]  # no temp files left


@pytest.mark.parametrize("content", [b"precious results\n", b"", b"PK\x03\x04broken"])
def test_never_overwrites_a_file_that_is_not_a_model(model, tmp_path, content):
    path = tmp_path / "results.npz"
    path.write_bytes(content)
    for overwrite in (False, True):
        with pytest.raises(FileExistsError, match=_exact(
                f"refusing to overwrite '{path}': it is not a mixip model file")):
            model.save(path, overwrite=overwrite)
    assert path.read_bytes() == content


def test_never_overwrites_a_foreign_npz(model, tmp_path):
    path = tmp_path / "data.npz"
    np.savez(path, x=np.arange(3))
    before = path.read_bytes()
    with pytest.raises(FileExistsError, match="it is not a mixip model file"):
        model.save(path, overwrite=True)
    assert path.read_bytes() == before


def test_saving_to_a_folder_errors(model, tmp_path):
    for overwrite in (False, True):
        with pytest.raises(FileExistsError, match=_exact(
                f"'{tmp_path}' is a folder; give a file name to save the model")):
            model.save(tmp_path, overwrite=overwrite)
    assert list(tmp_path.iterdir()) == []


def test_saving_into_a_missing_folder_errors(model, tmp_path):
    path = tmp_path / "missing" / "model.npz"
    with pytest.raises(FileNotFoundError, match=_exact(
            f"cannot save the model to '{path}': folder '{tmp_path / 'missing'}' does not "
            f"exist")):
        model.save(path)


def test_unregistered_backend_object_cannot_be_saved(demos, tmp_path):
    basis_type = type(mixip.default_registries().basis.create("gaussian", n_basis=8))
    custom = type("MyBasis", (basis_type,), {})(n_basis=8)
    fitted = InteractionPrimitives(observed="leader", n_basis=8, basis=custom).fit(demos)
    with pytest.raises(ValueError, match=_exact(
            "cannot save a model whose basis is an unregistered object (MyBasis); register "
            "it through a plugin")):
        fitted.save(tmp_path / "model.npz")
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------- load errors
def _rewrite(src: Path, dst: Path, *, meta=None, arrays=None, drop=()) -> Path:
    """Copy a model file, editing the metadata dict and/or the arrays."""
    with np.load(src, allow_pickle=False) as data:
        contents = {name: data[name] for name in data.files}
    md = json.loads(contents.pop("__mixip__").tobytes().decode())
    if meta is not None:
        md = meta(md)
    if arrays is not None:
        arrays(contents)
    for name in drop:
        contents.pop(name)
    raw = json.dumps(md).encode() if not isinstance(md, bytes) else md
    np.savez(dst, __mixip__=np.frombuffer(raw, dtype=np.uint8), **contents)
    return dst


def test_missing_file(tmp_path):
    path = tmp_path / "nothing.npz"
    with pytest.raises(FileNotFoundError, match=_exact(f"model file '{path}' does not exist")):
        mixip.load_model(path)


def test_folder_is_not_a_model(tmp_path):
    with pytest.raises(ModelFileError, match=_exact(
            f"'{tmp_path}' is a folder, not a mixip model file")):
        mixip.load_model(tmp_path)


@pytest.mark.parametrize("fraction", [0.5, 0.9, 0.1])
def test_truncated_file(model_bytes, tmp_path, fraction):
    path = tmp_path / "truncated.npz"
    path.write_bytes(model_bytes[:int(len(model_bytes) * fraction)])
    with pytest.raises(ModelFileError, match=f"^{re.escape(repr(str(path)))} is truncated or "
                                             f"corrupted \\(a damaged archive: "):
        mixip.load_model(path)


def test_empty_file(tmp_path):
    path = tmp_path / "empty.npz"
    path.write_bytes(b"")
    with pytest.raises(ModelFileError, match=_exact(
            f"'{path}' is empty (0 bytes), not a mixip model file")):
        mixip.load_model(path)


@pytest.mark.parametrize("content", [
    np.random.default_rng(0).bytes(4096),
    b"not a model at all\n",
    b"\x80\x04K\x01.",  # a pickle: never unpickled
])
def test_random_bytes(tmp_path, content):
    path = tmp_path / "random.npz"
    path.write_bytes(content)
    with pytest.raises(ModelFileError, match=_exact(
            f"'{path}' is not a mixip model file (not an .npz archive)")):
        mixip.load_model(path)


def test_npy_file(tmp_path):
    path = tmp_path / "array.npy"
    np.save(path, np.arange(4.0))
    with pytest.raises(ModelFileError, match=_exact(
            f"'{path}' is a single .npy array, not a mixip model file (an .npz archive)")):
        mixip.load_model(path)


@pytest.mark.parametrize("save", [np.savez, np.savez_compressed])
def test_foreign_npz(tmp_path, save):
    path = tmp_path / "foreign.npz"
    save(path, weights=np.zeros((3, 4)), other=np.arange(5))
    with pytest.raises(ModelFileError, match=_exact(
            f"'{path}' is not a mixip model file (no mixip metadata)")):
        mixip.load_model(path)


def test_zip_without_metadata(tmp_path):
    path = tmp_path / "plain.zip"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("readme.txt", "hello")
        zf.writestr("weights.npy", b"garbage")
    with pytest.raises(ModelFileError, match=_exact(
            f"'{path}' is not a mixip model file (no mixip metadata)")):
        mixip.load_model(path)


def test_metadata_member_that_is_not_an_array(tmp_path):
    path = tmp_path / "fake.npz"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("__mixip__.npy", json.dumps({"schema": SCHEMA}))
        for name in ("weights", "residual_var", "mixture_weights", "mixture_means",
                     "mixture_covariances"):
            zf.writestr(f"{name}.npy", b"x")
    with pytest.raises(ModelFileError, match=_exact(
            f"'{path}' has corrupted metadata (expected a uint8 array holding JSON)")):
        mixip.load_model(path)


def test_pickled_member_is_refused(saved, tmp_path):
    path = tmp_path / "pickled.npz"
    with np.load(saved) as data:
        contents = {name: data[name] for name in data.files}
    contents["weights"] = np.array([{"evil": 1}], dtype=object)
    np.savez(path, **contents)
    with pytest.raises(ModelFileError, match=_exact(
            f"'{path}' is corrupted: array 'weights' holds pickled Python objects, which "
            f"mixip never loads")):
        mixip.load_model(path)


def test_corrupted_member_data(saved, tmp_path):
    raw = bytearray(saved.read_bytes())
    with zipfile.ZipFile(saved) as zf:
        info = zf.getinfo("mixture_covariances.npy")
    start = info.header_offset + 30 + len(info.filename) + 200  # inside the member's data
    raw[start:start + 8] = b"\xff" * 8
    path = tmp_path / "flipped.npz"
    path.write_bytes(bytes(raw))
    with pytest.raises(ModelFileError, match=f"^{re.escape(repr(str(path)))} is truncated or "
                                             f"corrupted \\(Bad CRC-32"):
        mixip.load_model(path)


def test_newer_schema_version(saved, tmp_path):
    path = _rewrite(saved, tmp_path / "newer.npz",
                    meta=lambda m: {**m, "version": SCHEMA_VERSION + 1})
    with pytest.raises(ModelFileError, match=_exact(
            f"'{path}' was written by a newer mixip (schema version {SCHEMA_VERSION + 1}); "
            f"this mixip reads version {SCHEMA_VERSION}")):
        mixip.load_model(path)


@pytest.mark.parametrize("version", [0, -1, "1", 1.0, None, True])
def test_invalid_schema_version(saved, tmp_path, version):
    path = _rewrite(saved, tmp_path / "bad.npz", meta=lambda m: {**m, "version": version})
    with pytest.raises(ModelFileError, match=_exact(
            f"'{path}' has an invalid schema version {version!r} (this mixip reads version "
            f"{SCHEMA_VERSION})")):
        mixip.load_model(path)


@pytest.mark.parametrize(("meta", "schema"), [
    (lambda m: {**m, "schema": "other-model"}, "'other-model'"),
    (lambda m: {k: v for k, v in m.items() if k != "schema"}, "None"),
    (lambda m: [1, 2, 3], "None"),
])
def test_wrong_schema(saved, tmp_path, meta, schema):
    path = _rewrite(saved, tmp_path / "bad.npz", meta=meta)
    with pytest.raises(ModelFileError, match=_exact(
            f"'{path}' is not a mixip model file (schema {schema}, expected 'mixip-model')")):
        mixip.load_model(path)


@pytest.mark.parametrize("raw", [b'{"schema": "mixip-model", "version": 1', b"\xff\xfe\x00",
                                 b""])
def test_corrupted_metadata_json(saved, tmp_path, raw):
    path = _rewrite(saved, tmp_path / "bad.npz", meta=lambda m: raw)
    with pytest.raises(ModelFileError, match=f"^{re.escape(repr(str(path)))} has corrupted "
                                             f"metadata \\("):
        mixip.load_model(path)


@pytest.mark.parametrize(("name", "new_shape", "expected"), [
    ("weights", (20, 95), "(n_demos, 96)"),
    ("weights", (96,), "(n_demos, 96)"),
    ("residual_var", (11,), "(12,)"),
    ("mixture_weights", (1, 1), "(n_components,)"),
    ("mixture_means", (1, 90), "(1, 96)"),
    ("mixture_means", (2, 96), "(1, 96)"),
    ("mixture_covariances", (1, 96, 95), "(1, 96, 96)"),
    ("mixture_covariances", (96, 96), "(1, 96, 96)"),
])
def test_array_with_the_wrong_shape(saved, tmp_path, name, new_shape, expected):
    def reshape(arrays):
        arrays[name] = np.resize(arrays[name], new_shape)

    path = _rewrite(saved, tmp_path / "bad.npz", arrays=reshape)
    with pytest.raises(ModelFileError, match=_exact(
            f"'{path}' is corrupted: array {name!r} has shape {new_shape}, expected "
            f"{expected}")):
        mixip.load_model(path)


def test_missing_array(saved, tmp_path):
    path = _rewrite(saved, tmp_path / "bad.npz", drop=("residual_var", "weights"))
    with pytest.raises(ModelFileError, match=_exact(
            f"'{path}' is corrupted: missing arrays ['weights', 'residual_var']")):
        mixip.load_model(path)


@pytest.mark.parametrize(("value", "dtype", "message"), [
    (np.nan, None, "array 'mixture_covariances' holds NaN or inf"),
    (np.inf, None, "array 'mixture_covariances' holds NaN or inf"),
    (None, np.int64, "array 'mixture_covariances' has dtype int64, expected floating point"),
    (None, "<U3", "array 'mixture_covariances' has dtype <U3, expected floating point"),
])
def test_array_with_bad_values(saved, tmp_path, value, dtype, message):
    def spoil(arrays):
        cov = arrays["mixture_covariances"]
        if value is not None:
            cov = cov.copy()
            cov[0, 3, 3] = value
        if dtype is not None:
            cov = cov.astype(dtype)
        arrays["mixture_covariances"] = cov

    path = _rewrite(saved, tmp_path / "bad.npz", arrays=spoil)
    with pytest.raises(ModelFileError, match=_exact(f"'{path}' is corrupted: {message}")):
        mixip.load_model(path)


@pytest.mark.parametrize(("edit", "message"), [
    (lambda m: {k: v for k, v in m.items() if k != "agents"}, "KeyError: 'agents'"),
    (lambda m: {**m, "agents": [["leader", 6]]},
     "ValueError: an interaction needs at least 2 agents, got 1"),
    (lambda m: {**m, "agents": [["leader", 6], ["leader", 6]]},
     "ValueError: agent names must be unique, got 'leader' twice"),
    (lambda m: {**m, "agents": 5}, "TypeError: "),
    (lambda m: {**m, "n_basis": 1}, "ValueError: n_basis must be an integer >= 2, got 1"),
    (lambda m: {**m, "ridge": -1}, "ValueError: ridge must be a finite number >= 0, got -1"),
    (lambda m: {**m, "observation_noise_": 0},
     "ValueError: observation_noise_ must be a finite number > 0, got 0"),
    (lambda m: {**m, "observation_noise": "big"},
     "ValueError: observation_noise must be a finite number > 0, got 'big'"),
    (lambda m: {**m, "prediction": "maybe"},
     "ValueError: prediction must be 'soft' or 'hard', got 'maybe'"),
    (lambda m: {**m, "noise_white_fraction_": 1.5},
     "ValueError: noise_white_fraction_ must be in [0, 1] (the white share of the readings' "
     "noise variance), got 1.5"),
    (lambda m: {**m, "noise_white_fraction": "some"},
     "ValueError: noise_white_fraction must be a number in [0, 1], got 'some'"),
    (lambda m: {**m, "backends": {**m["backends"], "basis": {"name": 3, "params": {}}}},
     "invalid basis backend {'name': 3, 'params': {}}"),
    (lambda m: {**m, "backends": {k: v for k, v in m["backends"].items() if k != "phase"}},
     "KeyError: 'phase'"),
])
def test_corrupted_metadata_values(saved, tmp_path, edit, message):
    path = _rewrite(saved, tmp_path / "bad.npz", meta=edit)
    with pytest.raises(ModelFileError, match=f"^{re.escape(f'{str(path)!r} is corrupted: ')}"
                                             f"{re.escape(message)}"):
        mixip.load_model(path)


def test_a_file_from_before_the_white_share_reads_as_a_plain_autoregression(saved, tmp_path):
    drop = ("noise_white_fraction", "noise_white_fraction_")
    path = _rewrite(saved, tmp_path / "old.npz",
                    meta=lambda m: {k: v for k, v in m.items() if k not in drop})
    old = mixip.load_model(path)
    assert old.noise_white_fraction_ == 0.0 and old.noise_white_fraction is None
    assert old.fitted_.noise_white_fraction == 0.0


def test_basis_size_not_matching_the_weights(saved, tmp_path):
    def grow(m):
        m["backends"]["basis"]["params"]["n_basis"] = 9
        return m

    path = _rewrite(saved, tmp_path / "bad.npz", meta=grow)
    with pytest.raises(ModelFileError, match=_exact(
            f"'{path}' is corrupted: array 'weights' has shape (20, 96), expected "
            f"(n_demos, 108)")):
        mixip.load_model(path)


def test_backend_that_is_not_installed(saved, tmp_path):
    def rename(m):
        m["backends"]["basis"]["name"] = "gaussain-plugin"
        return m

    path = _rewrite(saved, tmp_path / "bad.npz", meta=rename)
    with pytest.raises(UnknownPluginError, match=f"^{re.escape(repr(str(path)))} needs the "
                                                 f"basis 'gaussain-plugin', which no "
                                                 f"installed plugin provides: unknown basis"):
        mixip.load_model(path)


def test_file_without_constructor_params_still_loads(model, demos, saved, tmp_path):
    path = _rewrite(saved, tmp_path / "old.npz",
                    meta=lambda m: {k: v for k, v in m.items() if k != "constructor_params"})
    loaded = mixip.load_model(path)
    assert loaded.basis_params == model.basis_.params()
    rows, phases = _observation(demos)
    np.testing.assert_array_equal(loaded.predict(rows, phases=phases, at=AT).cov,
                                  model.predict(rows, phases=phases, at=AT).cov)


def test_training_lengths_are_saved_and_checked(saved, tmp_path):
    model = mixip.load_model(saved)
    assert model.lengths_ is not None and model.lengths_.dtype == np.int64
    assert model.lengths_.shape == (model.weights_.shape[0],)
    with np.load(saved, allow_pickle=False) as data:
        arrays = {name: data[name] for name in data.files}
    arrays["lengths"] = arrays["lengths"] + 0.5
    bad = tmp_path / "bad_lengths.npz"
    np.savez(bad, **arrays)
    with pytest.raises(mixip.ModelFileError, match="'lengths' must hold one whole number"):
        mixip.load_model(bad)



def test_rest_trimming_is_saved_and_applied_to_new_recordings(demos, tmp_path):
    padded = [np.vstack([np.repeat(t[:1], 20, axis=0), t]) for t in demos]
    raw = mixip.DemonstrationSet(padded, demos.agents)
    trimmed = raw.trim_rest(1e-9)
    assert trimmed.rest_tolerance == 1e-9 and raw.rest_tolerance is None
    assert trimmed.subset([0, 1]).rest_tolerance == 1e-9
    model = InteractionPrimitives(observed="leader", n_basis=8).fit(trimmed.subset(range(15)))
    loaded = _round_trip(model, tmp_path / "trimmed.npz")
    assert loaded.rest_tolerance_ == model.rest_tolerance_ == 1e-9
    new = raw.subset(range(15, 20))
    prepared = loaded.prepare(new)
    assert prepared.rest_tolerance == 1e-9
    for a, b in zip(prepared, trimmed.subset(range(15, 20)), strict=True):
        np.testing.assert_array_equal(a, b)
    assert loaded.prepare(prepared) is prepared
    with pytest.raises(ValueError, match=re.escape(
            "these demonstrations were trimmed with trim_rest=0.5 but the model's were "
            "trimmed with trim_rest=1e-09; load them untrimmed and let model.prepare trim")):
        loaded.prepare(new.trim_rest(0.5))
    untrimmed = InteractionPrimitives(observed="leader", n_basis=8).fit(demos)
    assert untrimmed.rest_tolerance_ is None and untrimmed.prepare(raw) is raw
    with pytest.raises(ValueError, match="but the model's were untrimmed"):
        untrimmed.prepare(trimmed)


def test_a_file_without_rest_tolerance_loads_as_untrimmed(saved, tmp_path):
    def drop(md):
        assert "rest_tolerance_" in md
        del md["rest_tolerance_"]
        return md

    older = _rewrite(saved, tmp_path / "older.npz", meta=drop)
    assert mixip.load_model(older).rest_tolerance_ is None
    bad = _rewrite(saved, tmp_path / "bad.npz", meta=lambda md: {**md, "rest_tolerance_": -1})
    with pytest.raises(ModelFileError, match="rest_tolerance_ must be a finite number >= 0"):
        mixip.load_model(bad)
