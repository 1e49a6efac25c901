"""Saving and loading training results, alone, as checkpoints of a running training, or in a
runs directory.

``save(result, path)`` writes the whole ``TrainResult`` -- parameters, optimiser states, the
PRNG keys, the config and the curves -- so that ``load(path)`` gives back the same arrays bit
for bit and ``apnjax.resume(load(path))`` continues exactly where training stopped.

The file is a zip archive of two members: ``meta.json`` (the format and its version, the
apnjax version that wrote it, and the structure of the result: every class by its import
name, every static value, every config value) and ``arrays.msgpack`` (the arrays, by
``flax.serialization``). No pickle: loading rebuilds only apnjax, optax and flax classes by
name, so a file written before a class moved says which version wrote it instead of failing
obscurely. A config holding a user function (``fields.from_callable``) stores the
function's import name and can be loaded where it imports. Files are written to a
temporary file beside ``path`` and moved into place with ``os.replace``: an interrupted save
never leaves a truncated file.

Checkpoints: ``write_checkpoint(result, folder)`` saves ``folder/update-NNNNNNNN.apnjax`` and
keeps the last ``keep``; ``latest_checkpoint(folder)`` finds the newest.
"""

from __future__ import annotations

import dataclasses
import importlib
import io
import json
import os
import re
import tempfile
import zipfile
from collections.abc import Callable
from pathlib import Path

import jax
import numpy as np
from flax import serialization

from apnjax.presets import PRESETS, WORLDS
from apnjax.sharding import is_key

_FORMAT = "apnjax.TrainResult"
_VERSION = 3
# Version 2 (apnjax before the algorithms got their own classes) had a flat TrainConfig with
# a mode; loading one moves its settings into the algorithm of that mode.
_MIGRATED_VERSIONS = (2,)
_META, _ARRAYS = "meta.json", "arrays.msgpack"
# Classes a result is rebuilt from: only these packages' (a user function may come from
# anywhere, as with any saved reference to code).
_TRUSTED_MODULES = ("apnjax", "optax", "flax", "jax")


def _import_name(obj) -> str:
    return f"{obj.__module__}:{obj.__qualname__}"


def _resolve(name: str, *, trusted: bool = True):
    module, _, qualname = name.partition(":")
    if trusted and module.split(".")[0] not in _TRUSTED_MODULES:
        raise ValueError(f"refusing to rebuild {name}: not an apnjax, optax or flax class")
    try:
        obj = importlib.import_module(module)
        for part in qualname.split("."):
            obj = getattr(obj, part)
        return obj
    except (ImportError, AttributeError):
        # An apnjax class that moved to another module since the file was written is found
        # by its name.
        moved = _apnjax_classes().get(qualname) if module.split(".")[0] == "apnjax" else None
        if moved is None:
            raise
        return moved


def _apnjax_classes() -> dict:
    """Every class defined in an apnjax module, by qualified name."""
    import inspect
    import pkgutil

    import apnjax

    found = {}
    for info in pkgutil.walk_packages(apnjax.__path__, prefix="apnjax."):
        if info.name.endswith("__main__"):  # importing it would run the command line
            continue
        try:
            module = importlib.import_module(info.name)
        except ImportError:  # an optional extra's adapter (gymnax, gymnasium) not installed
            continue
        for _, cls in inspect.getmembers(module, inspect.isclass):
            if cls.__module__ == module.__name__:
                found[cls.__qualname__] = cls
    return found


