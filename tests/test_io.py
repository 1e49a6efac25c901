import dataclasses
import os
import pickle

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_train import _fast, _host, _leaves_equal

from apnjax import fields, storage, training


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


def test_save_is_atomic_and_a_failed_save_keeps_the_old_file(result, tmp_path):
    path = tmp_path / "run.apnjax"
    storage.save(result, path)
    storage.save(result, path)  # replacing an existing file
    before = path.read_bytes()
    # A field made of a local function cannot be pickled: the save fails half-way.
    local = fields.from_callable(lambda r: jnp.zeros_like(r))
    unpicklable = result._replace(
        config=dataclasses.replace(result.config,
                                   env=dataclasses.replace(result.config.env, field=local)))
    with pytest.raises((pickle.PicklingError, AttributeError, TypeError)):
        storage.save(unpicklable, path)
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["run.apnjax"]


def test_load_and_save_reject_what_they_do_not_know(result, tmp_path):
    other = tmp_path / "other.pickle"
    other.write_bytes(pickle.dumps({"hello": 1}))
    with pytest.raises(ValueError, match="not an apnjax training result"):
        storage.load(other)
    with pytest.raises(TypeError, match="TrainResult"):
        storage.save({"params": np.zeros(3)}, tmp_path / "x")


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
