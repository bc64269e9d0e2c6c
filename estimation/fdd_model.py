"""A trained estimator bank on disk: ``weights.npz`` and ``model.json``, loaded without pickle.

A model directory holds

- ``weights.npz``: the arrays ``weights`` ``(n_networks, n_weights)``, ``input_offset`` and
  ``input_scale`` ``(n_networks, n_inputs)``, float64, nothing else;
- ``model.json``: format and version, the architecture, the training settings, the data the
  bank was trained on (``data_info``, with the data seed), the package versions, the training
  report with the per-network final training error, and the SHA-256 of ``weights.npz``.

Both are written atomically (``codegen.files``), the weights first, so a ``model.json`` only
ever describes a complete weights file. Loading reads the arrays with
``numpy.load(..., allow_pickle=False)`` and checks every field of the JSON, so a model file from
elsewhere cannot run code; a directory that is missing, truncated, inconsistent or of another
architecture gives one ``ValueError("model <dir>: <problem>")``.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from codegen import atomic_write_bytes, atomic_write_text
from codegen.provenance import package_versions

from .ekf_training import TrainingReport, TrainingSettings
from .rnn_estimator import RNNArchitecture, RNNBank

__all__ = ["DEFAULT_MODEL", "MODEL_FORMAT", "MODEL_VERSION", "load_model", "save_model"]

#: ``model.json``'s ``format`` field.
MODEL_FORMAT = "rotorftc-fdd-model"
#: ``model.json``'s ``version`` field (bumped when the layout changes).
MODEL_VERSION = 1
#: The shipped model of the RNN bank (package data; ``rotorftc fdd train`` with the seed in
#: its model.json reproduces it).
DEFAULT_MODEL = Path(__file__).resolve().parent / "data" / "fdd_default"

_WEIGHTS = "weights.npz"
_META = "model.json"
_ARRAYS = ("weights", "input_offset", "input_scale")


def save_model(bank: RNNBank, report: TrainingReport, settings: TrainingSettings,
               out_dir: str | os.PathLike, *, data_info: dict[str, Any]) -> list[Path]:
    """Write a trained bank to ``out_dir`` (created if needed).

    Parameters
    ----------
    bank
        The trained bank.
    report
        Its training report (the per-network final training error goes into the JSON).
    settings
        The settings it was trained with.
    out_dir
        Model directory; existing model files are replaced.
    data_info
        JSON-able description of the training data; must contain ``"seed"``, the seed the
        data were generated with.

    Returns
    -------
    list of pathlib.Path
        ``[weights.npz, model.json]``.

    Raises
    ------
    ValueError
        If ``data_info`` has no seed or is not JSON-able, or the settings are for another
        architecture than the bank.
    """
    if not isinstance(data_info, dict) or "seed" not in data_info:
        raise ValueError("data_info must be a dict with the data seed under 'seed'")
    if settings.architecture != bank.architecture:
        raise ValueError("the settings are for another architecture than the bank")
    out = Path(out_dir)
    buffer = io.BytesIO()
    np.savez(buffer, weights=bank.weight_matrix, input_offset=bank.input_offset,
             input_scale=bank.input_scale)
    payload = buffer.getvalue()
    meta = {
        "format": MODEL_FORMAT,
        "version": MODEL_VERSION,
        "architecture": bank.architecture.to_dict(),
        "training": settings.to_dict(),
        "training_error": {"rmse": report.rmse.tolist(),
                           "initial_rmse": report.initial_rmse.tolist()},
        "report": report.to_dict(),
        "data": data_info,
        "package_versions": package_versions(),
        "weights_file": _WEIGHTS,
        "weights_sha256": hashlib.sha256(payload).hexdigest(),
    }
    try:
        text = json.dumps(meta, indent=2, sort_keys=True, allow_nan=False) + "\n"
    except (TypeError, ValueError) as exc:
        raise ValueError(f"model metadata is not JSON-able: {exc}") from None
    # Weights first: model.json, written last, only ever describes a complete weights file.
    return [atomic_write_bytes(out / _WEIGHTS, payload), atomic_write_text(out / _META, text)]


class _ModelError(Exception):
    """A problem with the model directory (becomes the one-line ValueError)."""


def _read_meta(path: Path) -> dict[str, Any]:
    meta_path = path / _META
    if not meta_path.is_file():
        raise _ModelError(f"{_META} is missing")
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise _ModelError(f"{_META} is not valid JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise _ModelError(f"{_META} must hold an object")
    if meta.get("format") != MODEL_FORMAT:
        raise _ModelError(f"{_META} is not a rotorftc FDD model (format {meta.get('format')!r})")
    if meta.get("version") != MODEL_VERSION:
        raise _ModelError(f"{_META} has version {meta.get('version')!r}, this rotorftc reads "
                          f"version {MODEL_VERSION}")
    for key, kind in [("architecture", dict), ("training", dict), ("training_error", dict),
                      ("data", dict), ("weights_sha256", str), ("weights_file", str)]:
        if not isinstance(meta.get(key), kind):
            raise _ModelError(f"{_META}: '{key}' is missing or not a {kind.__name__}")
    if meta["weights_file"] != _WEIGHTS:
        raise _ModelError(f"{_META}: weights_file must be {_WEIGHTS!r}")
    rmse = meta["training_error"].get("rmse")
    if not (isinstance(rmse, list) and all(isinstance(v, int | float) and math.isfinite(v)
                                           for v in rmse)):
        raise _ModelError(f"{_META}: training_error.rmse must be a list of numbers")
    return meta


def _read_arrays(path: Path, meta: dict[str, Any], arch: RNNArchitecture) -> dict[str, np.ndarray]:
    weights_path = path / _WEIGHTS
    if not weights_path.is_file():
        raise _ModelError(f"{_WEIGHTS} is missing")
    payload = weights_path.read_bytes()
    if hashlib.sha256(payload).hexdigest() != meta["weights_sha256"]:
        raise _ModelError(f"{_WEIGHTS} does not match {_META} (truncated or replaced: "
                          "its SHA-256 differs)")
    try:
        with np.load(io.BytesIO(payload), allow_pickle=False) as npz:
            names = set(npz.files)
            if names != set(_ARRAYS):
                raise _ModelError(f"{_WEIGHTS} must hold exactly {list(_ARRAYS)}, it holds "
                                  f"{sorted(names)}")
            arrays = {name: npz[name] for name in _ARRAYS}
    except _ModelError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise _ModelError(f"{_WEIGHTS} is unreadable (truncated, not an .npz file or "
                          f"holding objects): {exc}") from None
    m, s, r = arch.n_networks, arch.n_weights, arch.n_inputs
    expected = {"weights": (m, s), "input_offset": (m, r), "input_scale": (m, r)}
    for name, shape in expected.items():
        arr = arrays[name]
        if arr.dtype != np.float64:
            raise _ModelError(f"{_WEIGHTS}: {name} has dtype {arr.dtype}, expected float64")
        if arr.shape != shape:
            raise _ModelError(f"{_WEIGHTS}: {name} has shape {arr.shape}, the architecture "
                              f"in {_META} needs {shape} (weights of another architecture?)")
    return arrays


def load_model(path: str | os.PathLike, *,
               architecture: RNNArchitecture | None = None) -> tuple[RNNBank, dict[str, Any]]:
    """Load a model directory written by :func:`save_model`.

    Parameters
    ----------
    path
        The model directory.
    architecture
        If given, the model must be of this architecture.

    Returns
    -------
    bank, metadata
        The bank and the parsed ``model.json``.

    Raises
    ------
    ValueError
        ``"model <dir>: <problem>"`` on one line: the directory or a file missing, invalid or
        truncated JSON or weights, weights that do not match the JSON, arrays of the wrong
        shape, or another architecture than ``architecture``.
    """
    where = Path(path)
    try:
        if not where.is_dir():
            raise _ModelError("no such model directory")
        meta = _read_meta(where)
        try:
            arch = RNNArchitecture.from_dict(meta["architecture"])
        except ValueError as exc:
            raise _ModelError(f"{_META}: invalid architecture: {exc}") from None
        if architecture is not None and arch != architecture:
            raise _ModelError(f"the model is of another architecture ({arch.to_dict()}) than "
                              f"the one expected ({architecture.to_dict()})")
        arrays = _read_arrays(where, meta, arch)
        try:
            bank = RNNBank(arch, arrays["weights"], input_offset=arrays["input_offset"],
                           input_scale=arrays["input_scale"])
        except ValueError as exc:
            raise _ModelError(f"{_WEIGHTS}: {exc}") from None
    except _ModelError as exc:
        message = " ".join(str(exc).split())  # one line, whatever the underlying error said
        raise ValueError(f"model {where}: {message}") from None
    return bank, meta
