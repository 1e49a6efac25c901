"""The training configuration: an environment, an algorithm and a training length.

``TrainConfig`` is a JAX pytree. Its leaves are the numbers that may be traced and vmapped
(every leaf of ``env``, such as the field strength ``k``, and of ``algorithm``, such as the
learning rates and the discount), so ``apnjax.sweep`` runs many of them in one compiled
program. Its static fields (the algorithm's batch sizes, network widths, optimiser layout;
the number of updates) fix shapes and loop lengths; changing one means a new compilation.

Three algorithms, each with its own hyperparameter class and file in ``apnjax.agents``:

* ``EpisodicA2C`` (``agents/episodic_a2c.py``): the paper's A2C, SI Algorithm 1: complete
  episodes, Monte-Carlo returns.
* ``A2C`` (``agents/a2c.py``): synchronous A2C on ``n_envs`` auto-resetting episodes x
  ``n_steps`` steps with GAE, one gradient step per batch.
* ``PPO`` (``agents/ppo.py``): the same batches, clipped surrogate, several epochs.

Two recipes build a configuration of one of them for an environment or a preset:
``paper(env)`` (the paper's A2C at its hyperparameters and, for a preset, at the paper's
training length) and ``fast(env)`` (PPO at the settings that measured best on the analytic
presets).
``RECIPES`` names them for the command line.
"""

from __future__ import annotations

import dataclasses
import numbers
from typing import Any

import numpy as np

from apnjax import _checks, dynamics
from apnjax._pytree import pytree_dataclass, static
from apnjax.agents.a2c import A2C
from apnjax.agents.episodic_a2c import EpisodicA2C
from apnjax.agents.hyperparameters import Hyperparameters, VectorisedHyperparameters
from apnjax.agents.policy_head import GREEDY_RULES
from apnjax.agents.ppo import PPO
from apnjax.agents.sample_batch import per_sample
from apnjax.env import EnvParams
from apnjax.presets import Preset

ALGORITHMS = (EpisodicA2C, A2C, PPO)
SEED_OPTIMISERS = ("auto", "vmap", "loop")

# Environment leaves that ``replace`` (and so ``apnjax.sweep``) accepts by name.
ENV_SWEEPABLE = ("reward_goal", "boundary_penalty_multiplier", "timeout_penalty_multiplier")


