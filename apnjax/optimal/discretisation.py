"""What the discretisation allows: a cell policy built from optima.

A learned agent sees only its grid cell and holds one of ``n_headings`` headings for each
step of ``dt``. How fast can any such policy be? ``cell_policy`` builds one and flies it.
The first time the flight enters a cell, the cell gets a heading and keeps it from then on:

- in a linear or shear flow without obstacles, the exact Zermelo optimum's initial heading
  from the entry point (to the target ball; in a shear flow to its centre), rounded to the
  nearest of the environment's headings;
- in any other steady field, the heading with the best look-ahead: each heading is flown
  from the entry point, through the cells already decided (with their headings), until the
  flight enters an undecided cell, where the sampled-data time-to-go of
  ``apnjax.optimal.sampled_data.step_policy`` is added; a heading that never leaves its
  cell, leaves the domain or loops among decided cells is out. Where every heading is out,
  the search goes back to the latest decision with another candidate left.

Its flight, flown again ``refinement`` times finer, takes a time that a cell policy truly
achieves: an upper bound on the fastest cell policy's time. What a learned path loses
beyond it is the learner's (and, with the paper's reward, the whole-step floor's), not the
discretisation's.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from apnjax import _checks, fields
from apnjax import env as environment
from apnjax.env import EnvParams
from apnjax.optimal import sampled_data
from apnjax.optimal.certification import certified
from apnjax.optimal.reference import has_closed_form
from apnjax.optimal.zermelo import exact


class CellPolicy(NamedTuple):
    """A cell policy built from optima, and its flight.

    Attributes:
        time: the arrival time of its actions flown ``refinement`` times finer (inf if that
            flight does not arrive).
        optimum: T* from the environment's start to its ball: exact, or the certified
            (flown) optimum of ``apnjax.optimal.certified`` (or the one given).
        table: (n_cells,) the heading index of every cell the flight entered, -1 elsewhere.
        actions: (steps,) the flight's actions.
        arrived: whether the environment's own flight arrived.
        method: "exact" (headings of exact optima) or "look-ahead" (over the sampled-data
            time-to-go).
        step_optimum: with "look-ahead", the sampled-data ``StepPolicy`` it looked ahead
            with: the fastest policy that holds a heading per step, cells or not; else None.
    """

    time: float
    optimum: float
    table: np.ndarray
    actions: np.ndarray
    arrived: bool
    method: str = "exact"
    step_optimum: sampled_data.StepPolicy | None = None

    @property
    def relative_gap(self) -> float:
        """(time - T*) / T*."""
        return (self.time - self.optimum) / self.optimum


def cell_policy(params: EnvParams, refinement: int = 16, *, spacing: float | None = None,
                optimum: float | None = None, max_backtracks: int = 200) -> CellPolicy:
    """Flies a cell policy built from optima (see the module's docstring for how).

    Args:
        params: a deterministic environment with discrete headings and a steady field (its
            cells are ``resolution``, whatever it observes).
        refinement: the actions are flown again with this many times the environment's
            substeps, as ``apnjax.evaluate`` re-flies a learned path.
        spacing: the look-ahead's node grid (``step_policy``'s ``spacing``).
        optimum: the look-ahead's T* to report against (default: ``certified``'s).
        max_backtracks: the look-ahead gives up (``time`` inf) after this many dead ends.

    Returns:
        A ``CellPolicy``.

    Raises:
        TypeError: ``params`` is not an ``EnvParams``.
        ValueError: continuous headings, noise, an unsteady field, or a bad
            ``refinement``, ``spacing``, ``optimum`` or ``max_backtracks``.
    """
    sampled_data.check_deterministic_steady(params, "cell_policy")
    _checks.integer_at_least("refinement", refinement, 1)
    _checks.integer_at_least("max_backtracks", max_backtracks, 0)
    if optimum is not None:
        _checks.positive("optimum", optimum)
    if not has_closed_form(params.field) or params.obstacles:
        return _look_ahead_policy(params, refinement, spacing, optimum, max_backtracks)

    # Any heading law gives a flown, hence achievable, time. Shear flows aim at the ball's
    # centre: their small balls need a slow search, and the centre measured as good there
    # (+0.07-0.10% on the shear presets); in the diverging linear flow aiming at the centre
    # cost linear-I 1.4% at its preset's step, and its balls are cheap.
    aim_radius = params.target_radius if isinstance(params.field, fields.LinearFlow) else 0.0

    def heading_from(point):
        return exact(params.field, point, params.target, v0=params.v0, radius=aim_radius,
                     samples=2)

    step = _stepper(params)
    _, state = environment.reset(jax.random.key(0), params)
    table = np.full(params.n_cells, -1, dtype=np.int64)
    actions = []
    arrived = False
    for _ in range(params.max_steps):
        cell = int(environment.cell_index(state.position, params))
        if table[cell] < 0:
            solution = heading_from(np.asarray(state.position, dtype=np.float64))
            if not solution.reachable:  # no heading leads to the target from here
                break
            table[cell] = round(solution.initial_heading / (2 * np.pi / params.n_headings))
            table[cell] %= params.n_headings
        actions.append(int(table[cell]))
        _, state, _, terminated, truncated, info = step(state, jnp.int32(table[cell]))
        if bool(terminated | truncated):
            arrived = bool(info["arrived"])
            break
    return CellPolicy(time=_reflown_time(params, actions, refinement),
                      optimum=float(exact(params.field, params.start, params.target,
                                          v0=params.v0, radius=params.target_radius).time),
                      table=table, actions=np.asarray(actions, dtype=np.int32),
                      arrived=arrived)


def _stepper(params: EnvParams):
    """The environment's step as a jitted function of (state, action)."""
    return jax.jit(lambda state, action: environment.step(jax.random.key(0), state, action,
                                                          params))


