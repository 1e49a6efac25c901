"""A critic of the continuous position beside a policy of the cell (``critic_input="position"``).

A critic of the cell gives every point of a cell one value. Where GAE bootstraps -- at the
end of each batch of ``n_steps``, and through lambda < 1 at every step -- it then cannot tell
a step that lands near the target's side of a cell from one that lands on the far side,
although which of the two a heading brings is exactly what the policy gradient should see.
``networks.PositionCritic`` interpolates V bilinearly between the cells' corners instead; it
learns from the batch sample by sample (its own value loss, dense Adam over its node table),
while the actor's loss stays summed per cell (``cell_batch``). A departure from the paper,
whose critic sees the one-hot cell as its actor does.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp

from apnjax.agents.cell_batch import CellBatch

if TYPE_CHECKING:  # agents sit below the config layer: they only read its fields
    from apnjax.agents.networks import PositionCritic

Array = jax.Array


class ValueSamples(NamedTuple):
    """The critic's samples of a batch.

    Attributes:
        positions: (B, 2) where each sample's step started, scaled to the unit square
            (``networks.unit_position``).
        targets: (B,) the value targets.
        weight: (B,) each sample's weight in the value loss.
    """

    positions: Array
    targets: Array
    weight: Array


class PositionBatch(NamedTuple):
    """A batch whose actor loss is summed per cell and whose critic learns per sample."""

    actor: CellBatch  # its value weights are zero: the cell batch trains no critic
    critic: ValueSamples


def value_gradient(critic: PositionCritic, params, samples: ValueSamples):
    """The gradient of sum_j w_j (V(r_j) - target_j)^2 with respect to the critic's
    variables."""
    def loss(params):
        values = critic.apply(params, samples.positions)
        return jnp.sum(samples.weight * (values - samples.targets) ** 2)

    return jax.grad(loss)(params)


__all__ = ["PositionBatch", "ValueSamples", "value_gradient"]