@pytree_dataclass
class TrainConfig:
    """Everything ``apnjax.train`` needs: the environment, the algorithm, the length.

    Build one with ``paper(env)`` or ``fast(env)`` (``env`` may be a ``Preset``) and change
    any field, the algorithm's included, with ``replace(cfg, name=value)``.

    Attributes:
        env: the environment (its leaves, e.g. ``env.field.k``, are vmappable too).
        algorithm: the learning algorithm and its hyperparameters: an ``EpisodicA2C``,
            ``A2C`` or ``PPO`` (``apnjax.agents``).
        n_updates: number of updates (rounds of collecting a batch and optimising on it).
        curve_every: updates between two points of the learning curves (and one greedy
            evaluation); must divide ``n_updates``. Also the granularity of progress reports.
        greedy: how the deterministic policy (the curves' greedy paths, the policy a run
            keeps, ``apnjax.evaluate``) reads a heading from each cell's policy, one of
            ``GREEDY_RULES``: ``"mode"``, the most probable heading (the default), or
            ``"mean"``, the heading nearest the policy's mean direction (both recipes').
        seed_optimiser: how ``train`` runs the optimiser over its seeds, one of
            ``SEED_OPTIMISERS``: ``"vmap"``, all seeds together, each running as many
            chunks of distinct cells as the seed that visited the most; ``"loop"``, seed
            after seed, each over its own chunks and through all its epochs before the next
            (``optimiser.optimise_seed_after_seed``; cell tables optimised by rows only);
            ``"auto"`` (default), the loop where it applies on a single device. The same
            steps either way, up to rounding.
        seeds_at_once: how many seeds ``train`` and ``resume`` run together (vmapped) on a
            single device; more seeds run in groups of at most this many (as equal as
            possible), one group after the other through each chunk of ``curve_every``
            updates, so that a group's visited table rows stay in the processor's cache.
            ``"auto"`` (default): on a CPU, groups of ``training.SEEDS_AT_ONCE`` where the
            optimiser's ``"auto"`` would run seed after seed (both networks cell tables, the
            widest row 1,024 floats or more: the paper's networks), otherwise all seeds at
            once; an integer >= 1 sets the size. The same steps either
            way, up to rounding. A sweep, and seeds spread over several devices, run all
            seeds at once.
    """

    env: EnvParams
    algorithm: Hyperparameters = dataclasses.field(default_factory=EpisodicA2C)
    n_updates: int = static(default=26_000)
    curve_every: int = static(default=100)
    greedy: str = static(default="mode")
    seed_optimiser: str = static(default="auto")
    seeds_at_once: int | str = static(default="auto")

    def __post_init__(self):
        if not isinstance(self.env, EnvParams):
            raise TypeError(f"env must be an apnjax.env.EnvParams, got {type(self.env).__name__}")
        if not isinstance(self.algorithm, ALGORITHMS):
            names = ", ".join(f"apnjax.agents.{cls.__name__}" for cls in ALGORITHMS)
            raise TypeError(f"algorithm must be one of {names}, got "
                            f"{type(self.algorithm).__name__}")
        for name in ("n_updates", "curve_every"):
            _checks.integer_at_least(name, getattr(self, name), 1)
        _checks.one_of("greedy", self.greedy, GREEDY_RULES)
        _checks.one_of("seed_optimiser", self.seed_optimiser, SEED_OPTIMISERS)
        if self.seeds_at_once != "auto":
            if isinstance(self.seeds_at_once, bool) or not isinstance(
                    self.seeds_at_once, (numbers.Integral, np.integer)):
                raise TypeError(f"seeds_at_once must be 'auto' or an integer >= 1, got "
                                f"{self.seeds_at_once!r}")
            if self.seeds_at_once < 1:
                raise ValueError(f"seeds_at_once must be 'auto' or an integer >= 1, got "
                                 f"{self.seeds_at_once!r}")
        if per_sample(self.env):
            what = ("continuous headings (env.n_headings=None)" if self.env.sees_cell else
                    f"env.observation={self.env.observation!r} (a sense vector)")
            if not (self.env.sees_cell
                    or isinstance(self.algorithm, VectorisedHyperparameters)):
                raise ValueError(
                    f"{what} trains with A2C or PPO on auto-resetting episodes (e.g. "
                    f"config.fast); {type(self.algorithm).__name__} observes cells only"
                )
            if self.algorithm.row_updates != "dense":
                raise ValueError(
                    f"row_updates={self.algorithm.row_updates!r} optimises the visited rows of "
                    f"a batch summed per cell; {what} keeps its batch sample by sample: use "
                    "row_updates='dense'"
                )
        if self.critic_input == "position" and per_sample(self.env):
            raise ValueError(
                "critic_input='position' gives a critic of the position to a policy of the "
                "cell over discrete headings; this environment's batches are kept sample by "
                "sample (a sense vector or continuous headings): use critic_input='cell'"
            )
        if self.seed_optimiser == "loop" and (self.algorithm.row_updates == "dense"
                                              or self.critic_input != "cell"):
            raise ValueError(
                "seed_optimiser='loop' optimises the visited rows of both networks' cell "
                f"tables; this config has row_updates={self.algorithm.row_updates!r} and "
                f"critic_input={self.critic_input!r}: use 'vmap' or 'auto'"
            )
        if self.n_updates % self.curve_every:
            raise ValueError(
                f"curve_every ({self.curve_every}) must divide n_updates ({self.n_updates})"
            )

    @property
    def critic_input(self) -> str:
        """What the critic sees: ``"cell"`` or ``"position"`` (``VectorisedHyperparameters.
        critic_input``; the paper's episodic A2C always sees the cell)."""
        return getattr(self.algorithm, "critic_input", "cell")

    @property
    def critic_width(self) -> int:
        """The critic's hidden width (``critic_hidden`` or the number of cells)."""
        hidden = self.algorithm.critic_hidden
        return self.env.n_cells if hidden is None else hidden

    @property
    def adam_steps(self) -> int:
        """Optimiser steps of the whole run (the length of the learning-rate schedule)."""
        return self.n_updates * self.algorithm.epochs


