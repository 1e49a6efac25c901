"""What every algorithm here shares: the networks, Adam, the discount and exploration.

``Hyperparameters`` is the base of the three algorithms' own classes
(``episodic_a2c.EpisodicA2C``, ``a2c.A2C``, ``ppo.PPO``); it is not trained by itself. Its
leaves (learning rates, discount, entropy weight, exploring starts, ...) may be traced and
vmapped, so ``apnjax.sweep`` runs many values in one compiled program; its static fields fix
shapes and code paths.
"""

from __future__ import annotations

from typing import Any, ClassVar

from apnjax import _checks
from apnjax._pytree import pytree_dataclass, static
from apnjax.agents import rollouts

ROW_UPDATES = ("dense", "deferred", "lazy")
# What the critic of the auto-resetting algorithms sees: the cell (the paper's) or the position.
CRITIC_INPUTS = ("cell", "position")


@pytree_dataclass
class Hyperparameters:
    """The settings the algorithms share (the base of their frozen pytree dataclasses).

    Attributes:
        actor_lr: Adam learning rate of the actor (paper: 1e-4).
        critic_lr: Adam learning rate of the critic (paper: 2e-4).
        final_lr_fraction: both learning rates decay linearly to this fraction of their
            initial value over the run's Adam steps (1.0: constant).
        discount: the discount of returns, in (0, 1].
        adam_eps: Adam's eps, added to the root of the second moment (> 0; PyTorch's and
            optax's default 1e-8, which the paper does not state). Below a gradient scale of
            about eps Adam stops dividing by it, so a larger eps keeps the step of a weight
            whose gradient is tiny (a saturated or rarely visited cell) proportional to that
            gradient instead of about the learning rate.
        entropy_coef: weight of the entropy bonus (>= 0; paper: 0).
        exploring_starts: the fraction of training episodes that start at a point drawn
            uniformly over the domain instead of ``env.start`` (in [0, 1]; paper: 0). A
            departure from the paper that lets exploration find the target from nearby; the
            greedy evaluation always starts at ``env.start``.
        max_grad_norm: clip each network's gradient to this global norm; None: no clipping.
        actor_hidden: widths of the actor's hidden layers (paper: (250, 50)).
        critic_hidden: width of the critic's hidden layer; None: the number of cells (paper).
        row_updates: how the cell tables (the first layer of both networks, one row per cell)
            are optimised: ``"dense"`` is ordinary Adam over the whole table (what PyTorch
            does); ``"deferred"`` is the same Adam at the cost of the visited rows only (an
            unvisited row's momentum steps are applied when it is next read or written;
            equal to dense up to Adam's eps term); ``"lazy"`` updates only the visited rows
            and lets the moments of unvisited rows pause (PyTorch's ``SparseAdam``: a
            different optimiser). Both row modes cost work proportional to the visited cells
            instead of the whole table.
        row_chunk: cells processed together when the networks are updated.
    """

    # Set by each algorithm: how it is named in reports.
    name: ClassVar[str] = ""

    actor_lr: Any = 1e-4
    critic_lr: Any = 2e-4
    final_lr_fraction: Any = 1.0
    discount: Any = 0.99
    adam_eps: Any = 1e-8
    entropy_coef: Any = 0.0
    exploring_starts: Any = 0.0
    max_grad_norm: float | None = static(default=None)
    actor_hidden: tuple[int, ...] = static(default=(250, 50))
    critic_hidden: int | None = static(default=None)
    row_updates: str = static(default="dense")
    row_chunk: int = static(default=64)

    def __post_init__(self):
        _checks.one_of("row_updates", self.row_updates, ROW_UPDATES)
        _checks.integer_at_least("row_chunk", self.row_chunk, 1)
        if not isinstance(self.actor_hidden, tuple) or not self.actor_hidden:
            raise ValueError(f"actor_hidden must be a non-empty tuple, got {self.actor_hidden!r}")
        for width in self.actor_hidden:
            _checks.integer_at_least("actor_hidden widths", width, 1)
        if self.critic_hidden is not None:
            _checks.integer_at_least("critic_hidden", self.critic_hidden, 1)
        if self.max_grad_norm is not None:
            _checks.positive("max_grad_norm", self.max_grad_norm)
        for name in ("actor_lr", "critic_lr"):
            _checks.positive(name, getattr(self, name))
        _checks.in_range("final_lr_fraction", self.final_lr_fraction, 0.0, 1.0, open_low=True)
        _checks.in_range("discount", self.discount, 0.0, 1.0, open_low=True)
        _checks.positive("adam_eps", self.adam_eps)
        _checks.in_range("entropy_coef", self.entropy_coef, 0.0, float("inf"))
        _checks.in_range("exploring_starts", self.exploring_starts, 0.0, 1.0)

    @property
    def epochs(self) -> int:
        """Optimisation passes over each batch (one gradient step each)."""
        return 1

    @property
    def ratio_clip(self):
        """PPO's clip range of the probability ratio; None: the plain policy gradient."""
        return None




@pytree_dataclass
class VectorisedHyperparameters(Hyperparameters):
    """What the two algorithms on auto-resetting episodes (``A2C``, ``PPO``) add.

    Attributes:
        gae_lambda: lambda of generalised advantage estimation, in [0, 1].
        n_envs: auto-resetting episodes run side by side.
        n_steps: steps of each of them per update (the batch is n_envs x n_steps).
        normalize_advantages: standardise the advantages over the batch.
        critic_input: what the critic sees, one of ``CRITIC_INPUTS``: ``"cell"`` (the
            paper's: the one-hot cell, as the actor) or ``"position"`` (a departure from the
            paper: ``networks.PositionCritic``, the critic's first-layer rows interpolated
            bilinearly between the cells' corners, so that the bootstrap at a batch's end
            and the baseline tell apart where in a cell a step lands). The policy sees the
            cell either way; environments that observe a sense vector or have continuous
            headings keep their own critic.
    """

    gae_lambda: Any = 0.9
    n_envs: int = static(default=256)
    n_steps: int = static(default=16)
    normalize_advantages: bool = static(default=False)
    critic_input: str = static(default="cell")

    def __post_init__(self):
        super().__post_init__()
        _checks.in_range("gae_lambda", self.gae_lambda, 0.0, 1.0)
        _checks.one_of("critic_input", self.critic_input, CRITIC_INPUTS)
        for name in ("n_envs", "n_steps"):
            _checks.integer_at_least(name, getattr(self, name), 1)

    def new_pool(self, key, cfg):
        """The ``n_envs`` episodes that run on from one update to the next."""
        return rollouts.new_pool(key, cfg)

    def collect(self, key, pool, nets, actor_params, critic_params, cfg, axes):
        """``n_envs`` x ``n_steps`` steps and their GAE targets (``rollouts``), with the
        rollout's log-probabilities where the loss takes a ratio (PPO).

        Returns:
            (``cell_batch.CellBatch``, the pool after the last step, ``UpdateStats``).
        """
        return rollouts.collect_step_batch(key, pool, nets, actor_params, critic_params, cfg,
                                           axes, keep_log_probs=self.ratio_clip is not None)


__all__ = ["CRITIC_INPUTS", "ROW_UPDATES", "Hyperparameters", "VectorisedHyperparameters"]