def _reflown_time(params: EnvParams, actions, refinement: int) -> float:
    if len(actions) == 0:
        return float("inf")
    fine = environment.finer_substeps(params, refinement)
    again = environment.replay(fine, jnp.asarray(actions, dtype=jnp.int32), len(actions))
    return float(again.arrival_time)


def _look_ahead_costs(state, table, values, x, y, params: EnvParams):
    """Each heading's look-ahead time from ``state`` (inf where it is out)."""
    to_go = sampled_data.time_to_go(values, x, y)
    cell = environment.cell_index(state.position, params)

    def cost_of(action):
        def one_step(carry, _):
            current, done, cost = carry
            here = environment.cell_index(current.position, params)
            heading = jnp.where(here == cell, action, table[here])
            _, after, _, terminated, truncated, info = environment.step(
                jax.random.key(0), current, heading, params)
            current = jax.tree.map(lambda new, old: jnp.where(done, old, new), after, current)
            arrived = ~done & info["arrived"]
            lost = ~done & ~arrived & (terminated | truncated)
            there = environment.cell_index(current.position, params)
            undecided = ~done & ~arrived & ~lost & (there != cell) & (table[there] < 0)
            cost = jnp.where(arrived, current.time, cost)
            cost = jnp.where(undecided, current.time + to_go(current.position), cost)
            return (current, done | arrived | lost | undecided, cost), None

        initial = (state, jnp.bool_(False), jnp.float32(jnp.inf))
        (_, _, cost), _ = jax.lax.scan(one_step, initial, None, length=params.max_steps)
        return cost

    return jax.vmap(cost_of)(jnp.arange(params.n_headings))


def _look_ahead_policy(params: EnvParams, refinement: int, spacing, optimum,
                       max_backtracks: int) -> CellPolicy:
    step_optimum = sampled_data.step_policy(params, spacing=spacing, refinement=refinement)
    if optimum is None:
        optimum = certified(params.field, params.domain, params.start, params.target,
                            radius=params.target_radius, v0=params.v0,
                            obstacles=params.obstacles).time
    costs_of = jax.jit(functools.partial(
        _look_ahead_costs, values=step_optimum.values, x=step_optimum.x, y=step_optimum.y,
        params=params))
    step = _stepper(params)
    _, state = environment.reset(jax.random.key(0), params)
    table = np.full(params.n_cells, -1, dtype=np.int64)
    actions: list[int] = []
    # The decisions so far, latest last: [cell, state at entry, actions before, candidates
    # left (best first)]. Every decided cell is on it, so undoing one frees its cell.
    decisions: list[list] = []
    backtracks, arrived = 0, False

    def back_up():
        nonlocal state, actions, backtracks
        backtracks += 1
        while decisions and not decisions[-1][3]:
            table[decisions.pop()[0]] = -1
        if not decisions or backtracks > max_backtracks:
            return False
        cell, state, before, candidates = decisions[-1]
        actions = actions[:before]
        table[cell] = candidates.pop(0)
        return True

    searching = True
    while searching:
        cell = int(environment.cell_index(state.position, params))
        if table[cell] < 0:
            costs = np.asarray(costs_of(state, jnp.asarray(table, dtype=jnp.int32)))
            candidates = [int(a) for a in np.argsort(costs, kind="stable")
                          if np.isfinite(costs[a])]
            decisions.append([cell, state, len(actions), candidates])
            if not candidates:
                searching = back_up()
                continue
            table[cell] = candidates.pop(0)
        actions.append(int(table[cell]))
        _, state, _, terminated, truncated, info = step(state, jnp.int32(table[cell]))
        if bool(info["arrived"]):
            arrived = True
            break
        if bool(terminated | truncated):
            searching = back_up()
    if not arrived:
        actions, table = [], np.full(params.n_cells, -1, dtype=np.int64)
    return CellPolicy(time=_reflown_time(params, actions, refinement), optimum=float(optimum),
                      table=table, actions=np.asarray(actions, dtype=np.int32),
                      arrived=arrived, method="look-ahead", step_optimum=step_optimum)


__all__ = ["CellPolicy", "cell_policy"]