def _leaf_names(obj) -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(obj) if not f.metadata.get("static"))


def sweepable(config: TrainConfig) -> tuple[str, ...]:
    """The settings of ``config`` that ``apnjax.sweep`` can vary in one compiled program:
    the algorithm's leaves, the field strength ``k`` and ``ENV_SWEEPABLE``."""
    return (*_leaf_names(config.algorithm), "k", *ENV_SWEEPABLE)


def _env(env_or_preset) -> EnvParams:
    if isinstance(env_or_preset, Preset):
        return env_or_preset.env
    if isinstance(env_or_preset, EnvParams):
        return env_or_preset
    raise TypeError(f"expected an apnjax.env.EnvParams or an apnjax Preset, got "
                    f"{type(env_or_preset).__name__}")


def paper(env, **changes) -> TrainConfig:
    """The paper's recipe: its A2C (SI Algorithm 1, ``EpisodicA2C``) at its settings.

    Adam runs as PyTorch's does, over every parameter, computed on the visited table rows only
    (``row_updates="deferred"``: equal to ``"dense"`` up to Adam's eps, about 3x faster;
    ``"dense"`` itself with continuous headings, whose batch is kept sample by sample).

    The greedy policy reads each cell's heading nearest its policy's mean direction
    (``greedy="mean"``; inferred, measured: the SI does not say how it read its paths). The
    rule changes what a run judges, not what it learns. Read from the same final parameters
    of 20-seed runs at Table B.1's length, shear-II's greedy paths arrive 20/20 at a median
    of +0.71% by the mean and 14/20 at +1.86% by the most probable heading, whose misses pass
    beside the target; shear-I's 20/20 at +0.52% against 16/20 at +3.88%; linear-I's +4.49%
    against +5.78%; linear-II's +9.49% against +9.51% (BENCHMARKS.md, "The paper recipe at
    20 seeds on shear-II", "... on shear-I" and "... on linear-II").

    Args:
        env: an ``EnvParams``, or a ``Preset``: then the run is the paper's training length
            (Table B.1), ``training_episodes / episodes_per_update`` updates, and running out
            of steps costs what leaving the domain does (inferred, measured: see below).
        **changes: any field of ``TrainConfig`` or of the algorithm (see ``replace``).
    """
    length = {name: changes.pop(name) for name in ("n_updates", "curve_every")
              if name in changes}
    if isinstance(env, Preset):
        # Inferred, measured (BENCHMARKS.md, issue 11): the SI does not say what a time-out
        # costs. At the paper's rates and length on linear-I (4 seeds, 260k episodes, lazy
        # rows) a time-out charged like leaving learns (4/4 greedy paths arrive, +12%; on
        # shear-II, 170k episodes, 4/4 at +1.2%); free, the discounted policy loiters to the
        # time-out (0/2 arrive).
        changes.setdefault("timeout_penalty_multiplier", env.env.boundary_penalty_multiplier)
    # Deferred rows: the paper's (PyTorch's) dense Adam, at the cost of the visited rows; a
    # batch kept per sample (continuous headings) has no visited rows: plain dense Adam.
    row_updates = "dense" if per_sample(_env(env)) else "deferred"
    cfg = replace(TrainConfig(env=_env(env), algorithm=EpisodicA2C(row_updates=row_updates),
                              greedy="mean"), **changes)
    if isinstance(env, Preset) and "n_updates" not in length:
        # Table B.1 counts episodes: the updates follow from the episodes per update.
        n_updates = max(1, round(env.training_episodes / cfg.algorithm.episodes_per_update))
        length = {"n_updates": n_updates, "curve_every": _divisor_near(n_updates, 100),
                  **length}
    return replace(cfg, **length)