def _encode(x, arrays: list):
    """A JSON-able description of ``x``; its arrays are appended to ``arrays``."""
    def array(value, **tags):
        arrays.append(np.asarray(value))
        return {"array": len(arrays) - 1, **tags}

    if is_key(x):
        return array(jax.random.key_data(x), key=str(jax.random.key_impl(x)))
    if isinstance(x, jax.Array):
        return array(x, jax=True)
    if isinstance(x, (np.ndarray, np.generic)):
        return array(x, scalar=isinstance(x, np.generic))
    if x is None or isinstance(x, (bool, int, float, str)):
        return x
    if isinstance(x, tuple) and hasattr(x, "_fields"):
        return {"namedtuple": _import_name(type(x)), "items": [_encode(v, arrays) for v in x]}
    if isinstance(x, (tuple, list)):
        return {type(x).__name__: [_encode(v, arrays) for v in x]}
    if isinstance(x, dict):
        return {"dict": [[str(k), _encode(v, arrays)] for k, v in x.items()]}
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {"dataclass": _import_name(type(x)),
                "fields": {f.name: _encode(getattr(x, f.name), arrays)
                           for f in dataclasses.fields(x)}}
    if callable(x):
        name = _import_name(x)
        try:
            found = _resolve(name, trusted=False)
        except (ImportError, AttributeError):
            found = None
        if found is not x:
            raise ValueError(f"cannot save {name}: a function in a config must be importable "
                             "by its module and name (define it at a module's top level)")
        return {"callable": name}
    raise TypeError(f"cannot save a {type(x).__name__} in a training result")


