"""The training configuration: one frozen dataclass, two modes.

``TrainConfig`` is a JAX pytree. Its leaves are the numbers that may be traced and vmapped
(learning rates, discount, GAE lambda, entropy coefficient, PPO clip, the schedule's final
learning-rate fraction, and every leaf of ``env`` such as the field strength ``k``), so
``apnjax.sweep`` runs many of them in one compiled program. Its static fields fix shapes, loop
lengths and code paths (mode, batch sizes, network widths, optimiser layout); changing one
means a new compilation.

Two modes:

* ``"paper"`` (Nasiri & Liebchen 2022, SI Algorithm 1): each update collects
  ``episodes_per_update`` complete episodes with the stochastic policy, Q is the discounted
  Monte-Carlo return to go, the advantage is Q - V(s), the policy loss is
  -(1/K) sum_i sum_t log pi(a_t|s_t) A_t and the critic loss (1/K) sum_i (1/T_i) sum_t
  (V(s_t) - Q_t)^2; two Adam optimisers with 1e-4 (actor) and 2e-4 (critic). The paper does
  not give its discount; the default is 0.99. With 1.0 on linear-I, leaving the domain at
  once (return -20.2) costs about what wandering until the episode limit does (-20), beats
  leaving late, and all 20 seeds converged to it within 30k episodes; with 0.99 leaving
  early is clearly worse than wandering and the episodes grew longer instead.
* ``"fast"``: PPO on ``n_envs`` auto-resetting episodes x ``n_steps`` steps per update, GAE,
  ``n_epochs`` full-batch epochs, normalised advantages, gradient-norm clipping, a constant
  entropy bonus and a linearly decaying learning rate. The same networks, observation and
  reward (no shaping).

``row_updates`` chooses how the cell tables (the first layer of both networks, one row per
cell) are optimised: ``"dense"`` is ordinary Adam over the whole table (what PyTorch does);
``"lazy"`` updates only the rows of cells visited in the batch, with Adam moments kept per
row (rows not visited keep their moments and do not move, unlike dense Adam, where momentum
keeps moving them). ``"lazy"`` costs work proportional to the visited cells instead of the
whole table.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from apnjax import _checks, dynamics
from apnjax._pytree import pytree_dataclass, static
from apnjax.env import EnvParams
from apnjax.presets import TRAINING_MODES as MODES
from apnjax.presets import Preset

ROW_UPDATES = ("dense", "lazy")

# Environment leaves that ``replace`` (and so ``apnjax.sweep``) accepts by name.
ENV_SWEEPABLE = ("reward_goal", "boundary_penalty_multiplier", "timeout_penalty_multiplier")

# Config fields that are pytree leaves and so may be swept in one compiled program; "k" is the
# field strength env.field.k; the environment's reward leaves are swept by their names.
SWEEPABLE = (
    "actor_lr",
    "critic_lr",
    "final_lr_fraction",
    "discount",
    "gae_lambda",
    "entropy_coef",
    "clip_eps",
    "exploring_starts",
    "k",
    *ENV_SWEEPABLE,
)


@pytree_dataclass
class TrainConfig:
    """Everything ``apnjax.train`` needs: the environment and the learning algorithm.

    Build one with ``paper(env)``, ``fast(env)`` or ``from_preset(preset(name))`` and change
    fields with ``dataclasses.replace``.

    Attributes:
        env: the environment (its leaves, e.g. ``env.field.k``, are vmappable too).
        actor_lr: Adam learning rate of the actor (paper: 1e-4).
        critic_lr: Adam learning rate of the critic (paper: 2e-4).
        final_lr_fraction: both learning rates decay linearly to this fraction of their
            initial value over the run (1.0: constant).
        discount: the discount of returns, in (0, 1].
        gae_lambda: GAE lambda of fast mode, in [0, 1].
        entropy_coef: weight of the entropy bonus (>= 0; paper: 0).
        clip_eps: PPO clip range of fast mode (> 0).
        exploring_starts: the fraction of training episodes that start at a point drawn
            uniformly over the domain instead of ``env.start`` (in [0, 1]; paper: 0). A
            departure from the paper that lets exploration find the target from nearby; the
            greedy evaluation always starts at ``env.start``.
        mode: ``"paper"`` or ``"fast"`` (see the module docstring).
        n_updates: number of updates (network optimisation rounds) of the run.
        curve_every: updates between two points of the learning curves (and one greedy
            evaluation); must divide ``n_updates``. Also the granularity of progress reports.
        episodes_per_update: paper mode: complete episodes per update (K; paper: 10).
        paper_slots: paper mode: episodes simulated side by side; a slot that finishes starts
            the next of the K episodes (1 <= paper_slots <= episodes_per_update). Fewer slots
            waste fewer steps on slots that wait for the longest episode; 2 was fastest on
            linear-I.
        n_envs: fast mode: auto-resetting episodes run side by side.
        n_steps: fast mode: steps of each of them per update.
        n_epochs: fast mode: optimisation epochs over each batch.
        normalize_advantages: standardise advantages over the batch (fast mode).
        max_grad_norm: clip each network's gradient to this global norm; None: no clipping.
        actor_hidden: widths of the actor's hidden layers (paper: (250, 50)).
        critic_hidden: width of the critic's hidden layer; None: the number of cells (paper).
        row_updates: ``"dense"`` or ``"lazy"`` optimisation of the cell tables.
        row_chunk: cells processed together when the networks are updated (a multiple of the
            visited cells is computed, in chunks of this size).
    """

    env: EnvParams
    actor_lr: Any = 1e-4
    critic_lr: Any = 2e-4
    final_lr_fraction: Any = 1.0
    discount: Any = 0.99
    gae_lambda: Any = 0.9
    entropy_coef: Any = 0.0
    clip_eps: Any = 0.2
    exploring_starts: Any = 0.0
    mode: str = static(default="paper")
    n_updates: int = static(default=26_000)
    curve_every: int = static(default=100)
    episodes_per_update: int = static(default=10)
    paper_slots: int = static(default=2)
    n_envs: int = static(default=256)
    n_steps: int = static(default=16)
    n_epochs: int = static(default=2)
    normalize_advantages: bool = static(default=False)
    max_grad_norm: float | None = static(default=None)
    actor_hidden: tuple[int, ...] = static(default=(250, 50))
    critic_hidden: int | None = static(default=None)
    row_updates: str = static(default="dense")
    row_chunk: int = static(default=64)

    def __post_init__(self):
        if not isinstance(self.env, EnvParams):
            raise TypeError(f"env must be an apnjax.env.EnvParams, got {type(self.env).__name__}")
        _checks.one_of("mode", self.mode, MODES)
        _checks.one_of("row_updates", self.row_updates, ROW_UPDATES)
        for name in ("n_updates", "curve_every", "episodes_per_update", "paper_slots", "n_envs",
                     "n_steps", "n_epochs", "row_chunk"):
            _checks.integer_at_least(name, getattr(self, name), 1)
        if self.n_updates % self.curve_every:
            raise ValueError(
                f"curve_every ({self.curve_every}) must divide n_updates ({self.n_updates})"
            )
        if self.paper_slots > self.episodes_per_update:
            raise ValueError(
                f"paper_slots must be between 1 and episodes_per_update "
                f"({self.episodes_per_update}), got {self.paper_slots}"
            )
        if not isinstance(self.actor_hidden, tuple) or not self.actor_hidden:
            raise ValueError(f"actor_hidden must be a non-empty tuple, got {self.actor_hidden!r}")
        for width in self.actor_hidden:
            _checks.integer_at_least("actor_hidden widths", width, 1)
        if self.critic_hidden is not None:
            _checks.integer_at_least("critic_hidden", self.critic_hidden, 1)
        if self.max_grad_norm is not None:
            _checks.positive("max_grad_norm", self.max_grad_norm)
        for name in ("actor_lr", "critic_lr", "clip_eps"):
            _checks.positive(name, getattr(self, name))
        _in_range("final_lr_fraction", self.final_lr_fraction, 0.0, 1.0, open_low=True)
        _in_range("discount", self.discount, 0.0, 1.0, open_low=True)
        _in_range("gae_lambda", self.gae_lambda, 0.0, 1.0)
        _in_range("entropy_coef", self.entropy_coef, 0.0, float("inf"))
        _in_range("exploring_starts", self.exploring_starts, 0.0, 1.0)

    @property
    def critic_width(self) -> int:
        """The critic's hidden width (``critic_hidden`` or the number of cells)."""
        return self.env.n_cells if self.critic_hidden is None else self.critic_hidden

    @property
    def adam_steps(self) -> int:
        """Optimiser steps of the whole run (the length of the learning-rate schedule)."""
        return self.n_updates * (self.n_epochs if self.mode == "fast" else 1)


