"""The actor and critic networks of the paper, with a row-lookup first layer.

The paper feeds the one-hot image of the agent's cell to both networks. A dense layer on a
one-hot vector e_c is x @ W + b = W[c] + b, so the first layer here is that row lookup
(``CellDense``): the same function, the same parameters (``kernel`` of shape (n_cells,
features) and ``bias``, as in ``flax.linen.Dense``) and the same gradients, at a fraction of
the cost. Its input is the integer cell index from ``apnjax.env``.

An environment that observes a sense vector instead (``EnvParams.observation``) gets MLPs of
it (``SensingActor``, ``SensingCritic``), with the same widths and heads. A critic may also
see the continuous position while the actor sees the cell (``PositionCritic``, a departure
from the paper: ``VectorisedHyperparameters.critic_input``).

Both cell networks are plain flax modules of the cell index; ``n_cells`` only sets the table's
first dimension, so a module cloned with ``n_cells=m`` runs on a table of m gathered rows
(``with_rows``), which is how the trainer updates only the rows of visited cells.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from apnjax import env as environment
from apnjax.agents import policy_head, row_adam

Array = jax.Array


class CellDense(nn.Module):
    """A dense layer applied to the one-hot encoding of a cell index, as a row lookup.

    Attributes:
        n_cells: number of cells (rows of the kernel).
        features: output width.
    """

    n_cells: int
    features: int

    @nn.compact
    def __call__(self, cells: Array | None) -> Array:
        """The rows of ``cells`` plus the bias; ``cells=None``: of every row in order (the
        whole table: the trainer's tables of a chunk's gathered rows, without a gather
        by ``arange`` whose gradient XLA computes as a scatter-add)."""
        # Same initialisers as nn.Dense: lecun_normal sees fan_in = n_cells, as a dense layer
        # on the one-hot input would.
        kernel = self.param("kernel", nn.initializers.lecun_normal(),
                            (self.n_cells, self.features))
        bias = self.param("bias", nn.initializers.zeros, (self.features,))
        if cells is None:
            cells = jnp.arange(self.n_cells)
            rows = kernel
        else:
            rows = jnp.take(kernel, cells, axis=0)
        if self.has_variable("deferred", "mu"):
            deferred = {name: self.get_variable("deferred", name) for name in DEFERRED}
            rows = deferred_rows(rows, cells, deferred)
        return rows + bias


# What the "deferred" collection of a network's variables holds (``optimiser.current``).
DEFERRED = ("mu", "nu", "last", "future", "step", "rate", "eps")


def deferred_rows(rows: Array, cells: Array, deferred) -> Array:
    """``rows`` = table[cells], caught up to the present by the ``deferred`` collection (the
    deferred row Adam's state: ``apnjax.agents.row_adam.caught_up``)."""
    flat = cells.reshape(-1)
    caught, _, _ = row_adam.caught_up(
        rows.reshape(flat.shape[0], -1), jnp.take(deferred["mu"], flat, axis=0),
        jnp.take(deferred["nu"], flat, axis=0), jnp.take(deferred["last"], flat),
        deferred["future"], deferred["step"], deferred["rate"], deferred["eps"])
    return caught.reshape(rows.shape)


class Actor(nn.Module):
    """The policy: cell -> the policy head's output (``policy_head``): logits over the
    headings (softmax gives pi(a|s)), or the three numbers of a continuous heading's Gaussian.

    Attributes:
        n_cells: number of observation cells.
        n_outputs: width of the output (``policy_head.output_size``: the number of headings).
        hidden: widths of the hidden layers (paper: (250, 50)); ReLU activations.
    """

    n_cells: int
    n_outputs: int
    hidden: tuple[int, ...] = (250, 50)

    @nn.compact
    def __call__(self, cells: Array | None) -> Array:
        x = nn.relu(CellDense(self.n_cells, self.hidden[0], name="lookup")(cells))
        for index, width in enumerate(self.hidden[1:], start=1):
            x = nn.relu(nn.Dense(width, name=f"hidden_{index}")(x))
        # "logits" also for the continuous head: saved results keep one parameter layout.
        return nn.Dense(self.n_outputs, name="logits")(x)


class Critic(nn.Module):
    """The value function: cell -> V(s), one hidden ReLU layer.

    Attributes:
        n_cells: number of observation cells.
        hidden: width of the hidden layer (paper: the number of cells).
    """

    n_cells: int
    hidden: int

    @nn.compact
    def __call__(self, cells: Array | None) -> Array:
        x = nn.relu(CellDense(self.n_cells, self.hidden, name="lookup")(cells))
        return nn.Dense(1, name="value")(x)[..., 0]


class PositionCritic(nn.Module):
    """The value function of the continuous position: ``Critic`` with its cell table replaced
    by rows at the cells' corners, interpolated bilinearly (tent features), then ReLU and a
    linear output. At a cell's centre it is a cell critic of the four corner rows' mean; in
    between, V varies inside the cell, where ``Critic`` holds one value per cell.

    Its input is the position scaled to the unit square over the domain (``unit_position``).

    Attributes:
        resolution: (nx, ny) cells; the lattice has (nx + 1) x (ny + 1) nodes.
        hidden: width of the hidden layer (the rows' length).
    """

    resolution: tuple[int, int]
    hidden: int

    @nn.compact
    def __call__(self, unit_positions: Array) -> Array:
        shape = (self.resolution[0] + 1, self.resolution[1] + 1)
        # As CellDense's table: lecun_normal sees fan_in = the number of rows.
        nodes = self.param("nodes", nn.initializers.lecun_normal(),
                           (shape[0] * shape[1], self.hidden))
        bias = self.param("bias", nn.initializers.zeros, (self.hidden,))
        x = nn.relu(bilinear(nodes.reshape(*shape, self.hidden), unit_positions) + bias)
        return nn.Dense(1, name="value")(x)[..., 0]


def unit_position(positions: Array, env_params: environment.EnvParams) -> Array:
    """``positions`` (..., 2) scaled to the unit square over the domain (``PositionCritic``'s
    input)."""
    domain = jnp.asarray(env_params.domain, jnp.float32)
    lower, upper = domain[jnp.array([0, 2])], domain[jnp.array([1, 3])]
    return (positions - lower) / (upper - lower)


def bilinear(nodes: Array, unit_positions: Array) -> Array:
    """Bilinear interpolation of ``nodes`` ((nx + 1, ny + 1, *features) values on a lattice
    spanning the unit square) at ``unit_positions`` (..., 2): shape (..., *features); points
    outside take the nearest edge's value."""
    cells = jnp.array(nodes.shape[:2], jnp.float32) - 1.0
    scaled = jnp.clip(unit_positions * cells, 0.0, cells)
    corner = jnp.minimum(jnp.floor(scaled), cells - 1.0)
    features = (None,) * (nodes.ndim - 2)
    fx, fy = (f[(..., *features)] for f in jnp.moveaxis(scaled - corner, -1, 0))
    ix, iy = jnp.moveaxis(corner.astype(jnp.int32), -1, 0)
    return ((1 - fx) * (1 - fy) * nodes[ix, iy] + fx * (1 - fy) * nodes[ix + 1, iy]
            + (1 - fx) * fy * nodes[ix, iy + 1] + fx * fy * nodes[ix + 1, iy + 1])


class SensingActor(nn.Module):
    """The policy of a sense vector (``EnvParams.observation`` beyond the cell): an MLP
    with the actor's hidden widths, observation -> the policy head's output (as ``Actor``).

    Attributes:
        n_outputs: width of the output (``policy_head.output_size``).
        hidden: widths of the hidden layers; ReLU activations.
    """

    n_outputs: int
    hidden: tuple[int, ...] = (250, 50)

    @nn.compact
    def __call__(self, obs: Array) -> Array:
        x = obs
        for index, width in enumerate(self.hidden):
            x = nn.relu(nn.Dense(width, name=f"hidden_{index}")(x))
        return nn.Dense(self.n_outputs, name="logits")(x)


class SensingCritic(nn.Module):
    """The value function of a sense vector: one hidden ReLU layer, as ``Critic``.

    Attributes:
        hidden: width of the hidden layer.
    """

    hidden: int

    @nn.compact
    def __call__(self, obs: Array) -> Array:
        x = nn.relu(nn.Dense(self.hidden, name="hidden")(obs))
        return nn.Dense(1, name="value")(x)[..., 0]


def make_networks(env_params: environment.EnvParams, actor_hidden: tuple[int, ...],
                  critic_hidden: int, critic_input: str = "cell") -> tuple[nn.Module, nn.Module]:
    """The actor and critic for an environment: of the cell index (the paper's) or, where
    the environment observes a sense vector, MLPs of it; with ``critic_input="position"``
    the critic is a ``PositionCritic`` of ``critic_hidden`` units."""
    outputs = policy_head.output_size(env_params)
    if not env_params.sees_cell:
        return SensingActor(outputs, tuple(actor_hidden)), SensingCritic(critic_hidden)
    actor = Actor(env_params.n_cells, outputs, tuple(actor_hidden))
    if critic_input == "position":
        return actor, PositionCritic(tuple(env_params.resolution), critic_hidden)
    return actor, Critic(env_params.n_cells, critic_hidden)


def has_table(variables) -> bool:
    """Whether a network's variables hold a cell table (``CellDense``'s ``lookup``)."""
    return "lookup" in variables["params"]


def current_rows(variables, cells: Array) -> tuple[Array, dict]:
    """(table[cells] as the network applies it, the variables without a "deferred"
    collection): the rows a network restricted to ``cells`` starts from."""
    rows = jnp.take(table(variables), cells, axis=0)
    if "deferred" not in variables:
        return rows, variables
    rest = {name: value for name, value in variables.items() if name != "deferred"}
    return deferred_rows(rows, cells, variables["deferred"]["lookup"]), rest


def batch_ndim(variables) -> int:
    """How many leading batch axes (seeds, sweep values) an actor's variables carry: those
    before its output layer's (width, outputs) kernel, cell table or not."""
    return variables["params"]["logits"]["kernel"].ndim - 2


def table(variables) -> Array:
    """The cell table (first-layer kernel, shape (n_cells, width)) of a network's variables."""
    return variables["params"]["lookup"]["kernel"]


def with_table(variables, kernel: Array):
    """The variables with the cell table replaced by ``kernel`` (e.g. a few gathered rows)."""
    params = dict(variables["params"])
    params["lookup"] = {**params["lookup"], "kernel": kernel}
    return {**variables, "params": params}


def without_table(variables):
    """The variables minus the cell table: the parameters shared by all cells."""
    params = dict(variables["params"])
    params["lookup"] = {k: v for k, v in params["lookup"].items() if k != "kernel"}
    return {**variables, "params": params}


def with_rows(module: nn.Module, variables, cells: Array) -> tuple[nn.Module, dict]:
    """A network restricted to the rows of ``cells``: apply it to ``arange(len(cells))``, or
    to ``None`` (all its rows in order, without a gather: what the trainer does).

    Returns:
        (module with ``n_cells = len(cells)``, variables whose table is ``table[cells]``);
        gradients with respect to those variables are the gradients of the gathered rows.
    """
    rows = jnp.take(table(variables), cells, axis=0)
    return module.clone(n_cells=cells.shape[0]), with_table(variables, rows)


def greedy_rollout(actor: nn.Module, actor_params, env_params: environment.EnvParams,
                   key: Array | None = None, start: Array | None = None,
                   target: Array | None = None, rule: str = "mode"):
    """Runs the greedy policy (the most probable heading or, by ``rule``, the one nearest the
    policy's mean direction; a continuous policy's mean angle) once from the start (or from
    ``start``) to the target (or to ``target``).

    Args:
        actor: the policy network.
        actor_params: its variables.
        env_params: the environment.
        key: the episode's PRNG key (default ``jax.random.key(0)``); only a noisy
            environment reads it.
        start: (2,) where it starts (default ``env_params.start``).
        target: (2,) the target ball's centre (default ``env_params.target``).
        rule: how each cell's heading is read from its policy (``policy_head.greedy``).

    Returns:
        An ``apnjax.env.Trajectory`` (the episode limit ends a policy that cycles).
    """
    def policy(key, obs):
        del key
        return policy_head.greedy(actor.apply(actor_params, obs), env_params, rule)

    return environment.rollout(jax.random.key(0) if key is None else key, env_params, policy,
                               start, target)
