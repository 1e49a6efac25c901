"""The policy's distribution over actions, made from the actor's output.

Discrete headings (the paper's): the actor outputs logits over the ``n_headings`` headings
and the policy is their softmax. Continuous headings (``EnvParams(n_headings=None)``): the
actor outputs three numbers (a, b, s) and the policy is a Gaussian over the heading angle with
mean atan2(b, a) (a direction with no seam at +-pi) and log standard deviation
``MIN_LOG_STD + softplus(s + INITIAL_LOG_STD - MIN_LOG_STD)`` (about s + INITIAL_LOG_STD,
never below ``MIN_LOG_STD``; s = 0 at initialisation gives a spread of about pi radians, a
nearly uniform heading). The environment steers at the angle
modulo 2 pi, so the Gaussian over the real line is an exact policy (a wrapped Gaussian over
the circle) whose likelihood ratios and policy gradients are those of the unwrapped sample.

``distribution(outputs, env)`` turns the output into the distribution's parameters (the
log-probabilities, or the mean angle and the log standard deviation); ``sample``,
``log_prob`` and ``entropy`` read those; ``greedy`` gives the greedy action of an output by
one of ``GREEDY_RULES``: the most probable heading (``"mode"``) or the heading
nearest the policy's mean direction (``"mean"``).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from apnjax import _checks

Array = jax.Array

# The narrowest continuous policy: a spread of exp(-5) = 0.4 degrees.
MIN_LOG_STD = -5.0
# The spread at initialisation (output s = 0): pi radians, nearly uniform once wrapped to the
# circle, as the discrete head's initial softmax is. A spread of one radian instead made the
# initial policy follow each cell's random mean direction, a random vector field that traps
# or ejects the swimmer: on linear-I no sampled episode found the target (2 seeds x 800
# updates).
INITIAL_LOG_STD = math.log(math.pi)
_GAUSSIAN_ENTROPY = 0.5 * math.log(2.0 * math.pi * math.e)
# How a deterministic heading is read from a cell's policy (the paper does not say how it
# read its paths): the most probable heading, or the heading nearest the mean direction of
# pi(.|s). The mode of a broad softmax over 60 headings jumps by a heading or more between
# neighbouring cells where its mean does not (BENCHMARKS.md, "The greedy heading: mode or
# mean").
GREEDY_RULES = ("mode", "mean")


def output_size(env_params) -> int:
    """The width of the actor's output for an environment's actions."""
    return 3 if env_params.continuous_headings else env_params.n_headings


def distribution(outputs: Array, env_params) -> Array:
    """The distribution's parameters along the last axis: log pi(m) of every heading, or
    (mean angle, log standard deviation) of the continuous heading."""
    if not env_params.continuous_headings:
        return jax.nn.log_softmax(outputs)
    mean = jnp.arctan2(outputs[..., 1], outputs[..., 0])
    log_std = MIN_LOG_STD + jax.nn.softplus(outputs[..., 2] + INITIAL_LOG_STD - MIN_LOG_STD)
    return jnp.stack([mean, log_std], axis=-1)


def sample(key: Array, dist: Array, env_params) -> tuple[Array, Array]:
    """One action per row of ``dist`` and its log-probability."""
    return sample_with(draw(key, dist.shape[:-1], env_params), dist, env_params)


def draw(key: Array, rows: tuple[int, ...], env_params) -> Array:
    """The random numbers ``sample`` reads for distributions of batch shape ``rows``
    (``dist.shape[:-1]``): a standard normal per row (continuous headings, shape ``rows``) or
    a uniform per row (discrete, shape ``rows + (1,)``). Drawn apart from their use, so that
    a rollout can draw a whole window's at once (``sample_with``)."""
    rows = tuple(rows)
    if env_params.continuous_headings:
        return jax.random.normal(key, rows)
    return jax.random.uniform(key, rows + (1,))


def sample_with(noise: Array, dist: Array, env_params) -> tuple[Array, Array]:
    """``sample`` with its random numbers given (``draw``'s)."""
    if env_params.continuous_headings:
        mean, log_std = dist[..., 0], dist[..., 1]
        action = mean + jnp.exp(log_std) * noise
        return action, _gaussian_log_prob(noise, log_std)
    # By inverse CDF: one uniform per row.
    cumulative = jnp.cumsum(jnp.exp(dist), axis=-1)
    uniform = noise * cumulative[..., -1:]
    action = jnp.minimum(jnp.sum(cumulative < uniform, axis=-1), dist.shape[-1] - 1)
    log_prob = jnp.take_along_axis(dist, action[..., None], -1)[..., 0]
    return action.astype(jnp.int32), log_prob


def log_prob(dist: Array, actions: Array, env_params) -> Array:
    """log pi(action) under ``dist`` (row by row)."""
    if env_params.continuous_headings:
        mean, log_std = dist[..., 0], dist[..., 1]
        return _gaussian_log_prob((actions - mean) * jnp.exp(-log_std), log_std)
    return jnp.take_along_axis(dist, actions[..., None], axis=-1)[..., 0]


def entropy(dist: Array, env_params) -> Array:
    """The entropy of each row's distribution (differential for continuous headings)."""
    if env_params.continuous_headings:
        return _GAUSSIAN_ENTROPY + dist[..., 1]
    return -jnp.sum(jnp.exp(dist) * dist, axis=-1)


def greedy(outputs: Array, env_params, rule: str = "mode") -> Array:
    """The greedy action of the actor's output.

    Args:
        outputs: the actor's output (last axis: the logits, or a continuous head's three).
        env_params: the environment (its headings).
        rule: one of ``GREEDY_RULES``. ``"mode"``: the most probable heading index;
            ``"mean"``: the index of the heading nearest the circular mean of the softmax's
            headings, sum_m pi(m) n(psi_m) (the most probable one where that sum is zero).
            With continuous headings both are the Gaussian's mean angle.

    Returns:
        The action of every row: heading indices (int32) or angles.
    """
    _checks.one_of("rule", rule, GREEDY_RULES)
    if env_params.continuous_headings:
        return jnp.arctan2(outputs[..., 1], outputs[..., 0])
    mode = jnp.argmax(outputs, axis=-1).astype(jnp.int32)
    if rule == "mode":
        return mode
    n_headings = outputs.shape[-1]
    probabilities = jax.nn.softmax(outputs, axis=-1)
    angles = 2.0 * jnp.pi * jnp.arange(n_headings) / n_headings
    mean_x = probabilities @ jnp.cos(angles)
    mean_y = probabilities @ jnp.sin(angles)
    nearest = jnp.round(jnp.arctan2(mean_y, mean_x) * n_headings / (2.0 * jnp.pi))
    nearest = jnp.mod(nearest.astype(jnp.int32), n_headings)
    # A policy symmetric about its centre has no mean direction.
    return jnp.where(jnp.hypot(mean_x, mean_y) > 1e-6, nearest, mode)


def _gaussian_log_prob(standardised: Array, log_std: Array) -> Array:
    return -0.5 * standardised**2 - log_std - 0.5 * math.log(2.0 * math.pi)


__all__ = ["GREEDY_RULES", "MIN_LOG_STD", "distribution", "draw", "entropy", "greedy",
           "log_prob", "output_size", "sample", "sample_with"]