def _in_range(name: str, value, low: float, high: float, open_low: bool = False) -> None:
    array = _checks.concrete(value)
    if array is None:
        return
    below = (array <= low) if open_low else (array < low)
    if (below | (array > high)).any() or not (array == array).all():
        bracket = "(" if open_low else "["
        raise ValueError(f"{name} must lie in {bracket}{low:g}, {high:g}], got {value!r}")


def paper(env: EnvParams, **changes) -> TrainConfig:
    """The paper's A2C (SI Algorithm 1) on ``env``; ``changes`` override any field."""
    return TrainConfig(env=env, **changes)


def fast(env: EnvParams, **changes) -> TrainConfig:
    """The fast mode on ``env``: the recipe that measured best on linear-I.

    PPO, 256 envs x 16 steps, 2 epochs, GAE lambda 0.9, discount 0.99, Adam 3e-3 for both
    networks decaying linearly to 3e-4 over 800 updates, gradient norm 0.5, normalised
    advantages, entropy bonus 0.01, lazy row updates, a critic of 256 hidden units (the
    paper's width of one unit per cell made each update about 3x slower on linear-I).
    ``changes`` override any field.
    """
    settings = dict(
        mode="fast", actor_lr=3e-3, critic_lr=3e-3, final_lr_fraction=0.1, discount=0.99,
        gae_lambda=0.9, entropy_coef=0.01, clip_eps=0.2, n_updates=800, curve_every=20,
        normalize_advantages=True, max_grad_norm=0.5, row_updates="lazy", critic_hidden=256,
    )
    return TrainConfig(env=env, **{**settings, **changes})


