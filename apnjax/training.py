"""The A2C trainer: one jitted program that trains many seeds at once.

``make_train(cfg)`` returns a pure function of a PRNG key that runs the whole training of one
seed (PureJaxRL style: a ``lax.scan`` over updates with the rollout inside); ``jax.jit(
jax.vmap(make_train(cfg)))(keys)`` trains many. ``train(cfg, seeds)`` runs the same updates in
jitted chunks of ``cfg.curve_every`` updates, vmapped over seeds, so that a progress bar can
show between chunks; ``sweep`` adds a vmap over swept config values (one compilation for the
whole sweep); ``resume`` continues a saved run. All three lay the seed axis over the devices
(``apnjax.sharding``).

How an update works (every algorithm), module by module:

1. ``cfg.algorithm.collect`` (``agents.episodic_a2c``, ``agents.a2c``, ``agents.ppo``): roll
   out the stochastic policy with ``agents.rollouts`` (``episodes_per_update`` complete
   episodes, or ``n_envs`` auto-resetting episodes stepped ``n_steps`` times) and turn the
   samples into advantages and value targets (``agents.returns``: Monte-Carlo returns, or GAE).
2. ``agents.cell_batch``: sum the samples per distinct cell (exactly equal to the per-sample
   loss: the plain policy gradient, or PPO's clipped surrogate) and take gradients chunk by
   chunk over ``row_chunk`` distinct cells.
3. ``agents.optimiser``: one Adam step of both networks per epoch (``algorithm.epochs``),
   dense or on the visited rows only.

Under ``train``/``sweep`` the loops whose length depends on the data (episode collection,
chunks of distinct cells) run for the longest seed, with the others idle, so no seed pays for
masking the whole parameter table at every iteration. Where the tables' rows are wide,
``train`` runs the optimiser seed after seed instead (``TrainConfig.seed_optimiser``), each
seed over its own chunks only and through all its epochs before the next seed: the rollouts
stay vmapped. There ``train`` also runs many seeds in groups (``TrainConfig.seeds_at_once``),
each group vmapped through a whole chunk before the next begins, so that a group's visited rows
stay in the processor's cache; the groups' states are separate arrays, joined along the seed
axis only for a checkpoint and for the result.
"""

from __future__ import annotations

import collections
import functools
import numbers
import time
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from apnjax import _checks, sharding, storage
from apnjax import env as environment
from apnjax.agents import cell_batch, networks, optimiser
from apnjax.agents.rollouts import UpdateStats
from apnjax.config import TrainConfig, as_config, replace, sweepable

Array = jax.Array


# Which policy of a run: its final actor, or the best one it kept (``BestGreedy``).
POLICIES = ("final", "best")


class BestGreedy(NamedTuple):
    """The policy of the curve point whose greedy path arrived soonest, so far.

    Attributes:
        params: the actor's variables at that point.
        time: its greedy arrival time in the training environment (inf: none arrived yet).
        update: updates done at that point (0: none arrived yet).
    """

    params: Any
    time: Array
    update: Array


class RunnerState(NamedTuple):
    """Everything training carries; with a leading seed axis in a ``TrainResult``.

    Attributes:
        actor, critic: the networks and their optimisers.
        pool: the running auto-resetting episodes (None for the episodic A2C).
        key: the PRNG key of the next update.
        update: updates done.
        episodes: episodes completed.
        agent_steps: live environment steps taken by the learning policy.
        simulated_steps: environment steps computed (live or idle).
        best: the ``BestGreedy`` policy of the curve points so far (None in a result saved
            before it was kept; a resumed run then starts keeping it).
    """

    actor: optimiser.NetworkState
    critic: optimiser.NetworkState
    pool: Any
    key: Array
    update: Array
    episodes: Array
    agent_steps: Array
    simulated_steps: Array
    best: Any = None


class Curves(NamedTuple):
    """Learning curves, one point every ``curve_every`` updates (last axis).

    Attributes:
        update: updates done at the point.
        episodes: episodes completed so far.
        agent_steps: live environment steps so far.
        mean_return: mean return of the episodes that ended in the interval (nan if none).
        mean_length: their mean length in steps.
        success_rate: the fraction of them that reached the target.
        live_fraction: live / simulated environment steps in the interval.
        greedy_reached: whether the greedy policy (each cell's heading by ``config.greedy``,
            or the mean angle of continuous headings) reaches the target at the point.
        greedy_time: its exact arrival time (inf if it does not arrive).
    """

    update: Array
    episodes: Array
    agent_steps: Array
    mean_return: Array
    mean_length: Array
    success_rate: Array
    live_fraction: Array
    greedy_reached: Array
    greedy_time: Array