# The fast recipe's actor on the cell and the discrete headings (BENCHMARKS.md, "The actor's
# width"): one hidden layer of 64 units.
FAST_CELL_ACTOR = (64,)
# Under noise the fast recipe runs 1,024 envs, four times the batch: on linear-I (D_t 0.01,
# D_r 0.3, 8 seeds x 800 updates, the most probable heading) the median seed cost +11.9%
# above the optimum under noise with 256 envs, +7.4% with 512, +5.0% with 1,024, and +6.8%
# with 512 envs over 1,600 updates (BENCHMARKS.md, "Learning under noise: the batch").
NOISY_ENVS = 1024
# ... and twice the updates: at 20 seeds on linear-I (D_t 0.01, 1,024 envs) the median seed
# cost +5.2% above the optimum under noise at D_r 0.03 with 800 updates and +3.7% with 1,600
# (BENCHMARKS.md, "Learning under noise: the batch").
NOISY_UPDATES = 1600


def fast(env, **changes) -> TrainConfig:
    """The fast recipe: ``PPO`` at the settings that measured best on the analytic presets.

    256 envs x 16 steps, 2 epochs, GAE lambda 0.9, discount 0.99, Adam 3e-3 for both networks
    decaying linearly to 3e-4 over the run's 800 updates, gradient norm 0.5, normalised advantages,
    entropy bonus 0.01, a critic of 256 hidden units (the paper's width of one unit per cell
    made each update about 3x slower on linear-I), the paper's reward. On the cell and the 60
    headings the actor has one hidden layer of 64 units, cell table -> ReLU -> logits, and the
    cell table is updated by lazy row Adam; the paper's actor (250-50) left most seeds in a
    slower basin of paths on the shear flows (BENCHMARKS.md, "The actor's width"). An
    environment that observes a sense vector or has continuous headings, whose batches are
    kept sample by sample, keeps the paper's actor (250-50) and dense Adam, as measured there;
    a noisy environment keeps the 250-50 actor too (measured better under noise). The greedy
    policy reads each cell's heading nearest its policy's mean direction (``greedy="mean"``):
    the policies the runs keep then lie within 2% on all four analytic presets by 200-540
    updates, their worst median +1.44% against +1.64% by the most probable heading
    (BENCHMARKS.md, "The greedy heading: mode or mean"). A noisy environment reads the mean
    too (its median seed's cost was lower by it in all five trainings screened) and runs
    ``NOISY_ENVS`` envs, four times the batch, for ``NOISY_UPDATES`` updates, twice the
    length, which measured best there (BENCHMARKS.md, "Learning under noise: the batch").

    Args:
        env: an ``EnvParams`` or a ``Preset``.
        **changes: any field of ``TrainConfig`` or of the algorithm (see ``replace``).
    """
    env = _env(env)
    by_sample = per_sample(env)
    algorithm = PPO(
        actor_lr=3e-3, critic_lr=3e-3, final_lr_fraction=0.1, discount=0.99, gae_lambda=0.9,
        entropy_coef=0.01, clip_eps=0.2, normalize_advantages=True, max_grad_norm=0.5,
        # A batch kept sample by sample (a sense vector, continuous headings) has no visited
        # rows to update one by one.
        row_updates="dense" if by_sample else "lazy", critic_hidden=256,
        # Under noise the 250-50 actor measured better on linear-I (BENCHMARKS.md, "Learning
        # under noise with the 64-unit actor").
        actor_hidden=(250, 50) if by_sample or env.stochastic else FAST_CELL_ACTOR,
    )
    n_updates = 800
    if env.stochastic:
        algorithm = dataclasses.replace(algorithm, n_envs=NOISY_ENVS)
        n_updates = NOISY_UPDATES
    cfg = TrainConfig(env=env, algorithm=algorithm, n_updates=n_updates, curve_every=20,
                      greedy="mean")
    return replace(cfg, **changes)


