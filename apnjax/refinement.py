"""Coarse-to-fine training: continue a run on a finer discretisation from its policy.

The paper's claim is that the gap left by a learned path comes from the discretisation and
shrinks as it is refined. Training at half the step from scratch finds the target later
(episodes twice as long, four times the cells); ``refine`` instead starts the finer agent from
the coarser one. Both networks begin with a row-lookup table (one row per cell, see
``apnjax.agents.networks``), so prolongation is exact and simple: every fine cell starts with
the row of the coarse cell that holds it, and the fine networks compute at first exactly the
coarse policy and values. The remaining weights are copied; the Adam moments start afresh.
A critic of the position (``critic_input="position"``) is prolonged by interpolation: its
fine nodes' rows are the coarse rows interpolated there, which is again the same function.

    coarse = apnjax.train(config.fast(env), seeds=20)
    fine = apnjax.refine(coarse, factor=2)       # half the step, half the cell width
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from apnjax import _checks, training
from apnjax.agents import networks, optimiser
from apnjax.agents.hyperparameters import VectorisedHyperparameters
from apnjax.config import TrainConfig, replace
from apnjax.env import EnvParams, cell_centers, cell_index

# The fine run's changes that measured best on shear-II and linear-I (BENCHMARKS.md, "Refining
# with Monte-Carlo windows"): GAE lambda 1.0 over rollout windows of 128 steps, which span most
# of a refined episode, in 32 envs (the fast recipe's batch of 4,096 samples). With the
# recipe's 16-step windows nearly every advantage bootstraps from the critic at the window's
# end, and the refined learner stays a step or two behind the best step count.
LONG_WINDOWS = dict(gae_lambda=1.0, n_envs=32, n_steps=128)


def refined_env(env: EnvParams, factor: int = 2, *, cells: bool = True) -> EnvParams:
    """``env`` with the step, the cell width and the target radius divided by ``factor``.

    The domain stays, so every fine cell lies in exactly one coarse cell; the episode limit
    grows by ``factor`` (the same time limit) and the substeps are chosen afresh. With
    ``cells=False`` the cells stay as they are and only the step and the radius shrink.

    Raises:
        ValueError, TypeError: ``factor`` is not an integer >= 2.
    """
    _checks.integer_at_least("factor", factor, 2)
    nx, ny = env.resolution
    return dataclasses.replace(
        env, dt=env.dt / factor, target_radius=env.target_radius / factor,
        resolution=(nx * factor, ny * factor) if cells else (nx, ny),
        max_steps=env.max_steps * factor, substeps=None,
    )


def scaled_env(env: EnvParams, step_factor: float, cell_factor: float = 1.0) -> EnvParams:
    """``env`` discretised at ``step_factor`` times its step, target radius and cell width
    (cells ``cell_factor`` times finer still), with the same time limit and the same domain:
    the coarsest level of a refinement chain (``scaled_env(env, 2)``, then ``refine``).

    The numbers of cells are rounded, so a cell is only about ``step_factor / cell_factor``
    times as wide as before.

    Raises:
        ValueError: a factor that is not positive, or that leaves fewer than 2 cells a side.
    """
    _checks.positive("step_factor", step_factor)
    _checks.positive("cell_factor", cell_factor)
    nx, ny = env.resolution
    return dataclasses.replace(
        env, dt=env.dt * step_factor, target_radius=env.target_radius * step_factor,
        resolution=(round(nx / step_factor * cell_factor), round(ny / step_factor * cell_factor)),
        max_steps=max(1, round(env.max_steps / step_factor)), substeps=None,
    )


def parent_cells(coarse: EnvParams, fine: EnvParams) -> np.ndarray:
    """For every cell of ``fine`` (in observation order), the ``coarse`` cell that holds it."""
    return np.asarray(cell_index(cell_centers(fine), coarse))


def prolong(variables, parents) -> dict:
    """Network variables for the fine cells: table row c of the result is row parents[c].

    Works on variables with leading batch axes (seeds) too: the table's cell axis is the
    second to last.
    """
    kernel = jnp.take(networks.table(variables), jnp.asarray(parents), axis=-2)
    return networks.with_table(variables, kernel)


def prolong_nodes(variables, coarse: tuple[int, int], fine: tuple[int, int]) -> dict:
    """A ``PositionCritic``'s variables moved from the lattice of ``coarse`` cells to that of
    ``fine`` cells: each fine node's row is the coarse rows' bilinear interpolation at its
    place, so the fine critic is the coarse one (exactly where the lattices nest: a bilinear
    function on a coarse cell is bilinear on each fine cell inside it). Leading batch axes
    (seeds) are kept."""
    rows = variables["params"]["nodes"]  # (..., (nx + 1) (ny + 1), hidden)
    axes = [jnp.linspace(0.0, 1.0, n + 1) for n in fine]
    places = jnp.stack(jnp.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 2)

    def fine_rows(rows):
        return networks.bilinear(rows.reshape(coarse[0] + 1, coarse[1] + 1, -1), places)

    interpolate = fine_rows
    for _ in range(rows.ndim - 2):
        interpolate = jax.vmap(interpolate)
    return {**variables, "params": {**variables["params"], "nodes": interpolate(rows)}}


def _refined_config(cfg: TrainConfig, factor: int, n_updates, same_horizon: bool,
                    cells: bool, changes: dict):
    algorithm = cfg.algorithm
    if algorithm.critic_hidden is None:
        raise ValueError(
            "refine needs a critic of fixed width (critic_hidden); the paper's critic is as wide "
            "as the grid has cells, so its weights do not carry over to a finer grid"
        )
    fixed = sorted(set(changes) & {"env", "actor_hidden", "critic_hidden"})
    if fixed:
        raise ValueError(f"refine cannot change {', '.join(fixed)}: the fine run's environment "
                         "is the refined one and its networks are the coarse ones, prolonged")
    refined = dict(env=refined_env(cfg.env, factor, cells=cells))
    if n_updates is not None:
        _checks.integer_at_least("n_updates", n_updates, 1)
        refined.update(n_updates=n_updates, curve_every=math.gcd(n_updates, cfg.curve_every))
    if same_horizon:
        # The same horizon in time: gamma per step of dt / factor is gamma^(1 / factor).
        refined["discount"] = algorithm.discount ** (1.0 / factor)
        if isinstance(algorithm, VectorisedHyperparameters):
            refined["gae_lambda"] = algorithm.gae_lambda ** (1.0 / factor)
    return replace(cfg, **{**refined, **changes})


def refine(result: training.TrainResult, factor: int = 2, *, n_updates: int | None = None,
           same_horizon: bool = True, cells: bool = True, key: int = 0, progress: bool = True,
           devices=None, policy: str = "final", **changes) -> training.TrainResult:
    """Trains on ``refined_env(result.config.env, factor)`` starting from ``result``'s networks.

    Args:
        result: a coarse ``TrainResult`` (any number of seeds; each fine seed starts from the
            coarse seed of the same index).
        factor: refinement of step, cell width and target radius (integer >= 2).
        n_updates: updates of the fine run (default: the coarse run's ``n_updates``).
        same_horizon: scale the discount and GAE lambda to the finer step so that their
            horizons stay the same in time (gamma^(1/factor)).
        cells: refine the cells too (the default); ``False`` halves only step and radius,
            e.g. after training fine cells at a coarse step.
        key: integer seed of the fine run's rollouts.
        progress, devices: as for ``apnjax.train``.
        policy: which coarse actor the fine one starts from: ``"final"`` (``result.params``)
            or ``"best"`` (``result.best_params``, the fastest greedy policy the coarse run
            kept); the critic is the final one either way (a fresh one where ``changes`` give
            another ``critic_input``).
        **changes: fields of the fine run's config or algorithm (``config.replace``), applied
            last, e.g. ``actor_lr=1e-3``; a ``discount`` given here is taken as it is.

    Returns:
        The fine ``TrainResult`` (its curves start at the fine run's first update).

    Raises:
        ValueError: a paper-width critic, a bad ``factor`` / ``n_updates`` / ``policy``, or
            a change of ``env``, ``actor_hidden`` or ``critic_hidden``.
    """
    started = time.perf_counter()
    _checks.one_of("policy", policy, training.POLICIES)
    cfg = _refined_config(result.config, factor, n_updates, same_horizon, cells, changes)
    parents = parent_cells(result.config.env, cfg.env)
    seeds = len(np.asarray(result.state.update))
    mesh, keys = training._seed_keys(seeds, key, devices)
    fresh = training._init_seeds(keys, cfg, mesh)
    def fine_state(params):
        return jax.vmap(lambda p: optimiser.network_state(p, cfg))(params)

    actor = fine_state(prolong(result.policy_params(policy), parents))
    coarse_critic = result.state.critic.params
    if cfg.critic_input != result.config.critic_input:  # another kind of critic: a fresh one
        critic = fresh.critic
    elif networks.has_table(coarse_critic):
        critic = fine_state(prolong(coarse_critic, parents))
    else:
        critic = fine_state(prolong_nodes(coarse_critic, result.config.env.resolution,
                                          cfg.env.resolution))
    # A fresh copy laid over the mesh: the chunks donate their input, and the shared weights
    # must not be taken from the coarse result.
    runners = training._groups_of(fresh._replace(actor=actor, critic=critic), cfg, mesh)
    run = functools.partial(training._run_groups, mesh=mesh)
    return training.TrainResult(cfg, *training._drive(run, runners, cfg, cfg, None, None,
                                                      progress, started))


__all__ = ["LONG_WINDOWS", "parent_cells", "prolong", "prolong_nodes", "refine", "refined_env",
           "scaled_env"]