class TrainResult(NamedTuple):
    """The outcome of ``train``: arrays carry a leading seed axis.

    Attributes:
        config: the ``TrainConfig``.
        state: the final ``RunnerState`` (resume from it with ``resume``).
        curves: the ``Curves``, shape (seeds, points).
        greedy: the final greedy trajectory of each seed (an ``apnjax.env.Trajectory``).
        wall_seconds: (points,) NumPy array: wall-clock seconds from the start of training
            to each curve point (the first includes compilation; resumed runs continue the
            clock; a sweep's results share one clock).
    """

    config: TrainConfig
    state: RunnerState
    curves: Curves
    greedy: environment.Trajectory
    wall_seconds: np.ndarray

    @property
    def params(self):
        """The actor's variables (the policy), leading seed axis."""
        return self.state.actor.params

    @property
    def best_params(self):
        """The actor's variables at the curve point whose greedy path arrived soonest (the
        fastest policy the run found; leading seed axis).

        A deterministic environment's greedy flight is the very figure it is chosen by, so
        the choice is exact; in a noisy one a single flight chooses it, which favours a
        lucky draw: evaluate ``params`` there.

        Raises:
            ValueError: a result saved before the best policy was kept.
        """
        if self.state.best is None:
            raise ValueError("this result was saved before training kept its best greedy "
                             "policy: only its final params exist")
        return self.state.best.params

    def policy_params(self, policy: str = "final"):
        """The actor's variables of ``policy``: ``"final"`` (``params``) or ``"best"``
        (``best_params``).

        Raises:
            ValueError: another ``policy``, or ``"best"`` of a result saved before it was
                kept.
        """
        _checks.one_of("policy", policy, POLICIES)
        return self.best_params if policy == "best" else self.params

    @property
    def reached(self) -> Array:
        """Whether each seed's greedy path reaches the target."""
        return self.greedy.arrived

    @property
    def arrival_time(self) -> Array:
        """Each seed's exact greedy arrival time (inf where it does not arrive)."""
        return self.greedy.arrival_time


# ----------------------------------------------------------------------------- training


def _init(key: Array, cfg: TrainConfig) -> RunnerState:
    nets = cell_batch.networks_for(cfg)
    key, actor_key, critic_key, pool_key = jax.random.split(key, 4)
    pool = cfg.algorithm.new_pool(pool_key, cfg)
    zero = jnp.int32(0)
    actor = optimiser.init_network(nets.actor, actor_key, cfg)
    return RunnerState(actor, optimiser.init_network(nets.critic, critic_key, cfg), pool, key,
                       zero, zero, zero, zero, _no_best(actor.params))


def _no_best(params) -> BestGreedy:
    return BestGreedy(params, jnp.float32(jnp.inf), jnp.int32(0))


def _keep_best(best: BestGreedy | None, params, greedy: environment.Trajectory,
               update: Array) -> BestGreedy:
    """``best`` or, where the greedy path of ``params`` arrives sooner, that point."""
    if best is None:
        best = _no_best(params)
    sooner = greedy.arrival_time < best.time

    def pick(new, old):
        return jnp.where(sooner, new, old)

    return BestGreedy(jax.tree.map(pick, params, best.params), pick(greedy.arrival_time,
                                                                    best.time),
                      pick(update, best.update))


def _collect(runner: RunnerState, cfg: TrainConfig, axes):
    """(the next key, the batch, the pool, the stats) of one update's rollouts."""
    nets = cell_batch.networks_for(cfg)
    key, rollout_key = jax.random.split(runner.key)
    batch, pool, stats = cfg.algorithm.collect(
        rollout_key, runner.pool, nets, *optimiser.current_pair(runner.actor, runner.critic, cfg),
        cfg, axes)
    return key, batch, pool, stats


