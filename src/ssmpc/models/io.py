"""Model files: one ``.npz`` archive, no pickle.

Layout: member ``manifest`` is a JSON string (a 0-d unicode array) with ``format``
(``"ssmpc-model"``), ``schema_version``, ``kind`` (``ssm``/``koopman``/``cc``/``input_path``;
the shared input path names its inner kind in ``config["inner"]`` and ``summary["inner_kind"]``), ``config``
(hyper-parameters), ``values`` (fitted scalars and lists), ``summary``, ``arrays`` (name ->
SHA-256 of the array's bytes). Every other member is a fitted array named ``a:<name>``. The
archive is read with ``allow_pickle=False``; a wrong version, a missing array or a checksum
mismatch raises :class:`ModelFormatError`. A kind whose hyper-parameters changed reads earlier
versions' files through its ``upgrade_config`` and ``load_fitted`` (the SSM's own input lag, creep
states and |u| features, now the shared input path's: :mod:`ssmpc.models.ssm.files`).
"""

from __future__ import annotations

import hashlib
import importlib
import inspect
import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from ssmpc.datasets.io import ARCHIVE_ERRORS, atomic_path
from ssmpc.models.base import SurrogateModel

__all__ = [
    "MODEL_KINDS",
    "MODEL_SCHEMA_VERSION",
    "ModelFormatError",
    "save_model",
    "load_model",
    "model_class",
]

MODEL_SCHEMA_VERSION = 1
FORMAT_NAME = "ssmpc-model"
#: kind -> "module:Class". A new surrogate registers itself here.
MODEL_KINDS: dict[str, str] = {
    "ssm": "ssmpc.models.ssm:SSMModel",
    "koopman": "ssmpc.models.koopman:KoopmanModel",
    "cc": "ssmpc.models.constant_curvature:ConstantCurvatureModel",
    # the shared input path around any of the kinds above (config `inner` names the inner kind)
    "input_path": "ssmpc.models.input_path:InputPathModel",
}


class ModelFormatError(ValueError):
    """A model file is malformed, tampered with, or of an unknown version."""


def model_class(kind: str) -> type[SurrogateModel]:
    """The estimator class registered for ``kind``."""
    if kind not in MODEL_KINDS:
        raise ValueError(f"model kind must be one of {sorted(MODEL_KINDS)}; received {kind!r}")
    module, name = MODEL_KINDS[kind].split(":")
    return getattr(importlib.import_module(module), name)


def _digest(array: np.ndarray) -> str:
    array = np.ascontiguousarray(array)
    return hashlib.sha256(str(array.dtype).encode() + str(array.shape).encode() + array.tobytes()).hexdigest()


def save_model(path: str | os.PathLike[str], model: SurrogateModel) -> Path:
    """Write a fitted model to ``path`` (a ``.npz`` file), atomically."""
    model._check_fitted()
    values, arrays = model.fitted_arrays()
    arrays = {name: np.asarray(value) for name, value in arrays.items()}
    for name, array in arrays.items():
        if array.dtype == object:
            raise TypeError(f"fitted array `{name}` has dtype object; model files hold numeric arrays only")
    manifest = {
        "format": FORMAT_NAME,
        "schema_version": MODEL_SCHEMA_VERSION,
        "kind": model.kind,
        "config": model.get_config(),
        "values": values,
        "summary": model.summary(),
        "input_delay": int(model.input_delay_),
        "arrays": {name: _digest(array) for name, array in arrays.items()},
    }
    text = json.dumps(
        manifest, sort_keys=True, default=lambda v: v.item() if isinstance(v, np.generic) else str(v)
    )
    path = Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"model files end in .npz; received {path.name!r}")
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as handle:
            members = {"manifest": np.array(text), **{f"a:{k}": v for k, v in arrays.items()}}
            np.savez(handle, **members)  # type: ignore[arg-type]  # numpy's stub types **kwds as allow_pickle
    return path


