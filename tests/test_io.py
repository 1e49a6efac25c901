import dataclasses
import json
import os
import pickle
import zipfile

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_train import _fast, _host, _leaves_close, _leaves_equal

from apnjax import config, fields, storage, training


@pytest.fixture(scope="module")
def result():
    return training.train(_fast(), seeds=2, progress=False)


def test_load_gives_back_the_result_bit_for_bit(result, tmp_path):
    path = tmp_path / "run.apnjax"
    storage.save(result, path)
    loaded = storage.load(path)
    assert isinstance(loaded, training.TrainResult)
    _leaves_equal(_host((result.state, result.curves, result.greedy)),
                  _host((loaded.state, loaded.curves, loaded.greedy)))
    assert jax.tree.structure(loaded.config) == jax.tree.structure(result.config)
    assert jax.tree.leaves(loaded.config) == jax.tree.leaves(result.config)
    np.testing.assert_array_equal(loaded.wall_seconds, result.wall_seconds)
    assert loaded.wall_seconds.dtype == np.float64
    assert isinstance(loaded.state.key, jax.Array)
    assert jax.dtypes.issubdtype(loaded.state.key.dtype, jax.dtypes.prng_key)


def test_resume_from_a_saved_run_equals_the_uninterrupted_run(result, tmp_path):
    part = training.train(_fast(), seeds=2, progress=False, stop_after=2)
    storage.save(part, tmp_path / "part.apnjax")
    finished = training.resume(storage.load(tmp_path / "part.apnjax"), progress=False)
    assert len(finished.wall_seconds) == 2 and np.all(np.diff(finished.wall_seconds) > 0)
    _leaves_equal(_host((finished.state, finished.curves, finished.greedy)),
                  _host((result.state, result.curves, result.greedy)))


def test_save_is_atomic_and_a_failed_save_keeps_the_old_file(result, tmp_path, monkeypatch):
    path = tmp_path / "run.apnjax"
    storage.save(result, path)
    storage.save(result, path)  # replacing an existing file
    before = path.read_bytes()
    # A field made of a local function has no import name: refused before anything is written.
    local = fields.from_callable(lambda r: jnp.zeros_like(r))
    unsavable = result._replace(
        config=dataclasses.replace(result.config,
                                   env=dataclasses.replace(result.config.env, field=local)))
    with pytest.raises(ValueError, match="importable"):
        storage.save(unsavable, path)
    # A crash half-way through writing leaves the old file and no temporary one.
    written = []

    def crash(self, name, data, *args, **kwargs):
        written.append(name)
        if len(written) == 2:
            raise OSError("disk full")
        return original(self, name, data, *args, **kwargs)

    original = zipfile.ZipFile.writestr
    monkeypatch.setattr(zipfile.ZipFile, "writestr", crash)
    with pytest.raises(OSError, match="disk full"):
        storage.save(result, path)
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["run.apnjax"]


def flow_of_a_module_function(r):
    return jnp.stack([0.1 * r[1], jnp.zeros_like(r[0])])


def test_a_config_with_an_importable_user_function_round_trips(tmp_path):
    base = _fast()
    cfg = dataclasses.replace(base, env=dataclasses.replace(
        base.env, field=fields.from_callable(flow_of_a_module_function)))
    result = training.train(cfg, seeds=1, progress=False, stop_after=cfg.curve_every)
    storage.save(result, tmp_path / "f.apnjax")
    loaded = storage.load(tmp_path / "f.apnjax")
    assert loaded.config.env.field.fn is flow_of_a_module_function


