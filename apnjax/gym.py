"""A Gymnasium face of the navigation environment, for any Gymnasium user (e.g. Stable-Baselines3).

``NavigationEnv`` wraps the pure ``apnjax.env`` in a stateful ``gymnasium.Env``: one jitted
``env.step`` per call, with the environment parameters baked into the compiled step, so a
host loop pays one dispatch and one transfer per step. Compiled with the parameters as
constants, it agrees with ``env.step`` to float rounding (not bit for bit). The core never
imports this module (nor gymnasium); import it only when you want the Gymnasium API::

    from apnjax.gym import NavigationEnv
    env = NavigationEnv.from_preset("linear-I", observation="image")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

Importing it also registers every preset with Gymnasium as ``apnjax/<preset>-v0``, e.g.
``gymnasium.make("apnjax/linear-I-v0", observation="image")``.

For many agents at once, vmap ``apnjax.env.step`` instead: a per-step host loop is orders of
magnitude slower than the jitted program.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from apnjax import env as core
from apnjax.presets import PRESETS, preset

OBSERVATIONS = ("cell", "image", "one_hot")


def _compiled_step(params: core.EnvParams):
    """One jitted env step for fixed ``params``.

    The step's outputs come back packed in one int32 and one float32 vector: a host loop
    pays per array fetched, and fetching them unpacked cost several times the step itself.
    """

    def step(key, state, action):
        key, step_key = jax.random.split(key)
        cell, state, reward, terminated, truncated, info = core.step(
            step_key, state, action, params
        )
        flags = (terminated, truncated, info["arrived"], info["left_domain"])
        ints = jnp.stack([cell, state.step, *(flag.astype(jnp.int32) for flag in flags)])
        floats = jnp.stack(
            [reward, info["arrival_time"], state.time, state.position[0], state.position[1]]
        )
        return key, state, ints, floats

    return jax.jit(step)


def _compiled_reset(params: core.EnvParams):
    """One jitted env reset for fixed ``params``, from an integer seed."""

    def reset(seed):
        key, reset_key = jax.random.split(jax.random.key(seed))
        cell, state = core.reset(reset_key, params)
        return key, cell, state

    return jax.jit(reset)


class NavigationEnv(gymnasium.Env):
    """The paper's environment as a ``gymnasium.Env``.

    Action space: ``Discrete(n_headings)``, action m steering at heading 2 pi m / n_headings;
    with continuous headings (``n_headings=None``) ``Box(-pi, pi, (1,), float32)``, the
    heading angle.
    Observation space: ``Discrete(n_cells)`` (the cell index, ``observation="cell"``), the
    one-hot gridworld image ``Box(0, 1, (nx, ny), float32)`` the paper feeds its networks
    (``observation="image"``, as ``apnjax.env.one_hot_image``) or the same image flattened to
    ``Box(0, 1, (n_cells,), float32)`` (``observation="one_hot"``, what MLP libraries such as
    SB3 prefer). Where ``params`` observe a sense vector (``EnvParams.observation``),
    ``observation="cell"`` passes it on as ``Box(-inf, inf, (observation_size,), float32)``.
    Rewards, termination (target reached or domain left) and truncation
    (``max_steps`` reached) are those of ``apnjax.env.step``.

    ``info`` holds ``arrived``, ``left_domain`` (bools), ``arrival_time`` (exact time the
    target ball was entered; inf if not), ``time`` (elapsed continuous time), ``position``
    (float32 array (2,)) and ``step`` (steps taken).

    Attributes:
        params: the wrapped ``apnjax.env.EnvParams``.
        observation: ``"cell"``, ``"image"`` or ``"one_hot"``.
    """

    metadata = {"render_modes": []}

    def __init__(self, params: core.EnvParams, observation: str = "cell"):
        """Wraps ``params``.

        Args:
            params: the environment (e.g. ``apnjax.presets.preset(name).env``).
            observation: ``"cell"`` (the cell index), ``"image"`` (the one-hot image) or
                ``"one_hot"`` (the image flattened).

        Raises:
            TypeError: ``params`` is not an ``EnvParams``.
            ValueError: unknown ``observation``.
        """
        if not isinstance(params, core.EnvParams):
            raise TypeError(f"params must be an apnjax.env.EnvParams, got {type(params).__name__}")
        if observation not in OBSERVATIONS:
            raise ValueError(
                f"observation must be one of {', '.join(OBSERVATIONS)}, got {observation!r}"
            )
        if not params.sees_cell and observation != "cell":
            raise ValueError(f"observation={observation!r} draws the cell; params observe the "
                             f"senses {params.observation}: leave observation='cell'")
        self.params = params
        self.observation = observation
        nx, ny = params.resolution
        if params.continuous_headings:
            self.action_space = spaces.Box(-np.pi, np.pi, (1,), np.float32)
        else:
            self.action_space = spaces.Discrete(params.n_headings)
        if not params.sees_cell:  # the sense vector of EnvParams.observation
            self.observation_space = spaces.Box(-np.inf, np.inf, (params.observation_size,),
                                                np.float32)
        elif observation == "cell":
            self.observation_space = spaces.Discrete(params.n_cells)
        else:
            shape = (nx, ny) if observation == "image" else (params.n_cells,)
            self.observation_space = spaces.Box(0.0, 1.0, shape=shape, dtype=np.float32)
        self._step = _compiled_step(params)
        self._reset = _compiled_reset(params)
        self._key = None
        self._state = None

    @classmethod
    def from_preset(cls, name: str, observation: str = "cell") -> NavigationEnv:
        """The environment of one of the paper's presets (see ``apnjax.presets.PRESETS``).

        Raises:
            ValueError: unknown preset name or ``observation``.
        """
        return cls(preset(name).env, observation=observation)

    def _observe(self, cell):
        if not self.params.sees_cell:
            return np.asarray(cell, dtype=np.float32)
        cell = int(cell)
        if self.observation == "cell":
            return np.int64(cell)
        image = np.zeros(self.observation_space.shape, dtype=np.float32)
        image.flat[cell] = 1.0  # cell index i_x * ny + i_y is the row-major flat index
        return image

    @staticmethod
    def _info(arrived, left_domain, arrival_time, time, position, step) -> dict[str, Any]:
        return {
            "arrived": bool(arrived),
            "left_domain": bool(left_domain),
            "arrival_time": float(arrival_time),
            "time": float(time),
            "position": np.asarray(position, dtype=np.float32),
            "step": int(step),
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Starts an episode at the start point.

        Args:
            seed: seeds ``self.np_random`` and the JAX key of the steps (the dynamics are
                deterministic; the key is kept for the ``env.step`` signature).
            options: unused.

        Returns:
            (observation, info).
        """
        super().reset(seed=seed)
        self._key, cell, self._state = self._reset(np.int32(self.np_random.integers(2**31)))
        info = self._info(False, False, np.inf, 0.0, np.asarray(self._state.position), 0)
        return self._observe(cell), info

    def step(self, action):
        """Moves the particle for one step at heading ``action``.

        Args:
            action: an integer in ``[0, n_headings)``, or with continuous headings the angle
                in ``[-pi, pi]`` (a scalar or an array of shape (1,)).

        Returns:
            (observation, reward, terminated, truncated, info).

        Raises:
            RuntimeError: called before ``reset``.
            ValueError: ``action`` outside the action space.
        """
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        if self.params.continuous_headings:
            angle = np.asarray(action, np.float32).reshape(-1)
            if not self.action_space.contains(angle):
                raise ValueError(f"action must be a heading angle in [-pi, pi], got {action!r}")
            action = angle[0]
        elif not self.action_space.contains(action):
            raise ValueError(
                f"action must be an integer in [0, {self.action_space.n}), got {action!r}"
            )
        action = np.asarray(action, self.params.action_dtype)
        self._key, self._state, ints, floats = self._step(self._key, self._state, action)
        cell, step, terminated, truncated, arrived, left_domain = np.asarray(ints).tolist()
        reward, arrival_time, time, x, y = np.asarray(floats).tolist()
        info = self._info(arrived, left_domain, arrival_time, time, (x, y), step)
        return self._observe(cell), reward, bool(terminated), bool(truncated), info


def env_id(name: str) -> str:
    """The Gymnasium id under which preset ``name`` is registered: ``apnjax/<name>-v0``."""
    return f"apnjax/{name}-v0"


def _register_presets() -> None:
    for name in PRESETS:
        gymnasium.register(
            env_id(name), entry_point=NavigationEnv.from_preset, kwargs={"name": name}
        )


_register_presets()