def _advanced(runner: RunnerState, key: Array, pool, stats: UpdateStats, actor,
              critic) -> RunnerState:
    """The runner after an update that took ``stats`` and optimised to ``actor, critic``."""
    return RunnerState(
        actor, critic, pool, key, runner.update + 1, runner.episodes + stats.episodes,
        runner.agent_steps + stats.live_steps, runner.simulated_steps + stats.simulated_steps,
        runner.best,
    )


def _update(runner: RunnerState, cfg: TrainConfig, axes) -> tuple[RunnerState, UpdateStats]:
    key, batch, pool, stats = _collect(runner, cfg, axes)
    actor, critic = optimiser.epochs(cell_batch.networks_for(cfg), runner.actor, runner.critic,
                                     batch, cfg, axes)
    return _advanced(runner, key, pool, stats, actor, critic), stats


def _update_seed_after_seed(runners: RunnerState,
                            cfg: TrainConfig) -> tuple[RunnerState, UpdateStats]:
    """``_update`` of every seed: the rollouts vmapped, the optimiser seed after seed."""
    key, batch, pool, stats = jax.vmap(functools.partial(_collect, axes=(_SEED,)),
                                       in_axes=(0, None), axis_name=_SEED)(runners, cfg)
    actor, critic = optimiser.optimise_seed_after_seed(
        cell_batch.networks_for(cfg), runners.actor, runners.critic, batch, cfg)
    return _advanced(runners, key, pool, stats, actor, critic), stats


def _greedy(runner: RunnerState, cfg: TrainConfig) -> environment.Trajectory:
    return networks.greedy_rollout(cell_batch.networks_for(cfg).actor, runner.actor.params,
                                   cfg.env, rule=cfg.greedy)


def _begun(runner: RunnerState, cfg: TrainConfig) -> RunnerState:
    return runner._replace(actor=optimiser.refresh(runner.actor, cfg),
                           critic=optimiser.refresh(runner.critic, cfg))


def _ended(runner: RunnerState, stats: UpdateStats, cfg: TrainConfig):
    """(runner, curve point, greedy trajectory) after a chunk of updates that took ``stats``."""
    # Deferred rows are caught up here, so that what a chunk returns holds dense Adam's rows.
    actor, critic = optimiser.settle_pair(runner.actor, runner.critic, cfg)
    runner = runner._replace(actor=actor, critic=critic)
    total = jax.tree.map(jnp.sum, stats)
    greedy = _greedy(runner, cfg)
    runner = runner._replace(best=_keep_best(runner.best, runner.actor.params, greedy,
                                             runner.update))
    episodes = jnp.maximum(total.episodes, 1)

    def nan_if_none(x):
        return jnp.where(total.episodes > 0, x, jnp.nan)

    point = Curves(
        update=runner.update, episodes=runner.episodes, agent_steps=runner.agent_steps,
        mean_return=nan_if_none(total.return_sum / episodes),
        mean_length=nan_if_none(total.length_sum / episodes),
        success_rate=nan_if_none(total.arrivals / episodes),
        live_fraction=total.live_steps / total.simulated_steps,
        greedy_reached=greedy.arrived,
        greedy_time=greedy.arrival_time,
    )
    return runner, point, greedy


def _run(runner: RunnerState, cfg: TrainConfig, n_updates: int, axes):
    """``n_updates`` updates, then one curve point and the greedy trajectory."""
    runner, stats = lax.scan(lambda r, _: _update(r, cfg, axes), _begun(runner, cfg), None,
                             length=n_updates)
    return _ended(runner, stats, cfg)


