"""apnjax.refine: coarse-to-fine training starts the fine agent from the coarse one."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_train import SMALL, _fast, _leaves_close, _paper

import apnjax
from apnjax import env, training
from apnjax.agents import cell_batch
from apnjax.refinement import parent_cells, prolong, refined_env, scaled_env
from apnjax.training import TrainResult


def test_every_fine_cell_maps_to_the_coarse_cell_that_holds_it():
    fine = refined_env(SMALL, 2)
    assert fine.resolution == (26, 26) and fine.max_steps == 2 * SMALL.max_steps
    assert float(fine.dt) == pytest.approx(SMALL.dt / 2)
    assert float(fine.target_radius) == pytest.approx(SMALL.target_radius / 2)
    parents = parent_cells(SMALL, fine)
    points = jax.random.uniform(jax.random.key(0), (5000, 2)) * 1.3
    np.testing.assert_array_equal(parents[np.asarray(env.cell_index(points, fine))],
                                  env.cell_index(points, SMALL))
    # Each coarse cell holds factor^2 fine cells.
    np.testing.assert_array_equal(np.bincount(parents, minlength=SMALL.n_cells), 4)


def test_prolonged_networks_compute_the_coarse_networks_on_every_fine_cell():
    cfg = _fast()
    nets = cell_batch.networks_for(cfg)
    fine_cfg = dataclasses.replace(cfg, env=refined_env(cfg.env, 3))
    fine_nets = cell_batch.networks_for(fine_cfg)
    parents = parent_cells(cfg.env, fine_cfg.env)
    for coarse, fine_module in ((nets.actor, fine_nets.actor), (nets.critic, fine_nets.critic)):
        variables = coarse.init(jax.random.key(1), jnp.int32(0))
        fine_variables = prolong(variables, parents)
        all_fine = jnp.arange(fine_cfg.env.n_cells)
        np.testing.assert_allclose(fine_module.apply(fine_variables, all_fine),
                                   coarse.apply(variables, jnp.asarray(parents)), rtol=1e-6)


@pytest.fixture(scope="module")
def coarse():
    """Two seeds of test_train's fast configuration (a program test_train compiles too). The
    tests below refine it by 2 for 2 updates, so that they share one fine program as well."""
    return apnjax.train(_fast(), seeds=2, progress=False)


def test_a_refined_run_starts_from_the_coarse_parameters(coarse):
    # With learning rates of 1e-20 training leaves the networks where they start.
    frozen = coarse._replace(config=apnjax.config.replace(coarse.config, actor_lr=1e-20,
                                                           critic_lr=1e-20))
    fine = apnjax.refine(frozen, factor=2, n_updates=2, progress=False)
    assert fine.config.env.resolution == (26, 26)
    assert float(fine.config.algorithm.discount) == pytest.approx(
        coarse.config.algorithm.discount ** 0.5)
    parents = parent_cells(coarse.config.env, fine.config.env)
    expected = prolong(coarse.state.actor.params, parents)
    for got, want in zip(jax.tree.leaves(fine.state.actor.params), jax.tree.leaves(expected),
                         strict=True):
        np.testing.assert_allclose(got, want, atol=1e-6)
    assert np.asarray(fine.curves.update)[0, -1] == 2
    jax.tree.map(np.asarray, (coarse.state.actor, coarse.state.critic))  # left intact
    # policy="best" starts the fine actor from the kept best actor instead (here one made
    # unlike the final actor), the critic still from the final critic.
    kept = jax.tree.map(lambda x: x + 0.5, coarse.state.actor.params)
    marked = frozen._replace(state=frozen.state._replace(
        best=training.BestGreedy(kept, coarse.state.best.time, coarse.state.best.update)))
    from_best = apnjax.refine(marked, factor=2, n_updates=2, progress=False, policy="best")
    for got, want in zip(jax.tree.leaves(from_best.state.actor.params),
                         jax.tree.leaves(prolong(kept, parents)), strict=True):
        np.testing.assert_allclose(got, want, atol=1e-6)
    _leaves_close(from_best.state.critic.params, fine.state.critic.params)
    with pytest.raises(ValueError, match="policy must be one of"):
        apnjax.refine(marked, factor=2, progress=False, policy="last")


def test_refine_applies_changes_to_the_fine_run_after_its_own(coarse):
    # The changes are leaves of the configuration: the fine program is the test above's.
    fine = apnjax.refine(coarse, factor=2, n_updates=2, progress=False, actor_lr=1e-3,
                         discount=0.95)
    assert fine.config.algorithm.actor_lr == 1e-3
    # A discount given by hand is taken as it is, not rescaled to the finer step.
    assert fine.config.algorithm.discount == 0.95
    assert fine.config.algorithm.gae_lambda == pytest.approx(
        coarse.config.algorithm.gae_lambda ** 0.5)
    with pytest.raises(ValueError, match="no_such_field"):
        apnjax.refine(coarse, progress=False, no_such_field=1)
    with pytest.raises(ValueError, match="cannot change actor_hidden"):
        apnjax.refine(coarse, progress=False, actor_hidden=(8,))


def test_refine_refuses_the_paper_critic_and_bad_factors():
    # Refused from the configuration alone, before any of the result's arrays is read.
    empty = TrainResult(*[None] * len(TrainResult._fields))
    paper = empty._replace(config=_paper(critic_hidden=None))
    with pytest.raises(ValueError, match="critic of fixed width"):
        apnjax.refine(paper, progress=False)
    with pytest.raises(ValueError, match="factor must be an integer >= 2"):
        refined_env(SMALL, 1)


def test_a_scaled_environment_is_the_coarse_level_that_refine_halves():
    preset_env = apnjax.preset("linear-I").env
    coarse = scaled_env(preset_env, 2)
    assert coarse.resolution == (26, 26) and coarse.max_steps == preset_env.max_steps // 2
    assert float(coarse.dt) == pytest.approx(2 * preset_env.dt)
    assert float(coarse.target_radius) == pytest.approx(2 * preset_env.target_radius)
    assert coarse.domain == preset_env.domain and coarse.substeps >= 1
    # Scaling by 1/2 is refining by 2; cell_factor refines the cells alone.
    half, refined = scaled_env(SMALL, 0.5), refined_env(SMALL, 2)
    for name in ("resolution", "max_steps", "dt", "target_radius"):
        assert getattr(half, name) == pytest.approx(getattr(refined, name))
    assert scaled_env(SMALL, 1, cell_factor=2).resolution == (26, 26)
    with pytest.raises(ValueError, match="step_factor must be"):
        scaled_env(SMALL, 0)
