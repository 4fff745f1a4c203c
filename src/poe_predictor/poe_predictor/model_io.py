"""Learned models on disk: one .npz file of plain arrays plus JSON metadata, never pickle.

The file holds the predictor's state arrays (get_state) and an entry "__meta__" with a JSON
document: format version, method, shape kind, hyper-parameters, the names, dtypes and shapes of
the arrays and a sha256 checksum over them. load_model refuses (ModelFormatError naming the
file and the problem) a file that is not an npz, is truncated, lacks or has bad metadata, has a
different format version, fails the checksum, or was learned for another method / shape kind
than the caller expects.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from poe_predictor.methods import UnknownMethodError, predictor_class

FORMAT = "pushcell-poe-model"
FORMAT_VERSION = 1
META_KEY = "__meta__"


class ModelFormatError(ValueError):
    """A model file that cannot be used; the message names the file and the problem."""


def _checksum(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(name.encode())
        h.update(str(a.dtype).encode())
        h.update(json.dumps(list(a.shape)).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


def save_model(path: str | os.PathLike, predictor: Any) -> Path:
    """Write predictor.get_state() to path (.npz) atomically; returns the path."""
    arrays, meta = predictor.get_state()
    arrays = {str(k): np.asarray(v) for k, v in arrays.items()}
    for name, a in arrays.items():
        if a.dtype == object:
            raise ModelFormatError(f"{path}: array {name!r} has dtype object (not storable without pickle)")
        if name == META_KEY:
            raise ModelFormatError(f"{path}: array name {META_KEY!r} is reserved")
    document = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "method": predictor.method,
        "shape_kind": meta.get("shape_kind"),
        "hyper_parameters": meta.get("hyper_parameters", {}),
        "meta": meta,
        "arrays": {name: {"dtype": str(a.dtype), "shape": list(a.shape)} for name, a in arrays.items()},
        "sha256": _checksum(arrays),
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    with open(tmp, "wb") as f:
        np.savez(f, **arrays, **{META_KEY: np.array(json.dumps(_jsonable(document)))})
    os.replace(tmp, path)
    return path


def read_model_file(path: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict]:
    """(arrays, metadata document) of a model file, checked; raises ModelFormatError."""
    path = Path(path)
    if not path.is_file():
        raise ModelFormatError(f"{path}: no such model file")
    try:
        with np.load(path, allow_pickle=False) as data:
            names = list(data.files)
            if META_KEY not in names:
                raise ModelFormatError(f"{path}: no {META_KEY} entry (not a PushCell model file)")
            raw_meta = str(data[META_KEY])
            arrays = {name: data[name] for name in names if name != META_KEY}
    except ModelFormatError:
        raise
    except (zipfile.BadZipFile, EOFError) as exc:
        raise ModelFormatError(f"{path}: truncated or corrupt model file ({exc})") from exc
    except ValueError as exc:
        raise ModelFormatError(f"{path}: not an npz model file or it holds pickled objects ({exc})") from exc
    except Exception as exc:
        raise ModelFormatError(f"{path}: unreadable model file ({type(exc).__name__}: {exc})") from exc
    try:
        document = json.loads(raw_meta)
    except json.JSONDecodeError as exc:
        raise ModelFormatError(f"{path}: metadata is not valid JSON ({exc})") from exc
    if not isinstance(document, dict) or document.get("format") != FORMAT:
        raise ModelFormatError(f"{path}: metadata format is not {FORMAT!r}")
    if document.get("format_version") != FORMAT_VERSION:
        raise ModelFormatError(
            f"{path}: format version {document.get('format_version')!r}, this code reads version {FORMAT_VERSION}"
        )
    listed = document.get("arrays", {})
    if set(listed) != set(arrays):
        missing = sorted(set(listed) - set(arrays))
        extra = sorted(set(arrays) - set(listed))
        raise ModelFormatError(f"{path}: arrays do not match the metadata (missing {missing}, unexpected {extra})")
    for name, spec in listed.items():
        a = arrays[name]
        if str(a.dtype) != spec.get("dtype") or list(a.shape) != spec.get("shape"):
            raise ModelFormatError(
                f"{path}: array {name!r} is {a.dtype}{list(a.shape)}, "
                f"metadata says {spec.get('dtype')}{spec.get('shape')}"
            )
    if _checksum(arrays) != document.get("sha256"):
        raise ModelFormatError(f"{path}: checksum mismatch (the file was modified or damaged)")
    return arrays, document


def load_model(
    path: str | os.PathLike, *, expected_method: str | None = None, expected_shape_kind: str | None = None
) -> Any:
    """The predictor stored in path (via its class' from_state); raises ModelFormatError."""
    arrays, document = read_model_file(path)
    method = document.get("method")
    if expected_method is not None and method != expected_method:
        raise ModelFormatError(f"{path}: model of method {method!r}, expected {expected_method!r}")
    kind = document.get("shape_kind")
    if expected_shape_kind is not None and kind != expected_shape_kind:
        raise ModelFormatError(f"{path}: model learned for shape kind {kind!r}, expected {expected_shape_kind!r}")
    try:
        cls = predictor_class(str(method))
    except UnknownMethodError as exc:
        raise ModelFormatError(f"{path}: {exc}") from exc
    try:
        return cls.from_state(arrays, document.get("meta", {}))
    except (KeyError, ValueError, TypeError) as exc:
        raise ModelFormatError(f"{path}: model state does not fit method {method!r} ({exc})") from exc


def model_info(path: str | os.PathLike) -> dict:
    """The metadata document of a model file (checked)."""
    return read_model_file(path)[1]