# The recipes by name: the command line's --recipe, apnjax.reproduce's Settings.recipe.
RECIPES = {"paper": paper, "fast": fast}


def recipe_named(name: str):
    """The recipe function called ``name``.

    Raises:
        ValueError: ``name`` is not one of ``RECIPES``.
    """
    _checks.one_of("recipe", name, RECIPES)
    return RECIPES[name]


def recipe(name: str, env, **changes) -> TrainConfig:
    """The recipe called ``name`` (one of ``RECIPES``) applied to ``env``."""
    return recipe_named(name)(env, **changes)


def _divisor_near(n: int, target: int) -> int:
    """The divisor of ``n`` closest to ``n / target`` (about ``target`` curve points)."""
    want = max(1, n // target)
    return min((d for d in range(1, n + 1) if n % d == 0), key=lambda d: abs(d - want))


def as_config(config) -> TrainConfig:
    """Accepts a ``TrainConfig`` or a ``Preset`` (the paper recipe) and returns a
    ``TrainConfig``.

    Raises:
        TypeError: anything else.
    """
    if isinstance(config, TrainConfig):
        return config
    if isinstance(config, Preset):
        return paper(config)
    raise TypeError(
        f"expected an apnjax.config.TrainConfig or an apnjax Preset, got {type(config).__name__}"
    )


def _leaf_and_static(cls) -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(cls))


def replace(config: TrainConfig, **changes: Any) -> TrainConfig:
    """A copy of ``config`` with ``changes``, each given by its own name.

    A name may be a field of ``TrainConfig`` (``env``, ``algorithm``, ``n_updates``,
    ``curve_every``, ``greedy``), of its algorithm (``actor_lr``, ``discount``, ``n_envs``,
    ...), the field strength ``k`` (``env.field.k``; automatic substeps are re-chosen for it) or one
    of the environment's reward leaves ``ENV_SWEEPABLE``.

    Raises:
        ValueError: a name that is none of these for this configuration's algorithm.
    """
    own = {f.name for f in dataclasses.fields(config)}
    algorithm = changes.get("algorithm", config.algorithm)
    algorithm_fields = set(_leaf_and_static(algorithm))
    unknown = sorted(set(changes) - own - algorithm_fields - {"k", *ENV_SWEEPABLE})
    if unknown:
        raise ValueError(
            f"{type(algorithm).__name__} configurations have no setting {', '.join(unknown)}; "
            f"the settings are {', '.join(sorted(own | algorithm_fields))}, k and "
            f"{', '.join(ENV_SWEEPABLE)}")
    algorithm_changes = {name: changes.pop(name) for name in algorithm_fields & set(changes)}
    if algorithm_changes:
        changes["algorithm"] = dataclasses.replace(algorithm, **algorithm_changes)
    env = changes.pop("env", config.env)
    env_changes = {name: changes.pop(name) for name in ENV_SWEEPABLE if name in changes}
    if env_changes:
        env = dataclasses.replace(env, **env_changes)
    if "k" in changes:
        k = changes.pop("k")
        if not hasattr(env.field, "k"):
            raise ValueError(f"the field {type(env.field).__name__} has no strength k")
        # Substeps chosen for the old strength are re-chosen for the new (largest) one.
        automatic = env.substeps == dynamics.resolving_substeps(env.field, env.dt, env.v0)
        resolved = {"substeps": None} if automatic else {}
        env = dataclasses.replace(env, field=dataclasses.replace(env.field, k=k), **resolved)
    return dataclasses.replace(config, env=env, **changes)


__all__ = ["ALGORITHMS", "ENV_SWEEPABLE", "FAST_CELL_ACTOR", "GREEDY_RULES", "RECIPES",
           "SEED_OPTIMISERS", "TrainConfig", "as_config", "fast", "paper", "recipe",
           "recipe_named", "replace", "sweepable"]
