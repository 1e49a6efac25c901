"""Saving and loading training results, alone or in a runs directory.

``save(result, path)`` writes the whole ``TrainResult`` -- parameters, optimiser states, the
PRNG keys, the config and the curves -- so that ``load(path)`` gives back the same arrays bit
for bit and ``apnjax.resume(load(path))`` continues exactly where training stopped. The file
is written to a temporary file beside ``path`` and moved into place with ``os.replace``, so
an interrupted save never leaves a truncated file.

The format is a pickle of NumPy arrays and apnjax's own classes: load only files you trust
(unpickling can run code), and note that a config holding a user function
(``fields.from_callable``) can be saved only if that function is importable by name.
"""

from __future__ import annotations

import os
import pickle
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from apnjax.presets import PRESETS
from apnjax.sharding import is_key

_FORMAT = "apnjax.TrainResult"
_VERSION = 1


class _KeyData(NamedTuple):
    """A typed PRNG key array, stored as its raw data and implementation name."""

    data: np.ndarray
    impl: str


class _DeviceArray(np.ndarray):
    """A JAX array, stored as NumPy (NumPy arrays of the result stay NumPy).

    A view rather than a wrapper: rebuilding the result's dataclasses with these leaves runs
    their input checks, which need array leaves (a GridField checks its values' shape).
    """


def _to_host(x):
    if is_key(x):
        return _KeyData(np.asarray(jax.random.key_data(x)), str(jax.random.key_impl(x)))
    return np.asarray(x).view(_DeviceArray) if isinstance(x, jax.Array) else x


def _to_device(x):
    if isinstance(x, _KeyData):
        return jax.random.wrap_key_data(x.data, impl=x.impl)
    return jax.numpy.asarray(x.view(np.ndarray)) if isinstance(x, _DeviceArray) else x


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path, write: Callable[[str], None]) -> Path:
    """Calls ``write(temporary_name)`` and moves the file into place with ``os.replace``.

    The temporary file sits beside ``path``, so an interrupted write never leaves a truncated
    ``path``; the result gets the permissions of an ordinary new file.

    Args:
        path: the file to write; missing folders are made.
        write: writes the content to the file name it is given.

    Returns:
        ``path`` as a ``Path``.

    Raises:
        ValueError: the file cannot be written (the message names ``path``).
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        handle, temporary = tempfile.mkstemp(prefix=f".{path.name}-", suffix=".tmp",
                                             dir=path.parent)
        os.close(handle)
    except OSError as error:
        raise ValueError(f"cannot write {path}: {error}") from error
    try:
        write(temporary)
        os.chmod(temporary, 0o666 & ~_umask())  # mkstemp makes it private (0600)
        os.replace(temporary, path)
    except BaseException:
        os.unlink(temporary)
        raise
    return path


def save(result, path) -> None:
    """Writes a ``TrainResult`` to ``path`` atomically.

    Args:
        result: the result of ``train``, ``sweep`` (one element) or ``resume``.
        path: the file to write (missing folders are made); an existing file is replaced.

    Raises:
        TypeError: ``result`` is not a ``TrainResult``.
        ValueError: the file cannot be written.
    """
    from apnjax.training import TrainResult

    if not isinstance(result, TrainResult):
        raise TypeError(f"save expects an apnjax TrainResult, got {type(result).__name__}")
    host = jax.tree.map(_to_host, result, is_leaf=is_key)
    payload = {"format": _FORMAT, "version": _VERSION, "result": host}

    def write(temporary: str) -> None:
        with open(temporary, "wb") as file:
            pickle.dump(payload, file, protocol=pickle.HIGHEST_PROTOCOL)
            file.flush()
            os.fsync(file.fileno())

    atomic_write(path, write)


def load(path):
    """Reads a ``TrainResult`` written by ``save``.

    Args:
        path: the file.

    Returns:
        The ``TrainResult``, its arrays as JAX arrays.

    Raises:
        ValueError: the file is not an apnjax result.
    """
    with open(path, "rb") as file:
        payload = pickle.load(file)
    if not isinstance(payload, dict) or payload.get("format") != _FORMAT:
        raise ValueError(f"{os.fspath(path)!r} is not an apnjax training result")
    if payload.get("version") != _VERSION:
        raise ValueError(
            f"{os.fspath(path)!r} has format version {payload.get('version')}; this apnjax "
            f"reads version {_VERSION}"
        )
    return jax.tree.map(_to_device, payload["result"],
                        is_leaf=lambda x: isinstance(x, (_KeyData, _DeviceArray)))


# A runs directory holds one sub-directory per preset, named as the preset.
RESULT_FILE = "result.pkl"


def result_path(runs_dir, name: str) -> Path:
    """Where the training result of preset ``name`` lives in a runs directory.

    Raises:
        ValueError: ``name`` is not a preset.
    """
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    return Path(runs_dir) / name / RESULT_FILE


def save_result(result, runs_dir, name: str) -> Path:
    """Saves a ``TrainResult`` as preset ``name``'s result in ``runs_dir`` (atomically).

    Returns:
        The path of the written file.

    Raises:
        ValueError: unknown preset, or a directory that cannot be created or written.
    """
    path = result_path(runs_dir, name)
    save(result, path)  # makes the folders; raises ValueError naming an unwritable path
    return path


def load_result(runs_dir, name: str):
    """Reads preset ``name``'s ``TrainResult`` from a runs directory.

    Raises:
        ValueError: unknown preset, no result file, or a file that is not a readable apnjax
            training result (the message names the path).
    """
    path = result_path(runs_dir, name)
    if not path.is_file():
        raise ValueError(
            f"no training result for {name} at {path}: train it first "
            f"(apnjax train {name} --out {runs_dir})"
        )
    try:
        result = load(path)
    # Unpickling a damaged file can fail in many ways (EOFError, UnpicklingError, ...):
    # whatever it is, the message names the file.
    except Exception as error:
        raise ValueError(f"{path} is not a readable apnjax training result: {error}") from error
    if not hasattr(result, "greedy") or not hasattr(result, "config"):
        raise ValueError(f"{path} is not a readable apnjax training result")
    return result
