"""Tabular Q-learning on the navigation environment (SI section D), jitted and vmapped.

One Q table of shape (cells, headings) per seed, learned with the one-step update
Q(s, a) += lr (r + discount max_a' Q(s', a') - Q(s, a)) from epsilon-greedy actions, the
bootstrap dropped at termination (target or boundary) but kept at truncation (the episode
limit is not part of the task). The whole run is one ``lax.scan`` over environment steps
that resets an episode as soon as it ends, so ``train`` is a single compiled program for all
seeds. The SI trains for "4e6 generations" without saying whether a generation is a step
or an episode; ``n_steps`` counts environment steps.

The table starts at zero and ``argmax`` breaks ties towards the lowest heading index; with
negative step rewards this makes untried actions look best, which drives early exploration.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from apnjax import _checks, env, fields, presets
from apnjax.env import EnvParams

Array = jax.Array

# The SI's Q-learning setup (section D).
SI_RESOLUTION = (19, 43)  # 43 x 19 cells with the pipe across y: square cells of 0.05
SI_REWARD_STEP = -1.0
SI_REWARD_GOAL = 0.5
SI_BOUNDARY_REWARD = -100.0


class QLearningResult(NamedTuple):
    """The outcome of ``train``; every leaf has a leading seed axis.

    Attributes:
        q: (seeds, cells, headings) the learned Q tables.
        episodes: (seeds,) episodes completed during training.
        arrivals: (seeds,) of those, the ones that reached the target.
        greedy: the ``env.Trajectory`` of the greedy (argmax) policy of each table; its
            ``positions`` is the greedy path, ``arrived`` and ``time`` say whether and when
            it reached the target.
    """

    q: Array
    episodes: Array
    arrivals: Array
    greedy: env.Trajectory


def si_shear_env(k=-0.8) -> EnvParams:
    """The environment of the SI's Q-learning experiment: preset shear-II on 43 x 19 cells.

    The domain, start and target are those of preset ``shear-II``; the cells are 19 (x) by
    43 (y), square cells of 0.05 over its 0.95 x 2.15 domain. As the presets do (one cell =
    one step size = the target radius), dt and the target radius are 0.05, and max_steps is
    200, the preset's time limit of 10. Rewards R_t = -1 and R_G = 0.5; the boundary reward
    R_B = -100 is set through the environment's penalty multiplier * max_steps * R_t, so the
    multiplier is R_B / (max_steps R_t) = 0.5.

    Args:
        k: the shear flow strength (SI: -0.8).

    Returns:
        The ``EnvParams``.
    """
    base = presets.preset("shear-II").env
    cell = (base.domain[1] - base.domain[0]) / SI_RESOLUTION[0]
    max_steps = round(base.max_steps * base.dt / cell)
    return dataclasses.replace(
        base,
        field=fields.shear(k),
        resolution=SI_RESOLUTION,
        dt=cell,
        target_radius=cell,
        max_steps=max_steps,
        reward_step=SI_REWARD_STEP,
        reward_goal=SI_REWARD_GOAL,
        boundary_penalty_multiplier=SI_BOUNDARY_REWARD / (max_steps * SI_REWARD_STEP),
    )


def greedy_policy(q: Array) -> Callable[[Array, Array], Array]:
    """The policy ``(key, obs) -> argmax_a q[obs, a]`` for ``env.rollout``."""
    return lambda key, obs: jnp.argmax(q[obs]).astype(jnp.int32)


def _check_rates(n_steps, learning_rate, epsilon, epsilon_final, discount) -> None:
    _checks.integer_at_least("n_steps", n_steps, 1)
    for name, value, low_open in (
        ("learning_rate", learning_rate, True),
        ("epsilon", epsilon, False),
        ("epsilon_final", epsilon_final, False),
        ("discount", discount, False),
    ):
        value = float(value)
        above_zero = value > 0.0 if low_open else value >= 0.0
        if not (np.isfinite(value) and above_zero and value <= 1.0):
            interval = "(0, 1]" if low_open else "[0, 1]"
            raise ValueError(f"{name} must lie in {interval}, got {value!r}")


def make_train(
    params: EnvParams,
    n_steps: int,
    *,
    learning_rate=0.1,
    epsilon=0.25,
    discount=0.9,
    epsilon_final=None,
) -> Callable[[Array], QLearningResult]:
    """The pure training function of one seed, ``train_one(key) -> QLearningResult``.

    Args:
        params: the environment.
        n_steps: environment steps of training (the SI's "4e6 generations").
        learning_rate: the step size of the update, in (0, 1] (SI: 0.1).
        epsilon: the exploration probability at the start, in [0, 1] (SI: 0.25).
        discount: the discount factor, in [0, 1] (SI: 0.9).
        epsilon_final: if given, epsilon decays linearly to this value over the run;
            default: constant ``epsilon``.

    Returns:
        ``train_one``, jittable and vmappable over keys; its result has no seed axis.

    Raises:
        TypeError: ``params`` is not an ``EnvParams`` or ``n_steps`` not an integer.
        ValueError: rates outside their ranges, ``n_steps`` < 1 or continuous headings.
    """
    if not isinstance(params, EnvParams):
        raise TypeError(f"params must be an apnjax.env.EnvParams, got {type(params).__name__}")
    _checks.discrete_headings("tabular Q-learning", params)
    epsilon_final = epsilon if epsilon_final is None else epsilon_final
    _check_rates(n_steps, learning_rate, epsilon, epsilon_final, discount)
    n_actions = params.n_headings

    def train_one(key: Array) -> QLearningResult:
        key, reset_key = jax.random.split(key)
        obs, state = env.reset(reset_key, params)
        q = jnp.zeros((params.n_cells, n_actions), dtype=jnp.float32)

        def one_step(carry, step_index):
            q, obs, state, key, episodes, arrivals = carry
            # One key split and one draw a step serve exploration and the (deterministic)
            # environment alike: a tabular step is cheap, so sampling is not.
            key, step_key = jax.random.split(key)
            explore_draw, action_draw = jax.random.uniform(step_key, (2,))
            progress = step_index / max(n_steps - 1, 1)
            exploration = epsilon + (epsilon_final - epsilon) * progress
            random_action = jnp.minimum(
                (action_draw * n_actions).astype(jnp.int32), n_actions - 1
            )
            action = jnp.where(explore_draw < exploration, random_action, jnp.argmax(q[obs]))
            next_obs, next_state, reward, terminated, truncated, info = env.step(
                jax.random.fold_in(step_key, 1), state, action, params
            )
            bootstrap = jnp.where(terminated, 0.0, discount * jnp.max(q[next_obs]))
            q = q.at[obs, action].add(learning_rate * (reward + bootstrap - q[obs, action]))
            done = terminated | truncated
            obs, state = env.auto_reset(done, env.reset(step_key, params), (next_obs, next_state))
            episodes = episodes + done.astype(jnp.int32)
            arrivals = arrivals + info["arrived"].astype(jnp.int32)
            return (q, obs, state, key, episodes, arrivals), None

        initial = (q, obs, state, key, jnp.int32(0), jnp.int32(0))
        (q, _, _, key, episodes, arrivals), _ = jax.lax.scan(
            one_step, initial, jnp.arange(n_steps)
        )
        greedy = env.rollout(key, params, greedy_policy(q))
        return QLearningResult(q=q, episodes=episodes, arrivals=arrivals, greedy=greedy)

    return train_one


def train(params: EnvParams, keys: Array, n_steps: int, **options) -> QLearningResult:
    """Trains one Q table per key in one jitted, vmapped program.

    Args:
        params: the environment (e.g. ``si_shear_env()``).
        keys: PRNG keys with a leading seed axis, e.g.
            ``jax.random.split(jax.random.key(0), 20)``.
        n_steps: environment steps of training per seed.
        **options: ``learning_rate``, ``epsilon``, ``discount``, ``epsilon_final`` (see
            ``make_train``).

    Returns:
        A ``QLearningResult`` with a leading seed axis.

    Raises:
        TypeError, ValueError: as ``make_train``; also ``keys`` without a seed axis.
    """
    keys = jnp.asarray(keys)
    is_typed = jnp.issubdtype(keys.dtype, jax.dtypes.prng_key)
    if keys.ndim != (1 if is_typed else 2):
        raise ValueError(
            "keys must have a leading seed axis (e.g. jax.random.split(key, n)), "
            f"got shape {keys.shape}"
        )
    return jax.jit(jax.vmap(make_train(params, n_steps, **options)))(keys)
