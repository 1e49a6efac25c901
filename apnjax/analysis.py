"""Per-seed analysis of a training result: greedy paths, the best seed, the policy's heading
map and the critic's value map, degenerate trajectories (SI Fig. E.1).

The *best seed* is the one whose greedy path arrives first (if none arrives, the one that
ends nearest the target).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from apnjax import env as environment
from apnjax import polishing
from apnjax.agents import cell_batch, networks
from apnjax.env import EnvParams
from apnjax.optimal.gap import resample_path


def greedy_paths(result) -> list[np.ndarray]:
    """Each seed's final greedy path, (n_i, 2) arrays (start to where the episode ended)."""
    positions = np.asarray(result.greedy.positions)
    lengths = np.asarray(result.greedy.length)
    return [positions[i, : int(lengths[i]) + 1] for i in range(len(lengths))]


def best_seed(result) -> int:
    """The seed whose greedy path arrives first (none arrives: the one ending nearest)."""
    times = np.asarray(result.arrival_time)
    if np.isfinite(times).any():
        return int(np.argmin(times))
    ends = np.array([path[-1] for path in greedy_paths(result)])
    target = np.asarray(result.config.env.target, dtype=float)
    return int(np.argmin(np.linalg.norm(ends - target, axis=-1)))


def _seed_params(params, seed: int):
    return jax.tree.map(lambda leaf: leaf[seed], params)


def _cell_grid(values: jax.Array, env: EnvParams) -> np.ndarray:
    return np.asarray(values).reshape(env.resolution)  # cell i_x * ny + i_y -> [i_x, i_y]


def policy_headings(result, seed: int) -> np.ndarray:
    """The greedy heading (radians in [0, 2 pi)) of every cell for one seed, shape (nx, ny),
    read by the run's ``config.greedy`` rule."""
    cfg = result.config
    actor = cell_batch.networks_for(cfg).actor
    greedy = polishing.greedy_table(actor, _seed_params(result.state.actor.params, seed),
                                    cfg.env, cfg.greedy)
    return _cell_grid(jnp.mod(environment.heading_of(greedy, cfg.env), 2.0 * jnp.pi), cfg.env)


def critic_values(result, seed: int) -> np.ndarray:
    """The critic's value V of every cell for one seed, shape (nx, ny) (a critic of the
    position: at the cells' centres)."""
    cfg = result.config
    critic = cell_batch.networks_for(cfg).critic
    inputs = (networks.unit_position(environment.cell_centers(cfg.env), cfg.env)
              if cfg.critic_input == "position" else jnp.arange(cfg.env.n_cells))
    values = critic.apply(_seed_params(result.state.critic.params, seed), inputs)
    return _cell_grid(values, cfg.env)


def degenerate_pair(result) -> tuple[int, ...]:
    """Two reaching seeds with the same step count whose paths differ most (SI Fig. E.1).

    Returns:
        (i, j) seed indices, or () when no two reaching seeds share a step count with
        different paths.
    """
    reached = np.asarray(result.reached)
    steps = np.asarray(result.greedy.length)
    paths = [resample_path(p) for p in greedy_paths(result)]
    best, pair = 0.0, ()
    for i in range(len(steps)):
        for j in range(i + 1, len(steps)):
            if reached[i] and reached[j] and steps[i] == steps[j]:
                separation = float(np.max(np.linalg.norm(paths[i] - paths[j], axis=-1)))
                if separation > best:
                    best, pair = separation, (i, j)
    return pair


__all__ = ["best_seed", "critic_values", "degenerate_pair", "greedy_paths", "policy_headings"]
