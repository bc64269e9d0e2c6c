"""Trained banks on disk (:mod:`estimation.fdd_model`): the shipped model, the save/load round
trip, and every kind of bad model directory giving its one-line error without running anything
it holds."""

from __future__ import annotations

import hashlib
import io
import json
from pathlib import Path

import numpy as np
import pytest

from codegen.provenance import package_versions
from controllers.readings import LAW_READINGS
from estimation.ekf_training import TrainingSettings, train_bank
from estimation.fdd_model import DEFAULT_MODEL, MODEL_FORMAT, load_model, save_model
from estimation.rnn_estimator import RNNArchitecture, RNNBank
from tests.estimation.synthetic_task import synthetic_data

DATA_INFO = {"seed": 11, "generator": "tests.estimation.synthetic_task.synthetic_data",
             "flights": 2}


@pytest.fixture(scope="module")
def trained():
    settings = TrainingSettings.quick(epochs=2, points=600)
    bank, report = train_bank(synthetic_data(n_episodes=2), settings, progress=False)
    return bank, report, settings


@pytest.fixture
def model_dir(trained, tmp_path) -> Path:
    bank, report, settings = trained
    save_model(bank, report, settings, tmp_path / "model", data_info=DATA_INFO)
    return tmp_path / "model"


def _rewrite_weights(directory: Path, **arrays) -> None:
    """Replace weights.npz and make model.json's checksum match it (a consistent forgery)."""
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    (directory / "weights.npz").write_bytes(buffer.getvalue())
    _edit_meta(directory, weights_sha256=hashlib.sha256(buffer.getvalue()).hexdigest())


def _edit_meta(directory: Path, **changes) -> None:
    meta = json.loads((directory / "model.json").read_text())
    meta.update(changes)
    (directory / "model.json").write_text(json.dumps(meta))


def test_save_then_load_is_exact(trained, tmp_path):
    bank, report, settings = trained
    written = save_model(bank, report, settings, tmp_path / "m", data_info=DATA_INFO)
    assert [p.name for p in written] == ["weights.npz", "model.json"]
    assert sorted(p.name for p in (tmp_path / "m").iterdir()) == ["model.json", "weights.npz"]
    loaded, meta = load_model(tmp_path / "m")
    assert loaded.architecture == bank.architecture
    np.testing.assert_array_equal(loaded.weight_matrix, bank.weight_matrix)
    np.testing.assert_array_equal(loaded.input_offset, bank.input_offset)
    np.testing.assert_array_equal(loaded.input_scale, bank.input_scale)
    inputs = synthetic_data(n_episodes=1, seed=9).inputs[:50]
    np.testing.assert_array_equal(loaded.estimate(inputs), bank.estimate(inputs))
    # What model.json records.
    assert meta["format"] == MODEL_FORMAT
    assert meta["data"] == DATA_INFO
    assert meta["training_error"]["rmse"] == report.rmse.tolist()
    assert meta["training"]["epochs"] == 2 and meta["training"]["schedule"] == "geometric"
    assert meta["package_versions"] == package_versions()
    assert RNNArchitecture.from_dict(meta["architecture"]) == bank.architecture


def test_saving_twice_gives_identical_files(trained, tmp_path):
    bank, report, settings = trained
    first = [p.read_bytes() for p in save_model(bank, report, settings, tmp_path / "a",
                                                data_info=DATA_INFO)]
    second = [p.read_bytes() for p in save_model(bank, report, settings, tmp_path / "a",
                                                 data_info=DATA_INFO)]
    assert first == second


def test_saving_needs_the_data_seed_and_matching_settings(trained, tmp_path):
    bank, report, settings = trained
    with pytest.raises(ValueError, match="seed"):
        save_model(bank, report, settings, tmp_path / "m", data_info={"flights": 2})
    with pytest.raises(ValueError, match="architecture"):
        save_model(bank, report, TrainingSettings(architecture=RNNArchitecture(bias=True)),
                   tmp_path / "m", data_info=DATA_INFO)
    with pytest.raises(ValueError, match="JSON"):
        save_model(bank, report, settings, tmp_path / "m", data_info={"seed": object()})
    assert not (tmp_path / "m" / "model.json").exists()


def _truncate(path: Path, keep: float = 0.5) -> None:
    data = path.read_bytes()
    path.write_bytes(data[:int(len(data) * keep)])


def _other_architecture(d: Path) -> None:
    wide = RNNArchitecture(hidden=(12, 10))
    _rewrite_weights(d, weights=np.zeros((4, wide.n_weights)), input_offset=np.zeros((4, 2)),
                     input_scale=np.ones((4, 2)))


def _object_array(d: Path) -> None:
    _rewrite_weights(d, weights=np.array([{"a": 1}] * 4, dtype=object),
                     input_offset=np.zeros((4, 2)), input_scale=np.ones((4, 2)))