def _decode(spec, arrays: dict):
    if not isinstance(spec, dict):
        return spec
    if "array" in spec:
        value = arrays[str(spec["array"])]
        if "key" in spec:
            return jax.random.wrap_key_data(value, impl=spec["key"])
        if spec.get("jax"):
            return jax.numpy.asarray(value)
        return value[()] if spec.get("scalar") else value
    if "namedtuple" in spec:
        return _resolve(spec["namedtuple"])(*(_decode(v, arrays) for v in spec["items"]))
    if "tuple" in spec:
        return tuple(_decode(v, arrays) for v in spec["tuple"])
    if "list" in spec:
        return [_decode(v, arrays) for v in spec["list"]]
    if "dict" in spec:
        return {k: _decode(v, arrays) for k, v in spec["dict"]}
    if "dataclass" in spec:
        cls = _resolve(spec["dataclass"])
        # Rebuilt as saved, without running the input checks again (they passed when the
        # result was made, and automatic choices such as substeps are already resolved).
        obj = object.__new__(cls)
        for name, value in spec["fields"].items():
            object.__setattr__(obj, name, _decode(value, arrays))
        return obj
    if "callable" in spec:
        return _resolve(spec["callable"], trusted=False)
    raise ValueError(f"unknown entry {sorted(spec)} in a saved result")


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
        TypeError: ``result`` is not a ``TrainResult``, or holds something unsavable.
        ValueError: the file cannot be written, or the config holds a function that is not
            importable by name.
    """
    from apnjax import __version__
    from apnjax.training import TrainResult

    if not isinstance(result, TrainResult):
        raise TypeError(f"save expects an apnjax TrainResult, got {type(result).__name__}")
    arrays: list = []
    structure = _encode(tuple(result), arrays)
    meta = {"format": _FORMAT, "version": _VERSION, "apnjax": __version__, "result": structure}
    blob = serialization.msgpack_serialize({str(i): a for i, a in enumerate(arrays)})

    def write(temporary: str) -> None:
        with open(temporary, "wb") as file:
            with zipfile.ZipFile(file, "w", zipfile.ZIP_STORED) as archive:
                archive.writestr(_META, json.dumps(meta))
                archive.writestr(_ARRAYS, blob)
            file.flush()
            os.fsync(file.fileno())

    atomic_write(path, write)


def _read(path) -> tuple[dict, bytes]:
    name = os.fspath(path)
    try:
        with open(path, "rb") as file:
            head = file.read(2)
            file.seek(0)
            if head[:1] == b"\x80":  # a pickle: the format of apnjax before this one
                raise ValueError(f"{name!r} was written by an older apnjax (format version 1, "
                                 "a pickle); this apnjax reads version "
                                 f"{_VERSION}: load it with apnjax 0.1.0 or train again")
            with zipfile.ZipFile(io.BytesIO(file.read())) as archive:
                meta = json.loads(archive.read(_META))
                blob = archive.read(_ARRAYS)
    except ValueError:
        raise
    except (OSError, zipfile.BadZipFile, KeyError, EOFError, UnicodeDecodeError) as error:
        raise ValueError(f"{name!r} is not a readable apnjax training result "
                         f"(truncated or damaged?): {error}") from error
    if not isinstance(meta, dict) or meta.get("format") != _FORMAT:
        raise ValueError(f"{name!r} is not an apnjax training result")
    if meta.get("version") not in (_VERSION, *_MIGRATED_VERSIONS):
        raise ValueError(f"{name!r} has format version {meta.get('version')} (written by "
                         f"apnjax {meta.get('apnjax')}); this apnjax reads version {_VERSION}")
    return meta, blob


def _from_version_2(spec):
    """The structure of a version-2 result with its flat ``TrainConfig`` (``mode``, the
    algorithm's settings beside ``env``) turned into today's (``algorithm``)."""
    from apnjax.agents import PPO, EpisodicA2C

    if isinstance(spec, list):
        return [_from_version_2(item) for item in spec]
    if not isinstance(spec, dict):
        return spec
    if spec.get("dataclass") != "apnjax.config:TrainConfig":
        return {key: _from_version_2(value) for key, value in spec.items()}
    old = dict(spec["fields"])
    old["episode_slots"] = old.pop("paper_slots", 1)
    algorithm = EpisodicA2C if old.pop("mode") == "paper" else PPO
    own = {f.name for f in dataclasses.fields(algorithm)}
    fields = {name: old.pop(name) for name in ("env", "n_updates", "curve_every")}
    # Settings added since (e.g. ``critic_input``) take their class defaults when decoded.
    fields["algorithm"] = {"dataclass": _import_name(algorithm),
                           "fields": {name: old[name] for name in own if name in old}}
    return {"dataclass": spec["dataclass"], "fields": fields}


def load(path):
    """Reads a ``TrainResult`` written by ``save`` (bit for bit the saved arrays).

    Raises:
        ValueError: the file is missing, truncated or damaged, not an apnjax result, or of
            another format version (the message names the file and the version).
    """
    from apnjax import __version__
    from apnjax.training import TrainResult

    meta, blob = _read(path)
    try:
        arrays = serialization.msgpack_restore(blob)
        structure = meta["result"]
        if meta["version"] == 2:
            structure = _from_version_2(structure)
        return TrainResult(*_decode(structure, arrays))
    except (ValueError, TypeError, KeyError, ImportError, AttributeError) as error:
        raise ValueError(f"{os.fspath(path)!r} (written by apnjax {meta.get('apnjax')}, this is "
                         f"{__version__}) is not a readable apnjax training result: "
                         f"{error}") from error


_CHECKPOINT = re.compile(r"update-(\d{8})\.apnjax")


def checkpoints(folder) -> list[Path]:
    """The checkpoints in ``folder``, oldest first (none if it does not exist)."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    found = [p for p in folder.iterdir() if _CHECKPOINT.fullmatch(p.name)]
    return sorted(found, key=lambda p: int(_CHECKPOINT.fullmatch(p.name).group(1)))


def latest_checkpoint(folder) -> Path:
    """The newest checkpoint in ``folder``.

    Raises:
        ValueError: ``folder`` holds no checkpoint.
    """
    found = checkpoints(folder)
    if not found:
        raise ValueError(f"no checkpoint (update-NNNNNNNN.apnjax) in {os.fspath(folder)!r}")
    return found[-1]


def write_checkpoint(result, folder, *, keep: int = 3) -> Path:
    """Saves ``result`` as ``folder/update-NNNNNNNN.apnjax`` (its update count) atomically and
    deletes all but the newest ``keep`` checkpoints."""
    update = int(np.asarray(result.state.update).ravel()[0])
    path = Path(folder) / f"update-{update:08d}.apnjax"
    save(result, path)
    for old in checkpoints(folder)[:-keep]:
        old.unlink(missing_ok=True)
    return path


# A runs directory holds one sub-directory per preset, named as the preset.
RESULT_FILE = "result.apnjax"


def result_path(runs_dir, name: str) -> Path:
    """Where the training result of preset ``name`` lives in a runs directory.

    Raises:
        ValueError: ``name`` is not a preset.
    """
    if name not in PRESETS + WORLDS:
        raise ValueError(f"unknown preset {name!r}; choose one of "
                         f"{', '.join(PRESETS + WORLDS)}")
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
