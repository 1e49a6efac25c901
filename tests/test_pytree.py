"""apnjax's pytree dataclasses: distinct classes never share a tree structure."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import apnjax
from apnjax import fields
from apnjax._pytree import pytree_dataclass, static


@pytree_dataclass
class _Alpha:
    k: float
    name: str = static(default="a")


@pytree_dataclass
class _Beta:
    k: float
    name: str = static(default="a")


def _analytic_and_grid_fields():
    return [fields.linear(1.0), fields.shear(-0.5), fields.grf(3.0, 1.0, seed=0, n=16),
            fields.taylor_green(1.0), fields.lamb_oseen(1.0, 0.2), fields.cylinder(1.0, 0.5)]


def test_classes_with_the_same_fields_have_different_tree_structures():
    # jax's register_dataclass gives these equal structures with different hashes, so a jit
    # cache could run one class's program on the other after a hash collision.
    alpha = jax.tree_util.tree_structure(_Alpha(1.0))
    beta = jax.tree_util.tree_structure(_Beta(1.0))
    assert alpha != beta
    assert alpha == jax.tree_util.tree_structure(_Alpha(2.0))
    assert alpha != jax.tree_util.tree_structure(_Alpha(1.0, name="b"))


def test_no_two_field_classes_share_a_tree_structure():
    structures = [jax.tree_util.tree_structure(field) for field in _analytic_and_grid_fields()]
    for first, second in itertools.combinations(structures, 2):
        assert first != second


def test_a_cache_keyed_by_structure_tells_the_flows_apart_under_a_hash_collision():
    class SameHash:
        """A key that always collides, as two treedefs did in jit's cache."""

        def __init__(self, treedef):
            self.treedef = treedef

        def __hash__(self):
            return 0

        def __eq__(self, other):
            return self.treedef == other.treedef

    cache = {SameHash(jax.tree_util.tree_structure(fields.linear(1.0))): "linear"}
    assert SameHash(jax.tree_util.tree_structure(fields.shear(1.0))) not in cache


def test_one_jitted_function_evaluates_each_flow_with_its_own_formula():
    @jax.jit
    def at(field, r):
        return field(r)

    r = jnp.array([0.3, 0.2])
    np.testing.assert_allclose(at(fields.linear(1.0), r), [0.3, 0.0], rtol=1e-6)
    np.testing.assert_allclose(at(fields.shear(1.0), r), [0.96, 0.0], rtol=1e-6)


def test_keys_name_the_leaves_and_unflattening_rebuilds_the_instance():
    cfg = apnjax.config.fast(apnjax.preset("linear-I"))
    leaves, treedef = jax.tree_util.tree_flatten(cfg)
    assert jax.tree_util.tree_unflatten(treedef, leaves) == cfg
    paths = [jax.tree_util.keystr(path)
             for path, _ in jax.tree_util.tree_flatten_with_path(fields.shear(-0.5))[0]]
    assert paths == [".k"]


def test_unflattening_runs_the_constructor_checks():
    treedef = jax.tree_util.tree_structure(apnjax.config.fast(apnjax.preset("linear-I")))
    leaves = jax.tree_util.tree_leaves(apnjax.config.fast(apnjax.preset("linear-I")))
    with pytest.raises((TypeError, ValueError)):
        jax.tree_util.tree_unflatten(treedef, [np.nan] * len(leaves))