def make_train(config):
    """The whole training of one seed as a pure function of its key (PureJaxRL style).

    ``jax.jit(jax.vmap(make_train(cfg)))(keys)`` trains ``len(keys)`` seeds in one program,
    with the same results as ``train`` (only ``simulated_steps`` differs). ``train`` runs the
    same updates in chunks (for a progress bar) and is what to call normally; it is also
    faster, because it tells the data-dependent loops that all seeds share one trip count,
    whereas under your own ``vmap`` they run as batched loops that carry every seed's whole
    parameter table through each iteration.

    Args:
        config: a ``TrainConfig`` (or a ``Preset``).

    Returns:
        ``train_one(key) -> (RunnerState, Curves, greedy Trajectory)``.
    """
    cfg = as_config(config)

    def train_one(key: Array):
        runner = _init(key, cfg)

        def chunk(runner, _):
            runner, point, _ = _run(runner, cfg, cfg.curve_every, None)
            return runner, point

        runner, curves = lax.scan(chunk, runner, None, length=cfg.n_updates // cfg.curve_every)
        return runner, curves, _greedy(runner, cfg)

    return train_one


_SEED, _VALUE = "seed", "value"


@functools.partial(jax.jit, static_argnames="mesh")
def _init_seeds(keys: Array, cfg: TrainConfig, mesh) -> RunnerState:
    # Seed after seed (lax.map): a vmapped init holds all seeds' fresh random tables twice.
    def local(keys, cfg):
        return lax.map(lambda key: _init(key, cfg), keys)

    return sharding.per_device(local, mesh, keys, cfg)


# Where the optimiser runs seed after seed by default: a table row at least this wide. Each
# seed's loop then runs its own chunks only, while vmapped seeds run as many as the widest
# seed; narrower rows leave the loop's fixed cost per chunk to dominate. Measured with 20
# seeds on linear-I, fast recipe (BENCHMARKS.md, "The optimiser seed after seed"): rows of
# 256 or 512 floats ran 0.7-0.8x as fast in the loop, rows of 1,024 or 2,809 1.4-1.6x.
_LOOP_WIDTH = 1024


def _wide_rows(runner: RunnerState, cfg: TrainConfig, mesh) -> bool:
    """On one device, both networks' cell tables optimised by rows, a row of at least
    ``_LOOP_WIDTH`` floats (``runner`` may hold shapes only)."""
    tables = (runner.actor.params, runner.critic.params)
    if (mesh.size > 1 or cfg.algorithm.row_updates == "dense"
            or not all(networks.has_table(params) for params in tables)):
        return False
    return max(networks.table(params).shape[-1] for params in tables) >= _LOOP_WIDTH


def _seed_after_seed(runner: RunnerState, cfg: TrainConfig, mesh) -> bool:
    """Whether the optimiser runs seed after seed (``optimiser.optimise_seed_after_seed``):
    ``cfg.seed_optimiser``, where ``"auto"`` takes the loop for ``_wide_rows``."""
    if cfg.seed_optimiser != "auto":
        return cfg.seed_optimiser == "loop"
    return _wide_rows(runner, cfg, mesh)


# How many seeds ``train`` runs together where ``TrainConfig.seeds_at_once`` is "auto" and the
# rows are wide. A late batch of the paper's networks visits about 114 cells a seed, whose
# rows of both tables with Adam's moments are 4.1 MB a seed: five seeds' fit the 32 MiB L3 of
# the CPU measured. There (BENCHMARKS.md, "Seeds in groups"), 100 seeds of the paper networks
# ran their first 400 updates at 212k live agent-steps/s all at once, 263k in groups of 10 and
# 311k in groups of 5.
SEEDS_AT_ONCE = 5


def _group_sizes(cfg: TrainConfig, seeds: int, mesh, runner=None) -> list[int]:
    """The seeds of each group ``train`` runs one after the other (``cfg.seeds_at_once``;
    ``"auto"`` groups on a CPU only): as equal as possible, so at most two sizes compile.
    ``runner``: the state, or its shapes (default: traced from ``cfg``)."""
    if mesh.size > 1:
        return [seeds]
    size = cfg.seeds_at_once
    if size == "auto":
        if runner is None:
            runner = jax.eval_shape(lambda key: _init(key, cfg), jax.random.key(0))
        # The groups are sized for a CPU's cache; an accelerator takes all seeds at once.
        on_cpu = mesh.devices.flat[0].platform == "cpu"
        size = SEEDS_AT_ONCE if on_cpu and _wide_rows(runner, cfg, mesh) else seeds
    groups = -(-seeds // size)
    return [seeds // groups + (i < seeds % groups) for i in range(groups)]


def _parts(tree, sizes: list[int]) -> list:
    """``tree`` cut along its leading (seed) axis into parts of ``sizes``."""
    if len(sizes) == 1:
        return [tree]
    starts = np.cumsum([0, *sizes[:-1]])
    return [jax.tree.map(lambda x, a=int(a), n=n: x[a:a + n], tree)
            for a, n in zip(starts, sizes, strict=True)]


def _joined(parts: list, free: bool = False):
    """The parts of ``_parts`` joined along the seed axis again; ``free`` deletes each part's
    arrays once copied, so that the whole state is held about once, not twice."""
    if len(parts) == 1:
        return parts[0]
    leaves = [jax.tree.leaves(part) for part in parts]
    # Nothing stops one array from standing in two places of a state, so an array is deleted
    # only after its last place has been copied.
    places = collections.Counter(id(leaf) for part in leaves for leaf in part)
    joined = []
    for pieces in zip(*leaves, strict=True):
        joined.append(jnp.concatenate(pieces))
        for piece in pieces if free else ():
            places[id(piece)] -= 1
            if not places[id(piece)]:
                piece.delete()
    return jax.tree.unflatten(jax.tree.structure(parts[0]), joined)


# The runner is donated: its tables are updated in place instead of copied at every chunk.
@functools.partial(jax.jit, static_argnames=("n_updates", "mesh"), donate_argnums=0)
def _run_seeds(runner: RunnerState, cfg: TrainConfig, n_updates: int, mesh):
    if _seed_after_seed(runner, cfg, mesh):
        runner = jax.vmap(_begun, in_axes=(0, None))(runner, cfg)
        runner, stats = lax.scan(lambda r, _: _update_seed_after_seed(r, cfg), runner, None,
                                 length=n_updates)
        outputs = jax.vmap(_ended, in_axes=(0, 1, None))(runner, stats, cfg)
    else:
        run = functools.partial(_run, n_updates=n_updates, axes=(_SEED,))
        outputs = jax.vmap(run, in_axes=(0, None), axis_name=_SEED)(runner, cfg)
    return sharding.constrain(outputs, mesh)


def _groups_of(state: RunnerState, cfg: TrainConfig, mesh) -> list[RunnerState]:
    """Fresh copies of ``state``'s groups of seeds (``_group_sizes``) laid over ``mesh``: the
    chunks donate (consume) their input."""
    sizes = _group_sizes(cfg, len(state.update), mesh, state)
    return [sharding.distribute(part, mesh) for part in _parts(state, sizes)]


def _run_groups(runners: list, cfg: TrainConfig, n_updates: int, mesh):
    """``_run_seeds`` of each group of seeds in turn: (the groups' runners, the curve point
    and greedy trajectories of all seeds)."""
    outputs = [_run_seeds(runner, cfg, n_updates=n_updates, mesh=mesh) for runner in runners]
    return [runner for runner, _, _ in outputs], *_joined([out[1:] for out in outputs])


def _stack(configs: tuple[TrainConfig, ...]) -> TrainConfig:
    # Inside jit the leaves are tracers, which the configs' input checks skip.
    return jax.tree.map(lambda *leaves: jnp.stack(leaves), *configs)


@functools.partial(jax.jit, static_argnames="mesh")
def _init_sweep(keys: Array, configs: tuple[TrainConfig, ...], mesh) -> RunnerState:
    def local(keys, stacked):
        return jax.vmap(lambda cfg: lax.map(lambda key: _init(key, cfg), keys))(stacked)

    return sharding.per_device(local, mesh, keys, _stack(configs), seed_axis=1)


@functools.partial(jax.jit, static_argnames=("n_updates", "mesh"), donate_argnums=0)
def _run_sweep(runner: RunnerState, configs: tuple[TrainConfig, ...], n_updates: int, mesh):
    run = functools.partial(_run, n_updates=n_updates, axes=(_VALUE, _SEED))
    over_seeds = jax.vmap(run, in_axes=(0, None), axis_name=_SEED)
    outputs = jax.vmap(over_seeds, in_axes=(0, 0), axis_name=_VALUE)(runner, _stack(configs))
    return sharding.constrain(outputs, mesh, seed_axis=1)


def _seed_keys(seeds: int, key: int, devices):
    """(the mesh of the seeds, their keys laid over it); ``seed_mesh`` checks ``seeds``."""
    mesh = sharding.seed_mesh(seeds, devices)
    if isinstance(key, bool) or not isinstance(key, numbers.Integral):
        raise TypeError(f"key must be an integer seed, got {key!r}")
    return mesh, sharding.distribute(jax.random.split(jax.random.key(key), seeds), mesh)


def _chunks_to_run(cfg: TrainConfig, done: int, stop_after) -> int:
    left = cfg.n_updates - done
    if stop_after is None:
        return left // cfg.curve_every
    if (isinstance(stop_after, bool) or not isinstance(stop_after, numbers.Integral)
            or stop_after < 1 or stop_after % cfg.curve_every):
        raise ValueError(
            f"stop_after must be a positive multiple of curve_every ({cfg.curve_every}), "
            f"got {stop_after!r}"
        )
    return min(stop_after, left) // cfg.curve_every


def _check_time_limit(time_limit) -> None:
    if time_limit is not None and (isinstance(time_limit, bool) or not isinstance(
            time_limit, numbers.Real) or not time_limit > 0):
        raise ValueError(f"time_limit must be a number of seconds > 0, got {time_limit!r}")


def _drive(run, runners: list, cfg: TrainConfig, run_cfg, earlier: TrainResult | None,
           stop_after, progress, started: float, time_limit=None, checkpoint=None,
           on_curve=None):
    """Calls the jitted chunk ``run`` on the groups of seeds ``runners`` until done, with an
    optional progress bar.

    ``started`` is the ``time.perf_counter()`` at which the call began (the clock of
    ``wall_seconds`` and ``time_limit``). ``checkpoint``: None or a pair (every, write):
    ``write(result)`` is called with the ``TrainResult`` so far after every chunk that ends
    on a multiple of ``every`` updates, and after the last. ``on_curve(point)`` gets every
    new curve point (host arrays).

    Returns:
        (runner, curves, greedy, wall_seconds), continuing ``earlier``'s curves and clock.
    """
    done = int(np.asarray(sharding.gather(runners[0].update)).ravel()[0])
    chunks = _chunks_to_run(cfg, done, stop_after)
    bar = None
    if progress:
        from tqdm.auto import tqdm  # only here: the core never needs tqdm

        bar = tqdm(total=cfg.n_updates, initial=done, unit="update", desc="train")
    points, seconds, greedy, final = [], [], None if earlier is None else earlier.greedy, None
    clock_offset = 0.0 if earlier is None or not len(earlier.wall_seconds) else float(
        earlier.wall_seconds[-1])
    def so_far(runners, greedy, free=False):
        runner = _joined(runners, free)
        parts = points if earlier is None else [earlier.curves, *points]
        clock = seconds if earlier is None else [*np.asarray(earlier.wall_seconds), *seconds]
        # Through the host: the parts may lie on different devices (a run resumed elsewhere).
        curves = jax.tree.map(lambda *xs: jnp.asarray(np.concatenate(xs, axis=-1)),
                              *parts) if parts else None
        # On several hosts the result is copied to every process, so that saving, evaluating
        # and plotting work there as on one host; on one host it stays where it is.
        runner, greedy = sharding.gather((runner, greedy))
        return runner, curves, greedy, np.asarray(clock, dtype=np.float64)

    try:
        for index in range(chunks):
            runners, point, greedy = run(runners, run_cfg, n_updates=cfg.curve_every)
            point = sharding.gather(point)
            jax.block_until_ready(point)
            seconds.append(clock_offset + time.perf_counter() - started)
            points.append(jax.tree.map(lambda x: x[..., None], point))
            if on_curve is not None:
                on_curve(jax.tree.map(np.asarray, point))
            if bar is not None:
                reached = np.asarray(point.greedy_reached)
                bar.set_postfix(reached=f"{reached.sum()}/{reached.size}",
                                median_time=f"{np.median(np.asarray(point.greedy_time)):.4f}",
                                refresh=False)
                bar.update(cfg.curve_every)
            out_of_time = time_limit is not None and time.perf_counter() - started > time_limit
            if checkpoint is not None:
                every, write = checkpoint
                updates = done + (index + 1) * cfg.curve_every
                if index == chunks - 1 or out_of_time:  # the result: the groups joined once
                    final = so_far(runners, greedy, free=True)
                    write(TrainResult(cfg, *final))
                elif updates % every == 0:
                    # Written before the next chunk consumes (donates) the runner.
                    write(TrainResult(cfg, *so_far(runners, greedy)))
            if out_of_time:
                break
    finally:
        if bar is not None:
            bar.close()
    return so_far(runners, greedy, free=True) if final is None else final


def _checkpointing(cfg: TrainConfig, folder, every, fresh: bool):
    """(every, write) for ``_drive``, or None without a folder; checks before any compile."""
    if folder is None:
        if every is not None:
            raise ValueError("checkpoint_every needs a checkpoint_dir")
        return None
    if every is None:  # about ten checkpoints a run
        every = cfg.curve_every * max(1, cfg.n_updates // cfg.curve_every // 10)
    if (isinstance(every, bool) or not isinstance(every, numbers.Integral) or every < 1
            or every % cfg.curve_every):
        raise ValueError(f"checkpoint_every must be a positive multiple of curve_every "
                         f"({cfg.curve_every}), got {every!r}")
    if fresh and storage.checkpoints(folder):
        raise ValueError(
            f"{folder} already holds checkpoints (the newest "
            f"{storage.latest_checkpoint(folder).name}): resume them with "
            f"apnjax.resume({str(folder)!r}) or choose an empty folder")
    return every, lambda result: storage.write_checkpoint(result, folder)


def train(config, seeds: int = 20, key: int = 0, progress: bool = True,
          stop_after: int | None = None, time_limit: float | None = None,
          devices=None, checkpoint_dir=None, checkpoint_every: int | None = None,
          on_curve=None) -> TrainResult:
    """Trains ``seeds`` independent agents at once, vmapped in one compiled program (or in
    groups of seeds, one after another: ``TrainConfig.seeds_at_once``).

    Args:
        config: a ``TrainConfig`` (``apnjax.config.paper(env)``, ``fast(env)``) or a
            ``Preset`` (``apnjax.preset(name)``: the paper's recipe and training length).
        seeds: number of independent seeds (vmapped).
        key: integer seed; seed i uses the i-th key of ``jax.random.split(key, seeds)``.
        progress: show a tqdm progress bar with the greedy paths' status.
        stop_after: stop after this many updates (a multiple of ``curve_every``); continue
            later with ``resume``. None: run all ``n_updates``.
        time_limit: stop after the first chunk of ``curve_every`` updates that ends later
            than this many seconds after the start (None: no limit); continue with
            ``resume``.
        devices: the devices to spread the seeds over (default ``jax.devices()``; see
            ``apnjax.sharding``). The result does not depend on them.
        checkpoint_dir: a folder for checkpoints (``update-NNNNNNNN.apnjax``, the newest
            three kept, each written atomically); continue a killed run with
            ``apnjax.resume(checkpoint_dir)``. It must not hold checkpoints already.
        checkpoint_every: updates between checkpoints (a multiple of ``curve_every``;
            default about a tenth of the run); one is also written at the end.
        on_curve: called with every new curve point while the run goes on (a ``Curves``
            of host arrays with a seed axis), e.g. ``apnjax.curve_log.tensorboard(DIR)``.

    Returns:
        A ``TrainResult`` with a leading seed axis.

    Raises:
        ValueError, TypeError: invalid ``seeds``, ``key``, ``stop_after``, ``time_limit``,
            ``checkpoint_every``, or a ``checkpoint_dir`` that holds checkpoints.
    """
    started = time.perf_counter()
    cfg = as_config(config)
    mesh, keys = _seed_keys(seeds, key, devices)
    _chunks_to_run(cfg, 0, stop_after)  # checks stop_after before anything compiles
    _check_time_limit(time_limit)
    checkpoint = _checkpointing(cfg, checkpoint_dir, checkpoint_every, fresh=True)
    runners = [_init_seeds(part, cfg, mesh)
               for part in _parts(keys, _group_sizes(cfg, seeds, mesh))]
    run = functools.partial(_run_groups, mesh=mesh)
    return TrainResult(cfg, *_drive(run, runners, cfg, cfg, None, stop_after, progress,
                                    started, time_limit, checkpoint, on_curve))


def resume(result, progress: bool = True, stop_after: int | None = None,
           time_limit: float | None = None, devices=None, checkpoint_dir=None,
           checkpoint_every: int | None = None, on_curve=None) -> TrainResult:
    """Continues a (saved and loaded, or checkpointed) run towards its ``n_updates``.

    The continuation equals the run that was never interrupted (up to rounding where the
    seeds now run in other groups than they did: ``TrainConfig.seeds_at_once``, a result of
    an earlier version or of a sweep). To train longer than
    planned, replace ``n_updates`` in ``result.config`` first (the learning-rate schedule
    then stretches to the new length).

    Args:
        result: a ``TrainResult`` (from ``train``, ``sweep`` or ``apnjax.load``), a saved
            result's path, or a checkpoint folder of ``train`` (its newest checkpoint is
            continued, and further checkpoints go to the same folder unless
            ``checkpoint_dir`` says otherwise).
        progress: show a progress bar.
        stop_after: stop after this many more updates (a multiple of ``curve_every``).
        time_limit: as for ``train``, in seconds from this call.
        devices: as for ``train`` (need not be the devices of the first part).
        checkpoint_dir, checkpoint_every: as for ``train`` (the folder may hold the earlier
            checkpoints of this run).
        on_curve: as for ``train``.

    Returns:
        The ``TrainResult`` with the curves of both parts.

    Raises:
        ValueError: a path that holds no readable result or checkpoint.
    """
    started = time.perf_counter()
    if not isinstance(result, TrainResult):
        folder = Path(result)
        if folder.is_dir():
            checkpoint_dir = folder if checkpoint_dir is None else checkpoint_dir
            result = storage.load(storage.latest_checkpoint(folder))
        else:
            result = storage.load(folder)
    cfg = result.config
    _check_time_limit(time_limit)
    checkpoint = _checkpointing(cfg, checkpoint_dir, checkpoint_every, fresh=False)
    mesh = sharding.seed_mesh(len(result.state.update), devices)
    runners = _groups_of(result.state, cfg, mesh)
    run = functools.partial(_run_groups, mesh=mesh)
    return TrainResult(cfg, *_drive(run, runners, cfg, cfg, result, stop_after, progress,
                                    started, time_limit, checkpoint, on_curve))


def sweep(config, seeds: int = 20, key: int = 0, progress: bool = True, devices=None,
          **values) -> list[TrainResult]:
    """Trains every value of the swept settings x ``seeds``, all in one compiled program.

    Example: ``sweep(cfg, k=[0.3, 0.6, 1.0])`` or ``sweep(cfg, actor_lr=[1e-4, 3e-4],
    critic_lr=[2e-4, 6e-4])`` (several swept settings are zipped: run i uses the i-th value
    of each). Result i equals ``train`` with those values and the same ``seeds`` and ``key``
    up to floating-point rounding: the batched program may round differently, and in a long
    run such differences can grow into another run of the same distribution (the paper
    recipe on linear-I, 4 seeds: lanes agreeing for a thousand updates, then apart).
    Settings that change shapes (grid, dt, batch sizes) are static: loop over them in Python.

    Args:
        config: a ``TrainConfig`` or a ``Preset``.
        seeds, key, progress, devices: as for ``train`` (the seeds are spread over the
            devices; every device runs every swept value).
        **values: sequences of values for any of ``apnjax.config.sweepable(config)``.

    Returns:
        One ``TrainResult`` per swept value.

    Raises:
        ValueError: an unknown or missing setting, or sequences of different lengths.
    """
    started = time.perf_counter()
    cfg = as_config(config)
    names = sweepable(cfg)
    if not values:
        raise ValueError(f"give at least one setting to sweep, one of {', '.join(names)}")
    unknown = sorted(set(values) - set(names))
    if unknown:
        raise ValueError(f"cannot sweep {unknown}: sweepable are {', '.join(names)}")
    lengths = {name: len(v) for name, v in values.items()}
    if len(set(lengths.values())) != 1 or 0 in lengths.values():
        raise ValueError(f"swept sequences must be non-empty and equally long, got {lengths}")
    n_values = next(iter(lengths.values()))
    configs = tuple(replace(cfg, **{name: v[i] for name, v in values.items()})
                    for i in range(n_values))
    mesh, keys = _seed_keys(seeds, key, devices)

    def run(runners, configs, n_updates):
        runner, point, greedy = _run_sweep(runners[0], configs, n_updates=n_updates, mesh=mesh)
        return [runner], point, greedy

    runner, curves, greedy, seconds = _drive(run, [_init_sweep(keys, configs, mesh)], cfg,
                                             configs, None, None, progress, started)
    return [TrainResult(c, *jax.tree.map(lambda x, i=i: x[i], (runner, curves, greedy)), seconds)
            for i, c in enumerate(configs)]


__all__ = ["POLICIES", "BestGreedy", "Curves", "RunnerState", "TrainResult", "UpdateStats",
           "make_train", "resume", "sweep", "train"]
