"""The paper's eight environments (Table B.1), and the worlds beyond it, in one table.

Table B.1 gives k, the grid resolution, the step size and the training length. The paper
states one geometry (linear flow from (0, 0) to (5, 5)); everything else in ``_TABLE`` marked
*inferred* was chosen to match Table B.1 (one grid cell = one step size) and the figures.
The episode limit ``max_steps`` is not given by the paper either (*inferred*: about four
times the optimal step count).

``WORLDS`` are environments the paper does not have, from the field's other navigation
studies: a Taylor-Green vortex array to cross, a cylinder in a stream to get around (an
obstacle), and the unsteady double gyre to cross. Their geometry, step and training length
are ours, stated in their descriptions.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from apnjax import fields, obstacles
from apnjax.env import EnvParams


@dataclasses.dataclass(frozen=True)
class Preset:
    """One of the paper's environments and its training length; how to train it is a
    recipe's business (``apnjax.config.paper(preset)``, ``apnjax.config.fast(preset)``).

    Attributes:
        name: the preset's name, e.g. ``"linear-I"``.
        env: the environment parameters.
        training_episodes: the paper's training length (Table B.1), in episodes.
        description: what the preset is and which of its values are inferred.
    """

    name: str
    env: EnvParams
    training_episodes: int
    description: str


@dataclasses.dataclass(frozen=True)
class _Row:
    make_field: Callable[[], fields.Field]
    resolution: tuple[int, int]
    dt: float
    domain: tuple[float, float, float, float]
    start: tuple[float, float]
    target: tuple[float, float]
    max_steps: int
    training_episodes: int
    reward_goal: float = 10.0
    boundary_penalty_multiplier: float = 1.0
    description: str = ""
    obstacles: tuple = ()


_LINEAR_BOX = (-0.15, 5.15, -0.15, 5.15)  # inferred: 53 cells of 0.1 around [0, 5]^2
_SHEAR_BOX = (-0.475, 0.475, -1.075, 1.075)  # inferred: 38 x 86 cells of 0.025, walls y = +-1
_GRF_BOX = (0.0, 10.0, 0.0, 10.0)  # inferred: 50 cells of 0.2; potential on 500^2 nodes
_GRF_SEED = 0  # inferred: the paper's realisation is unknown

_TABLE: dict[str, _Row] = {
    "linear-I": _Row(
        lambda: fields.linear(0.6), (53, 53), 0.1, _LINEAR_BOX, (0.0, 0.0), (5.0, 5.0), 200,
        260_000, description="Linear flow (k x, 0), k = 0.6 (Fig. 3a). Inferred: domain, "
        "start and target (as linear-II), target radius 0.1, max_steps 200.",
    ),
    "linear-II": _Row(
        lambda: fields.linear(1.0), (53, 53), 0.1, _LINEAR_BOX, (0.0, 0.0), (5.0, 5.0), 200,
        300_000, description="Linear flow (k x, 0), k = 1.0 (Fig. 3b), from (0, 0) to (5, 5) "
        "as stated. Inferred: domain, target radius 0.1, max_steps 200.",
    ),
    "shear-I": _Row(
        lambda: fields.shear(-0.5), (38, 86), 0.025, _SHEAR_BOX, (0.0, -1.0), (0.0, 1.0), 400,
        170_000, description="Shear flow (k (1 - y^2), 0), k = -0.5 (Fig. 3c). Inferred: the "
        "pipe across y (Table B.1's 86 x 38 read as 38 x 86), start (0, -1), target (0, 1), "
        "target radius 0.025, max_steps 400.",
    ),
    "shear-II": _Row(
        lambda: fields.shear(-0.8), (38, 86), 0.025, _SHEAR_BOX, (0.0, -1.0), (0.0, 1.0), 400,
        170_000, description="Shear flow, k = -0.8 (Fig. 3d). Inferred as shear-I.",
    ),
    "grf2-I": _Row(
        lambda: fields.grf(2.0, 0.25, _GRF_SEED, domain=_GRF_BOX), (50, 50), 0.2, _GRF_BOX,
        (2.0, 2.0), (8.0, 8.0), 200, 160_000, description="Force -k grad U of a Gaussian "
        "random potential, alpha = 2, k = 0.25 (Fig. 3e). Inferred: domain [0, 10]^2, seed 0, "
        "gradient per unit length, start (2, 2), target (8, 8), radius 0.2, max_steps 200. "
        "|f| / v0 at the 500^2 nodes: median 1.30, max 5.48, above 1 at 66% of them.",
    ),
    "grf2-II": _Row(
        lambda: fields.grf(2.0, 0.25, _GRF_SEED, domain=_GRF_BOX), (50, 50), 0.2, _GRF_BOX,
        (2.0, 8.0), (8.0, 2.0), 200, 180_000, description="As grf2-I from (2, 8) to (8, 2) "
        "(inferred).",
    ),
    "grf4-I": _Row(
        lambda: fields.grf(4.0, 1.5, _GRF_SEED, domain=_GRF_BOX), (50, 50), 0.2, _GRF_BOX,
        (2.0, 2.0), (8.0, 8.0), 200, 200_000, reward_goal=20.0, boundary_penalty_multiplier=2.0,
        description="Force -k grad U of a Gaussian random potential, alpha = 4, k = 1.5 "
        "(Fig. 3f); R_G = 20 and a doubled boundary penalty as the SI says. Inferred as grf2-I. "
        "|f| / v0 at the 500^2 nodes: median 0.68, max 2.67, above 1 at 22% of them.",
    ),
    "grf4-II": _Row(
        lambda: fields.grf(4.0, 1.5, _GRF_SEED, domain=_GRF_BOX), (50, 50), 0.2, _GRF_BOX,
        (2.0, 8.0), (8.0, 2.0), 200, 200_000, reward_goal=20.0, boundary_penalty_multiplier=2.0,
        description="As grf4-I from (2, 8) to (8, 2) (inferred).",
    ),
}

PRESETS: tuple[str, ...] = tuple(_TABLE)

_CYLINDER_RADIUS = 0.5
_WORLDS: dict[str, _Row] = {
    "taylor-green": _Row(
        lambda: fields.taylor_green(0.8, 1.0), (30, 30), 0.1, (0.0, 3.0, 0.0, 3.0),
        (0.25, 0.25), (2.75, 2.75), 120, 100_000, description="Crossing a Taylor-Green "
        "vortex array, u = U sin(pi x / L) cos(pi y / L), v = -U cos(pi x / L) sin(pi y / L), "
        "U = 0.8 v0, L = 1: from (0.25, 0.25) to (2.75, 2.75) over nine vortex cells, target "
        "radius 0.1, cells of 0.1, max_steps 120 (five times the optimum's 24 steps), "
        "100,000 training episodes (ours).",
    ),
    "cylinder-detour": _Row(
        lambda: fields.cylinder(0.5, _CYLINDER_RADIUS, (0.0, 0.0)), (60, 40), 0.1,
        (-3.0, 3.0, -2.0, 2.0), (-2.5, 0.0), (2.5, 0.0), 200, 100_000, description="Potential "
        "flow past a cylinder (radius 0.5, far-field speed U = 0.5 v0 towards +x) that is also "
        "a solid obstacle: from (-2.5, 0) upstream to (2.5, 0) straight behind it, so the path "
        "must go round; the flow is fastest (2U) at the cylinder's flanks. Target radius 0.1, "
        "cells of 0.1, max_steps 200, 100,000 training episodes (ours).",
        obstacles=(obstacles.disc((0.0, 0.0), _CYLINDER_RADIUS),),
    ),
    "double-gyre": _Row(
        lambda: fields.double_gyre(), (40, 20), 0.05, (0.0, 2.0, 0.0, 1.0), (0.1, 0.5),
        (1.9, 0.5), 160, 100_000, description="Crossing the unsteady double gyre of Shadden "
        "et al. (2005), A = 0.1, epsilon = 0.25, omega = 2 pi / 10 on [0, 2] x [0, 1] (its "
        "walls are the domain's): from (0.1, 0.5) beside the left gyre's centre to (1.9, 0.5) "
        "beside the right one's, leaving at t = 0; the fast path rides the left gyre's top "
        "and the right gyre's bottom. Target radius 0.05, cells and steps of 0.05, "
        "max_steps 160 (five times the optimum's 34 steps), 100,000 training episodes (ours).",
    ),
}
WORLDS: tuple[str, ...] = tuple(_WORLDS)


def preset(name: str) -> Preset:
    """The configuration of one of the paper's environments.

    Args:
        name: one of ``PRESETS``: ``linear-I``, ``linear-II``, ``shear-I``, ``shear-II``,
            ``grf2-I``, ``grf2-II``, ``grf4-I``, ``grf4-II``; or one of ``WORLDS``:
            ``taylor-green``, ``cylinder-detour``, ``double-gyre``.

    Returns:
        A ``Preset`` whose ``env`` is ready for ``apnjax.env.reset``/``step``.
        ``apnjax.train(p)`` trains it with the paper's recipe at the paper's length;
        ``apnjax.config.fast(p)`` is the fast recipe. Change any environment value with
        ``dataclasses.replace(p.env, ...)``.

    Raises:
        ValueError: unknown name.
    """
    row = _TABLE.get(name) or _WORLDS.get(name)
    if row is None:
        raise ValueError(f"unknown preset {name!r}; choose one of "
                         f"{', '.join(PRESETS + WORLDS)}")
    env = EnvParams(
        field=row.make_field(),
        domain=row.domain,
        start=row.start,
        target=row.target,
        target_radius=row.dt,  # inferred: the target ball is one step size wide (v0 = 1)
        dt=row.dt,
        reward_goal=row.reward_goal,
        boundary_penalty_multiplier=row.boundary_penalty_multiplier,
        resolution=row.resolution,
        max_steps=row.max_steps,
        obstacles=row.obstacles,
    )
    return Preset(name, env, row.training_episodes, row.description + _field_facts(env))


def _field_facts(env: EnvParams) -> str:
    """What a gridded field's strength means for the swimmer, measured on its nodes."""
    if not isinstance(env.field, fields.GridField):
        return ""
    values = np.asarray(env.field.values, dtype=np.float64) * float(env.field.k)
    ratio = np.hypot(values[0], values[1]) / float(env.v0)
    return (
        f" Measured on the nodes: |f| / v0 has median {np.median(ratio):.2f} and maximum "
        f"{ratio.max():.2f} (|f| > v0 on {100 * np.mean(ratio > 1):.0f}% of them); "
        f"{env.substeps} RK4 substeps per step resolve it."
    )