def test_load_and_save_reject_what_they_do_not_know(result, tmp_path):
    old = tmp_path / "old.pkl"
    old.write_bytes(pickle.dumps({"format": "apnjax.TrainResult", "version": 1}))
    with pytest.raises(ValueError, match="older apnjax .format version 1"):
        storage.load(old)
    junk = tmp_path / "junk.apnjax"
    junk.write_bytes(b"not a zip at all")
    with pytest.raises(ValueError, match="junk.apnjax.*not a readable"):
        storage.load(junk)
    with pytest.raises(ValueError, match="not a readable"):
        storage.load(tmp_path / "missing.apnjax")
    with pytest.raises(TypeError, match="TrainResult"):
        storage.save({"params": np.zeros(3)}, tmp_path / "x")


def test_a_truncated_or_corrupted_file_or_another_version_is_named(result, tmp_path):
    path = tmp_path / "run.apnjax"
    storage.save(result, path)
    whole = path.read_bytes()
    (tmp_path / "cut.apnjax").write_bytes(whole[: len(whole) // 2])
    with pytest.raises(ValueError, match="cut.apnjax.*truncated or damaged"):
        storage.load(tmp_path / "cut.apnjax")
    damaged = bytearray(whole)
    middle = len(damaged) // 2
    damaged[middle:middle + 64] = bytes(64)  # zeros inside the arrays: the CRC catches it
    (tmp_path / "bad.apnjax").write_bytes(bytes(damaged))
    with pytest.raises(ValueError, match="bad.apnjax"):
        storage.load(tmp_path / "bad.apnjax")
    with zipfile.ZipFile(path) as archive:
        meta = json.loads(archive.read("meta.json"))
        arrays = archive.read("arrays.msgpack")
    meta["version"] = 99
    with zipfile.ZipFile(tmp_path / "future.apnjax", "w") as archive:
        archive.writestr("meta.json", json.dumps(meta))
        archive.writestr("arrays.msgpack", arrays)
    with pytest.raises(ValueError, match="format version 99"):
        storage.load(tmp_path / "future.apnjax")


def test_a_result_with_a_gridded_field_round_trips(tmp_path):
    base = _fast()
    x_min, x_max, y_min, y_max = base.env.domain
    x, y = np.linspace(x_min, x_max, 7), np.linspace(y_min, y_max, 5)
    field = fields.from_grid(0.1 * np.ones((7, 5)), np.zeros((7, 5)), x, y)
    cfg = dataclasses.replace(base, env=dataclasses.replace(base.env, field=field))
    result = training.train(cfg, seeds=1, progress=False)
    path = tmp_path / "grid.apnjax"
    storage.save(result, path)
    loaded = storage.load(path)
    assert isinstance(loaded.config.env.field, fields.GridField)
    np.testing.assert_array_equal(loaded.config.env.field.values, field.values)
    _leaves_equal(_host(result.state), _host(loaded.state))
    umask = os.umask(0)
    os.umask(umask)
    assert os.stat(path).st_mode & 0o777 == 0o666 & ~umask


def test_train_checkpoints_every_n_updates_keeps_the_newest_and_resumes_from_the_folder(
        result, tmp_path):
    folder = tmp_path / "ckpt"
    cfg = _fast(n_updates=10)
    whole = training.train(cfg, seeds=2, progress=False)
    part = training.train(cfg, seeds=2, progress=False, stop_after=8, checkpoint_dir=folder,
                          checkpoint_every=2)
    # Checkpoints at 2, 4, 6, 8: the newest three are kept, the last equals the result.
    assert [p.name for p in storage.checkpoints(folder)] == [
        "update-00000004.apnjax", "update-00000006.apnjax", "update-00000008.apnjax"]
    _leaves_equal(_host(storage.load(storage.latest_checkpoint(folder)).state),
                  _host(part.state))
    finished = training.resume(folder, progress=False)
    assert storage.latest_checkpoint(folder).name == "update-00000010.apnjax"
    _leaves_equal(_host((finished.state, finished.curves)), _host((whole.state, whole.curves)))


def test_checkpoint_arguments_are_checked_before_training(tmp_path):
    with pytest.raises(ValueError, match="multiple of curve_every"):
        training.train(_fast(), seeds=1, progress=False, checkpoint_dir=tmp_path,
                       checkpoint_every=3)
    with pytest.raises(ValueError, match="needs a checkpoint_dir"):
        training.train(_fast(), seeds=1, progress=False, checkpoint_every=2)
    training.train(_fast(), seeds=1, progress=False, checkpoint_dir=tmp_path / "a")
    with pytest.raises(ValueError, match="already holds checkpoints"):
        training.train(_fast(), seeds=1, progress=False, checkpoint_dir=tmp_path / "a")
    with pytest.raises(ValueError, match="no checkpoint"):
        training.resume(tmp_path, progress=False)


def test_a_class_that_moved_since_the_file_was_written_still_loads(result, tmp_path):
    path = tmp_path / "run.apnjax"
    storage.save(result, path)
    with zipfile.ZipFile(path) as archive:
        meta = archive.read("meta.json").decode()
        arrays = archive.read("arrays.msgpack")
    # As if written when TrainConfig lived in a module that no longer exists.
    moved = meta.replace('"apnjax.config:TrainConfig"', '"apnjax.old_config:TrainConfig"')
    assert moved != meta
    with zipfile.ZipFile(tmp_path / "moved.apnjax", "w") as archive:
        archive.writestr("meta.json", moved)
        archive.writestr("arrays.msgpack", arrays)
    loaded = storage.load(tmp_path / "moved.apnjax")
    assert type(loaded.config).__name__ == "TrainConfig"
    gone = meta.replace('"apnjax.config:TrainConfig"', '"apnjax.config:NoSuchConfig"')
    with zipfile.ZipFile(tmp_path / "gone.apnjax", "w") as archive:
        archive.writestr("meta.json", gone)
        archive.writestr("arrays.msgpack", arrays)
    with pytest.raises(ValueError, match=r"gone.apnjax.*written by apnjax 0\.1\.0"):
        storage.load(tmp_path / "gone.apnjax")


@pytest.mark.parametrize(("recipe", "algorithm"), [("fast", "PPO"), ("paper", "EpisodicA2C")])
def test_a_format_2_file_loads_into_the_algorithm_of_its_mode(recipe, algorithm):
    # Written by apnjax before the algorithms had their own classes (a flat TrainConfig with
    # a mode) from 2 updates of 2 seeds of tests/test_train.py's tiny configurations.
    old = storage.load(os.path.join(os.path.dirname(__file__), "data",
                                    f"format2-{recipe}.apnjax"))
    assert type(old.config.algorithm).__name__ == algorithm
    expected = {"fast": dict(n_envs=8, n_steps=4, clip_eps=0.2, n_epochs=2, row_updates="lazy"),
                "paper": dict(episodes_per_update=2, episode_slots=1, row_updates="dense")}
    for name, value in expected[recipe].items():
        assert getattr(old.config.algorithm, name) == value
    # Today's code trains that configuration to the same parameters and curves: to rounding,
    # since XLA's CPU code (its vector width, hence its sums' order) follows the processor,
    # and the file was written on another one (1-ulp differences measured on an AMD EPYC).
    again = training.train(old.config, seeds=2, progress=False)
    assert old.state.best is None  # saved before training kept its best greedy policy
    _leaves_close(_host((old.state, old.curves)),
                  _host((again.state._replace(best=None), again.curves)))
    with pytest.raises(ValueError, match="saved before training kept its best"):
        _ = old.best_params
    if recipe != "fast":  # one resume shows it (each compiles a program of its own)
        return
    # Resumed, it keeps the best greedy policy of the curve points from then on.
    done = int(old.state.update[0])
    more = config.replace(old.config, n_updates=done + 2 * old.config.curve_every)
    longer = training.resume(old._replace(config=more), progress=False)
    times = np.asarray(longer.curves.greedy_time)[:, -2:]
    np.testing.assert_array_equal(np.asarray(longer.state.best.time), times.min(axis=1))