def _not_a_zip(d: Path) -> None:
    (d / "weights.npz").write_bytes(b"not an npz file")
    _edit_meta(d, weights_sha256=hashlib.sha256(b"not an npz file").hexdigest())


def _extra_array(d: Path) -> None:
    _rewrite_weights(d, weights=np.zeros((4, 230)), input_offset=np.zeros((4, 2)),
                     input_scale=np.ones((4, 2)), payload=np.zeros(3))


def _nan_weights(d: Path) -> None:
    _rewrite_weights(d, weights=np.full((4, 230), np.nan), input_offset=np.zeros((4, 2)),
                     input_scale=np.ones((4, 2)))


def _integer_weights(d: Path) -> None:
    _rewrite_weights(d, weights=np.zeros((4, 230), dtype=np.int64),
                     input_offset=np.zeros((4, 2)), input_scale=np.ones((4, 2)))


BAD_DIRECTORIES = {
    "missing directory": (lambda d: __import__("shutil").rmtree(d), "no such model directory"),
    "missing model.json": (lambda d: (d / "model.json").unlink(), "model.json is missing"),
    "missing weights.npz": (lambda d: (d / "weights.npz").unlink(), "weights.npz is missing"),
    "truncated model.json": (lambda d: _truncate(d / "model.json"), "not valid JSON"),
    "truncated weights.npz": (lambda d: _truncate(d / "weights.npz"), "truncated"),
    "weights not an npz": (_not_a_zip, "unreadable"),
    "pickled objects": (_object_array, "unreadable"),
    "another architecture's weights": (_other_architecture, "another architecture"),
    "an extra array": (_extra_array, "exactly"),
    "non-finite weights": (_nan_weights, "finite"),
    "integer weights": (_integer_weights, "dtype"),
    "another format": (lambda d: _edit_meta(d, format="something-else"), "not a rotorftc"),
    "another version": (lambda d: _edit_meta(d, version=99), "version 99"),
    "invalid architecture": (lambda d: _edit_meta(d, architecture={"hidden": [10]}),
                             "invalid architecture"),
    "no training error": (lambda d: _edit_meta(d, training_error={}), "training_error"),
    "a list, not an object": (lambda d: (d / "model.json").write_text("[1, 2]"), "object"),
}


@pytest.mark.parametrize("case", sorted(BAD_DIRECTORIES))
def test_a_bad_model_directory_gives_a_one_line_error(model_dir, case):
    damage, words = BAD_DIRECTORIES[case]
    damage(model_dir)
    with pytest.raises(ValueError) as info:
        load_model(model_dir)
    message = str(info.value)
    assert message.startswith(f"model {model_dir}: ")
    assert "\n" not in message
    assert words in message


def test_a_model_of_another_architecture_than_expected_is_refused(model_dir):
    with pytest.raises(ValueError, match="another architecture"):
        load_model(model_dir, architecture=RNNArchitecture(bias=True))
    bank, _ = load_model(model_dir, architecture=RNNArchitecture())
    assert isinstance(bank, RNNBank)


class _Payload:
    """Would create a file when unpickled."""

    marker: Path

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def test_loading_never_unpickles(model_dir, tmp_path):
    marker = tmp_path / "pwned"
    payload = _Payload()
    payload.marker = marker
    arr = np.empty(4, dtype=object)
    arr[:] = [payload] * 4
    _rewrite_weights(model_dir, weights=arr, input_offset=np.zeros((4, 2)),
                     input_scale=np.ones((4, 2)))
    with pytest.raises(ValueError, match="unreadable"):
        load_model(model_dir)
    assert not marker.exists()


SHIPPED = DEFAULT_MODEL


def test_the_shipped_model_loads_and_names_its_seed_and_sample_period():
    bank, meta = load_model(SHIPPED)
    assert bank.architecture.n_networks == 4
    assert meta["data"]["seed"] == 2 and meta["data"]["sample_period"] == 0.02
    assert meta["training"]["epochs"] == 200 and meta["training"]["points"] == 8000
    assert meta["training"]["schedule"] == "geometric"
    assert meta["training"]["alpha_threshold"] == 0.05
    assert meta["data"]["settings"]["actuator_noise_std"] == 0.05
    # trained on flights of the training law under the default readings of its law
    assert meta["data"]["settings"]["law_readings"] == {
        key: LAW_READINGS[key].default for key in ("boundary_layer", "psi_adaptation")}
    assert sum(p.stat().st_size for p in SHIPPED.iterdir()) < 100_000  # small


def test_the_shipped_model_is_the_median_of_the_seeds_it_records():
    _, meta = load_model(SHIPPED)
    selection = meta["seed_selection"]
    assert selection["seeds"] == [0, 1, 2, 3, 4] and selection["chosen"] == meta["data"]["seed"]
    values = {int(k): v for k, v in selection["values"].items()}
    ranked = sorted(values, key=lambda s: (values[s], s))
    assert ranked[len(ranked) // 2] == selection["chosen"]
    assert "median" in selection["why"] and "rmse_after_settle" in selection["criterion"]