def read_manifest(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The checked manifest of a model file."""
    return _read(Path(path))[0]


def _read(path: Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    if not path.exists():
        raise FileNotFoundError(f"model file not found: {path}")
    if path.is_dir():
        raise ModelFormatError(f"{path}: is a directory, not a model file")
    if not zipfile.is_zipfile(path):
        raise ModelFormatError(
            f"{path}: not a readable model file (expected an NPZ archive written by `ssmpc fit`; "
            "the file is truncated or of another format)"
        )
    try:
        with np.load(path, allow_pickle=False) as archive:
            members = {name: archive[name] for name in archive.files}
    except ARCHIVE_ERRORS as error:
        raise ModelFormatError(f"{path}: not a readable model file ({error})") from error
    if "manifest" not in members:
        raise ModelFormatError(f"{path}: member `manifest` is missing; not an ssmpc model file")
    try:
        manifest = json.loads(str(members.pop("manifest")))
    except json.JSONDecodeError as error:
        raise ModelFormatError(f"{path}: `manifest` is not valid JSON ({error})") from error
    if not isinstance(manifest, dict):
        raise ModelFormatError(
            f"{path}: `manifest` must be a JSON object; received {type(manifest).__name__}"
        )
    for key, kind in (("config", dict), ("values", dict), ("arrays", dict)):
        if key in manifest and not isinstance(manifest[key], kind):
            raise ModelFormatError(
                f"{path}: manifest `{key}` must be a JSON object; received {type(manifest[key]).__name__}"
            )
    if manifest.get("format") != FORMAT_NAME:
        raise ModelFormatError(
            f"{path}: `format` must be {FORMAT_NAME!r}; received {manifest.get('format')!r}"
        )
    if manifest.get("schema_version") != MODEL_SCHEMA_VERSION:
        raise ModelFormatError(
            f"{path}: `schema_version` must be {MODEL_SCHEMA_VERSION}; received "
            f"{manifest.get('schema_version')!r} (written by another version of ssmpc)"
        )
    arrays = {}
    for name, digest in manifest.get("arrays", {}).items():
        key = f"a:{name}"
        if key not in members:
            raise ModelFormatError(f"{path}: array `{name}` listed in the manifest is missing")
        if _digest(members[key]) != digest:
            raise ModelFormatError(f"{path}: array `{name}` does not match its checksum (damaged or edited)")
        if members[key].dtype.kind not in "biuf":
            raise ModelFormatError(
                f"{path}: array `{name}` must be numeric (bool, int or float); "
                f"received dtype {members[key].dtype}"
            )
        if members[key].dtype.kind == "f" and np.any(np.isinf(members[key])):
            raise ModelFormatError(f"{path}: array `{name}` must not hold inf")
        arrays[name] = members[key]
    return manifest, arrays


def load_model(path: str | os.PathLike[str], kind: str | None = None) -> SurrogateModel:
    """Read a model file written by :func:`save_model`; ``kind`` optionally demands a kind."""
    path = Path(path)
    manifest, arrays = _read(path)
    found = manifest.get("kind")
    if not isinstance(found, str) or found not in MODEL_KINDS:
        raise ModelFormatError(f"{path}: `kind` must be one of {sorted(MODEL_KINDS)}; received {found!r}")
    if kind is not None and found != kind:
        raise ModelFormatError(f"{path}: expected a {kind!r} model; received a {found!r} model")
    cls = model_class(found)
    try:
        config = cls.upgrade_config(manifest.get("config", {}))
    except ValueError as error:
        raise ModelFormatError(f"{path}: cannot rebuild the {found} model ({error})") from error
    parameters = inspect.signature(cls).parameters
    known = set(parameters)
    open_ended = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters.values())
    unknown = [] if open_ended else sorted(set(config) - known)
    if unknown:
        raise ModelFormatError(
            f"{path}: unknown hyper-parameter(s) {unknown} in `config` of a {found} model; expected some of "
            f"{sorted(known)} (written by another version of ssmpc?)"
        )
    try:
        model = cls(**config)
        model.load_fitted(manifest.get("values", {}), arrays)
        delay = manifest.get("input_delay", 0)
        if not (isinstance(delay, int) and delay >= 0):
            raise ValueError(f"`input_delay` must be an integer >= 0; received {delay!r}")
        model.input_delay_ = delay
    except (TypeError, KeyError, ValueError) as error:
        raise ModelFormatError(f"{path}: cannot rebuild the {found} model ({error})") from error
    return model
