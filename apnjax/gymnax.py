"""The navigation environment as a ``gymnax`` environment, for PureJaxRL-style trainers.

``GymnaxNavigation`` *is* a ``gymnax.environments.environment.Environment``: ``reset_env`` /
``step_env`` call the pure ``apnjax.env.reset`` / ``step``, and gymnax's own ``step`` adds
its auto-reset and the time limit. Its parameters are ``apnjax.env.EnvParams`` (a pytree),
so they pass through jit and vmap and through gymnax's wrappers (``LogWrapper``,
``FlattenObservationWrapper``) unchanged::

    from apnjax.gymnax import GymnaxNavigation
    env = GymnaxNavigation.from_preset("linear-I", observation="image")
    params = env.default_params
    obs, state = env.reset(key, params)
    obs, state, reward, terminated, truncated, info = env.step(key, state, action, params)

Needs the ``gymnax`` package (the ``gymnax`` extra); the core never imports this module.
``info`` carries apnjax's ``arrived``, ``left_domain`` and ``arrival_time`` of the step.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from gymnax.environments import environment, spaces

from apnjax import _checks
from apnjax import env as core
from apnjax.presets import preset

OBSERVATIONS = ("cell", "image")


class GymnaxNavigation(environment.Environment):
    """A gymnax environment around ``apnjax.env``.

    Args:
        params: the default ``EnvParams`` (``default_params``); any other may be passed to
            ``reset``/``step`` (same resolution for the spaces to hold).
        observation: ``"cell"`` (the cell index, an int32 scalar: the paper's observation)
            or ``"image"`` (the one-hot gridworld image, float32 (nx, ny)). Where ``params``
            observe a sense vector (``EnvParams.observation``), ``"cell"`` passes it on.

    Raises:
        ValueError: an unknown ``observation``.
        TypeError: ``params`` is not an ``EnvParams``.
    """

    def __init__(self, params: core.EnvParams, observation: str = "cell"):
        super().__init__()
        if not isinstance(params, core.EnvParams):
            raise TypeError(f"params must be an apnjax EnvParams, got {type(params).__name__}")
        _checks.one_of("observation", observation, OBSERVATIONS)
        if not params.sees_cell and observation != "cell":
            raise ValueError(f"observation={observation!r} draws the cell; params observe the "
                             f"senses {params.observation}: leave observation='cell'")
        self._params = params
        self.observation = observation

    @classmethod
    def from_preset(cls, name: str, observation: str = "cell") -> GymnaxNavigation:
        """The environment of ``apnjax.preset(name)``."""
        return cls(preset(name).env, observation)

    @property
    def default_params(self) -> core.EnvParams:
        return self._params

    def _observe(self, cell: jax.Array, params: core.EnvParams) -> jax.Array:
        return core.one_hot_image(cell, params) if self.observation == "image" else cell

    def reset_env(self, key: jax.Array, params: core.EnvParams):
        cell, state = core.reset(key, params)
        return self._observe(cell, params), state

    def step_env(self, key: jax.Array, state: core.EnvState, action, params: core.EnvParams):
        cell, state, reward, terminated, _, info = core.step(key, state, action, params)
        # gymnax's step applies the time limit itself (is_truncated).
        return self._observe(cell, params), state, reward, terminated, info

    def is_truncated(self, state: core.EnvState, params: core.EnvParams) -> jax.Array:
        # EnvState.time is the physical time; the episode limit counts steps.
        return state.step >= params.max_steps

    @property
    def name(self) -> str:
        return "apnjax-navigation"

    @property
    def num_actions(self) -> int:
        # A continuous heading is one number (gymnax's convention for continuous actions).
        return 1 if self._params.continuous_headings else self._params.n_headings

    def action_space(self, params: core.EnvParams | None = None):
        params = self._params if params is None else params
        if params.continuous_headings:  # the heading angle
            return spaces.Box(-jnp.pi, jnp.pi, (), jnp.float32)
        return spaces.Discrete(params.n_headings)

    def observation_space(self, params: core.EnvParams | None = None):
        params = self._params if params is None else params
        nx, ny = params.resolution
        if not params.sees_cell:  # the sense vector of EnvParams.observation
            return spaces.Box(-jnp.inf, jnp.inf, (params.observation_size,), jnp.float32)
        if self.observation == "image":
            return spaces.Box(0.0, 1.0, (nx, ny), jnp.float32)
        return spaces.Discrete(nx * ny)

    def state_space(self, params: core.EnvParams | None = None) -> spaces.Dict:
        params = self._params if params is None else params
        x_min, x_max, y_min, y_max = params.domain
        return spaces.Dict({
            "position": spaces.Box(jnp.array([x_min, y_min]), jnp.array([x_max, y_max]), (2,)),
            "step": spaces.Discrete(params.max_steps + 1),
            "time": spaces.Box(0.0, jnp.inf, (), jnp.float32),
        })


__all__ = ["OBSERVATIONS", "GymnaxNavigation"]