def from_preset(preset: Preset, **changes) -> TrainConfig:
    """The training configuration of a ``apnjax.presets.Preset`` in its ``mode``.

    Paper mode trains for the paper's number of episodes (Table B.1), i.e.
    ``training_episodes / episodes_per_update`` updates.

    Args:
        preset: a ``Preset`` from ``apnjax.preset(name, mode=...)``.
        **changes: fields of ``TrainConfig`` to override.

    Returns:
        A ``TrainConfig``.
    """
    if preset.mode == "fast":
        return fast(preset.env, **changes)
    episodes = changes.get("episodes_per_update", 10)
    n_updates = max(1, round(preset.training_episodes / episodes))
    settings = {"n_updates": n_updates, "curve_every": _divisor_near(n_updates, 100)}
    return paper(preset.env, **{**settings, **changes})


def _divisor_near(n: int, target: int) -> int:
    """The divisor of ``n`` closest to ``n / target`` (about ``target`` curve points)."""
    want = max(1, n // target)
    return min((d for d in range(1, n + 1) if n % d == 0), key=lambda d: abs(d - want))


def as_config(config) -> TrainConfig:
    """Accepts a ``TrainConfig`` or a ``Preset`` and returns a ``TrainConfig``.

    Raises:
        TypeError: anything else.
    """
    if isinstance(config, TrainConfig):
        return config
    if isinstance(config, Preset):
        return from_preset(config)
    raise TypeError(
        f"expected an apnjax.config.TrainConfig or an apnjax Preset, got {type(config).__name__}"
    )


def replace(config: TrainConfig, **changes) -> TrainConfig:
    """``dataclasses.replace`` that also takes ``k`` and the env's reward leaves by name.

    ``k`` is the field strength ``env.field.k``; the reward leaves are ``ENV_SWEEPABLE``.
    """
    env_changes = {name: changes.pop(name) for name in ENV_SWEEPABLE if name in changes}
    if env_changes:
        config = dataclasses.replace(config, env=dataclasses.replace(config.env, **env_changes))
    if "k" in changes:
        k = changes.pop("k")
        if not hasattr(config.env.field, "k"):
            raise ValueError(f"the field {type(config.env.field).__name__} has no strength k")
        field = dataclasses.replace(config.env.field, k=k)
        # Substeps chosen for the old strength are re-chosen for the new (largest) one.
        automatic = config.env.substeps == dynamics.resolving_substeps(
            config.env.field, config.env.dt, config.env.v0)
        resolved = {"substeps": None} if automatic else {}
        changes["env"] = dataclasses.replace(config.env, field=field, **resolved)
    return dataclasses.replace(config, **changes)
