"""Peers, time to the goal: wall-clock until greedy paths come within 2% of the optimum.

Issue 13, section 3. Where ``peers.py`` compares agent-steps/s, this script compares what a
user waits for: the wall-clock from the start of training until the greedy (argmax) path
from the start arrives within ``--tolerance`` (2%) of the exact ball optimum, on one
machine, in one process, learner after learner (each gets the CPU alone):

* ``sb3-default``: Stable-Baselines3 A2C with its own tuned defaults (MlpPolicy 64-64 tanh,
  RMSprop 7e-4, n_steps 5), ``--sb3-envs`` envs in a ``DummyVecEnv``;
* ``sb3-paper``: the same with the paper's networks (actor 250-50, critic one hidden layer of
  n_cells units, ReLU), as ``peers.py`` times it;
* ``torch-paper``: the paper-style PyTorch loop of ``peers.py`` (SI Algorithm 1: 10 complete
  episodes an update, Monte-Carlo returns, Adam 1e-4 / 2e-4), with the choices the apnjax
  paper recipe makes where the SI is silent (discount 0.99, a time-out charged like
  leaving: ``config.paper(preset)``'s environment);
* ``apnjax-paper``: ``apnjax.train(config.paper(preset), seeds)`` (the same algorithm);
* ``apnjax-fast``: ``apnjax.train(config.fast(preset), seeds)`` (PPO, its own networks);
* ``apnjax-fast-paper-nets``: the fast recipe with the paper's networks.

Every learner trains on the same environment (``config.paper(preset).env``: the paper's
reward, the time-out charged like leaving, which the fast recipe's learning does not need
but does not mind) and is judged alike: its greedy policy of every cell is flown by
``apnjax.env.rollout`` (the training environment's own flight, as apnjax's curves fly
its greedy paths; not flown again at finer substeps) and the arrival time compared with
``optimal.exact``. The peers run
one seed at a time; each seed trains until its greedy path is within the tolerance or the
learner's ``--budget`` seconds (all its seeds together) are spent, its greedy path judged
every ``--eval-every`` seconds (the judging time is not counted). apnjax runs its seeds
together (vmapped) and is judged at its curve points; its goal is the first point at which
at least 90% of the seeds are within the tolerance, and its clock includes compilation. Also
printed: when the policies each apnjax run keeps (``TrainResult.best_params``, a seed's
fastest greedy policy so far) are within it for 90% of the seeds, which counts a seed from
its first point within the tolerance on, as a peer's seed is counted.

A peer's time for 20 seeds is *extrapolated*: 20 x the median of its seeds' times, one seed
at a time (its seeds that do not reach the goal count as the budget, a lower bound). Where
no seed of a peer reaches the goal the script says so and prints, beside it, the
agent-steps its nearest apnjax learner needed divided by the peer's rate: what the peer
would need at that learner's sample efficiency (an estimate, labelled as such). The nearest
learner runs the same algorithm only for the PyTorch loop (``apnjax-paper``); SB3's A2C is
set beside apnjax's PPO (``apnjax-fast``, and ``apnjax-fast-paper-nets`` for the paper's
networks).

    pip install torch==2.13.0 'apnjax[peers]'
    python benchmarks/peers_goal.py [--budget 600] [--learners sb3-default torch-paper ...]
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

import apnjax
from apnjax import config as train_config
from apnjax import env as core
from apnjax import optimal
from apnjax.evaluation import summarize
from apnjax.training import train

# The peers (torch, SB3, gymnasium) are imported where they run, so that the judging and
# apnjax's side import without them.


def paper_actor(env_params) -> tuple[int, ...]:
    """The hidden widths of the paper's actor, as the paper recipe builds it (250-50)."""
    return train_config.paper(env_params).algorithm.actor_hidden

LEARNERS = ("sb3-default", "sb3-paper", "torch-paper", "apnjax-paper", "apnjax-fast",
            "apnjax-fast-paper-nets")


# ---------------------------------------------------------------- judging a greedy policy


def greedy_flight(env_params: core.EnvParams):
    """A jitted function: (n_cells,) greedy heading of every cell -> the flight's arrival time
    (inf if the greedy path does not arrive)."""

    @jax.jit
    def fly(headings):
        def policy(_, cell):
            return headings[cell].astype(env_params.action_dtype)

        trajectory = core.rollout(jax.random.key(0), env_params, policy)
        return jnp.where(trajectory.arrived, trajectory.time, jnp.inf)

    return lambda headings: float(fly(jnp.asarray(headings)))


def identity_images(env_params: core.EnvParams) -> np.ndarray:
    """(n_cells, nx, ny) the one-hot image of every cell (row-major flat index = cell)."""
    return np.eye(env_params.n_cells, dtype=np.float32).reshape(-1, *env_params.resolution)


class Judge:
    """Times a learner's training and judges its greedy path at most every ``eval_every``
    seconds of training; the time spent judging is kept off the clock."""

    def __init__(self, env_params, reference: float, tolerance: float, eval_every: float,
                 deadline: float):
        self.fly = greedy_flight(env_params)
        self.images = identity_images(env_params)
        self.reference, self.tolerance, self.eval_every = reference, tolerance, eval_every
        self.deadline = deadline  # seconds of training this seed may still use
        self.started = time.perf_counter()
        self.paused = 0.0
        self.last = 0.0
        self.trace: list[tuple[float, int, float]] = []  # (seconds, agent-steps, greedy time)

    def seconds(self) -> float:
        return time.perf_counter() - self.started - self.paused

    def due(self) -> bool:
        """Whether to judge now: ``eval_every`` seconds since the last time, or the deadline
        passed (its last judgement)."""
        seconds = self.seconds()
        return seconds - self.last >= self.eval_every or seconds >= self.deadline

    def judge(self, headings_of, agent_steps: int) -> None:
        """Records the greedy time of ``headings_of(images)`` (the argmax of every cell)."""
        self.last = seconds = self.seconds()
        begun = time.perf_counter()
        self.trace.append((seconds, int(agent_steps), self.fly(headings_of(self.images))))
        self.paused += time.perf_counter() - begun

    def reached(self) -> bool:
        return bool(self.trace) and self.trace[-1][2] <= self.reference * (1 + self.tolerance)

    def done(self) -> bool:
        return self.reached() or self.seconds() >= self.deadline

    def outcome(self) -> dict:
        times = [point[2] for point in self.trace]
        return dict(reached=self.reached(), seconds=self.trace[-1][0] if self.trace else 0.0,
                    agent_steps=self.trace[-1][1] if self.trace else 0,
                    best_gap=min(times) / self.reference - 1 if times else np.inf,
                    trace=self.trace)


# ---------------------------------------------------------------- the peers, one seed at a time


def _peers():
    """``benchmarks/peers.py`` (its torch loop and networks), or a clear exit without the extras."""
    try:
        import peers
    except ImportError:  # imported by the tests, not run as a script
        from benchmarks import peers
    return peers


def sb3_seed(env_params, judge: Judge, seed: int, n_envs: int, paper_networks: bool) -> None:
    """Trains one SB3 A2C seed until ``judge`` says stop."""
    _peers()  # exits with the install line where the extras are missing
    import torch
    from stable_baselines3 import A2C
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv

    from apnjax.gym import NavigationEnv

    class JudgeCallback(BaseCallback):
        """Judges the greedy path as training goes; stops at the goal or the deadline."""

        def _on_step(self) -> bool:
            if judge.due():
                judge.judge(self._headings, self.model.num_timesteps)
            return not judge.done()

        def _headings(self, images):
            return np.asarray(self.model.predict(images, deterministic=True)[0])

    envs = DummyVecEnv([lambda: NavigationEnv(env_params, observation="image")
                        for _ in range(n_envs)])
    kwargs = {}
    if paper_networks:
        kwargs["policy_kwargs"] = dict(net_arch=dict(pi=list(paper_actor(env_params)),
                                                     vf=[env_params.n_cells]),
                                       activation_fn=torch.nn.ReLU)
    model = A2C("MlpPolicy", envs, seed=seed, device="cpu", **kwargs)
    judge.started = time.perf_counter()  # model construction is not training
    model.learn(10**12, callback=JudgeCallback())


def torch_paper_seed(env_params, judge: Judge, seed: int, episodes_per_update: int,
                     discount: float) -> None:
    """Trains one seed of the paper-style PyTorch loop until ``judge`` says stop."""
    peers = _peers()
    import torch

    from apnjax.gym import NavigationEnv

    torch.manual_seed(seed)
    gym_env = NavigationEnv(env_params, observation="image")
    actor, critic = peers.paper_networks(env_params.n_cells, gym_env.action_space.n)
    actor_opt = torch.optim.Adam(actor.parameters(), lr=1e-4)
    critic_opt = torch.optim.Adam(critic.parameters(), lr=2e-4)
    gym_env.reset(seed=seed)

    def headings(images):
        with torch.no_grad():
            logits = actor(torch.from_numpy(images.reshape(len(images), -1)))
        return logits.argmax(-1).numpy()

    steps = 0
    judge.started = time.perf_counter()
    while not judge.done():
        episodes = [peers.run_episode(gym_env, actor) for _ in range(episodes_per_update)]
        peers.paper_update(actor, critic, actor_opt, critic_opt, episodes, discount)
        steps += sum(len(episode[1]) for episode in episodes)
        if judge.due():
            judge.judge(headings, steps)


def peer(name: str, env_params, reference: float, args) -> dict:
    """One peer: seeds one after another until the goal or ``args.budget`` seconds in all."""
    seeds, spent = [], 0.0
    while spent < args.budget and len(seeds) < args.seeds:
        judge = Judge(env_params, reference, args.tolerance, args.eval_every,
                      deadline=args.budget - spent)
        if name.startswith("sb3"):
            sb3_seed(env_params, judge, len(seeds), args.sb3_envs, name == "sb3-paper")
        else:
            torch_paper_seed(env_params, judge, len(seeds), args.episodes, args.discount)
        outcome = judge.outcome()
        seeds.append(outcome)
        spent += outcome["seconds"]
        print(f"  {name} seed {len(seeds) - 1}: "
              + (f"within {100 * args.tolerance:g}% after {outcome['seconds']:.0f} s"
                 if outcome["reached"] else f"not within {100 * args.tolerance:g}% in "
                 f"{outcome['seconds']:.0f} s") + f", {outcome['agent_steps']:,} agent-steps, "
              f"best gap {100 * outcome['best_gap']:+.2f}%", flush=True)
    return dict(kind="peer", seeds=seeds)


def extrapolated_seconds(seeds: list[dict], budget: float, count: int) -> float:
    """``count`` seeds one after another: count x the median seed's seconds, a seed that did
    not reach the goal counting as the whole budget (so a lower bound where any did not)."""
    times = [seed["seconds"] if seed["reached"] else budget for seed in seeds]
    return count * float(np.median(times))


# ---------------------------------------------------------------- apnjax, all seeds at once


def apnjax_learner(cfg, reference: float, args) -> dict:
    """``apnjax.train`` on ``args.apnjax_seeds`` seeds, at most ``args.budget`` seconds; the
    goal is the first curve point with >= ``args.fraction`` of the seeds within tolerance."""
    result = train(cfg, seeds=args.apnjax_seeds, time_limit=args.budget, progress=False)
    times = np.asarray(result.curves.greedy_time)  # (seeds, points)
    within = times <= reference * (1 + args.tolerance)
    seconds = np.asarray(result.wall_seconds)
    steps = np.asarray(result.curves.agent_steps)  # (seeds, points), cumulative per seed
    goal = np.flatnonzero(within.mean(axis=0) >= args.fraction)
    hit = int(goal[0]) if goal.size else None
    # The looser goal of issue 13's section 2 and ``evaluation.summarize``: >= 90% of the
    # seeds arrive and their median is within tolerance.
    median_goal = summarize(result, reference, fraction=args.fraction,
                            tolerance=args.tolerance)
    first = [int(np.argmax(row)) if row.any() else None for row in within]
    # The policies each run keeps (``TrainResult.best_params``): a seed counts from its first
    # point within tolerance on, as a peer's seed stops at its first judgement within it.
    kept = np.flatnonzero(np.logical_or.accumulate(within, axis=1).mean(axis=0)
                          >= args.fraction)
    kept_hit = int(kept[0]) if kept.size else None
    return dict(
        kind="apnjax", seeds=args.apnjax_seeds, points=len(seconds),
        first_point_seconds=float(seconds[0]), curve_every=cfg.curve_every,
        goal_seconds=None if hit is None else float(seconds[hit]),
        goal_update=None if hit is None else int(result.curves.update[0, hit]),
        goal_steps_per_seed=None if hit is None else float(steps[:, hit].mean()),
        median_goal_seconds=median_goal.goal_seconds,
        median_goal_update=median_goal.goal_update,
        kept_goal_seconds=None if kept_hit is None else float(seconds[kept_hit]),
        kept_goal_update=None if kept_hit is None else int(result.curves.update[0, kept_hit]),
        seeds_within_at_end=int(within[:, -1].sum()),
        median_gap_at_end=float(np.median(times[:, -1]) / reference - 1),
        seconds=float(seconds[-1]), updates=int(result.curves.update[0, -1]),
        steps_per_seed=float(steps[:, -1].mean()),
        seed_first_seconds=[None if f is None else float(seconds[f]) for f in first],
        seed_first_steps=[None if f is None else float(steps[s, f])
                          for s, f in enumerate(first)],
    )


def apnjax_config(name: str, preset):
    """The training configuration of an apnjax learner (``LEARNERS``)."""
    if name == "apnjax-paper":
        # Judged every 50 updates (the recipe's default is every 260).
        return train_config.paper(preset, curve_every=50)
    env = train_config.paper(preset).env  # the environment every learner trains on
    # Judged as the peers are, by each cell's most probable heading (not the fast recipe's
    # heading nearest the mean).
    if name == "apnjax-fast":
        return train_config.fast(env, greedy="mode")
    return train_config.fast(env, actor_hidden=paper_actor(env), critic_hidden=None,
                             greedy="mode")


# ---------------------------------------------------------------- main


def _line(name: str, row: dict, args) -> str:
    tolerance = f"{100 * args.tolerance:g}%"
    if row["kind"] == "apnjax":
        median = ("; the median within it (>= " f"{100 * args.fraction:g}% arriving) "
                  + ("never" if row["median_goal_seconds"] is None else
                     f"after {row['median_goal_seconds']:.0f} s (update "
                     f"{row['median_goal_update']:,})"))
        median += ("; the kept best policies of >= " f"{100 * args.fraction:g}% within it "
                   + ("never" if row["kept_goal_seconds"] is None else
                      f"after {row['kept_goal_seconds']:.0f} s (update "
                      f"{row['kept_goal_update']:,})"))
        if row["goal_seconds"] is None:
            return (f"{name}: {row['seeds']} seeds, goal not reached in {row['seconds']:.0f} s "
                    f"({row['updates']:,} updates, {row['steps_per_seed']:,.0f} agent-steps a "
                    f"seed); at the end {row['seeds_within_at_end']}/{row['seeds']} within "
                    f"{tolerance}, median gap {100 * row['median_gap_at_end']:+.2f}%{median}")
        return (f"{name}: {row['seeds']} seeds, {100 * args.fraction:g}% of them within "
                f"{tolerance} after {row['goal_seconds']:.0f} s (update {row['goal_update']:,}, "
                f"{row['goal_steps_per_seed']:,.0f} agent-steps a seed; compilation and the "
                f"first {row['curve_every']} updates took {row['first_point_seconds']:.0f} s)"
                f"{median}")
    seeds = row["seeds"]
    reached = [seed for seed in seeds if seed["reached"]]
    text = (f"{name}: {len(reached)}/{len(seeds)} seeds within {tolerance} in "
            f"{sum(seed['seconds'] for seed in seeds):.0f} s one after another")
    if reached:
        each = ", ".join(f"{seed['seconds']:.0f}" for seed in reached)
        text += (f" (each after {each} s); "
                 f"{args.apnjax_seeds} seeds extrapolated: >= "
                 f"{row['extrapolated_seconds']:,.0f} s")
    best = min(seed["best_gap"] for seed in seeds)
    text += f"; best greedy gap seen {100 * best:+.2f}%, {row['steps_per_s']:,.0f} agent-steps/s"
    return text


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="linear-I")
    parser.add_argument("--learners", nargs="+", default=list(LEARNERS), choices=LEARNERS)
    parser.add_argument("--budget", type=float, default=600.0,
                        help="seconds of training per learner (all its seeds together)")
    parser.add_argument("--tolerance", type=float, default=0.02)
    parser.add_argument("--fraction", type=float, default=0.9,
                        help="share of apnjax's seeds that must be within the tolerance")
    parser.add_argument("--eval-every", type=float, default=10.0,
                        help="seconds of a peer's training between judgements")
    parser.add_argument("--seeds", type=int, default=20, help="at most this many peer seeds")
    parser.add_argument("--apnjax-seeds", type=int, default=20)
    parser.add_argument("--sb3-envs", type=int, default=10)
    parser.add_argument("--episodes", type=int, default=10, help="the PyTorch loop's K")
    parser.add_argument("--discount", type=float, default=0.99, help="the PyTorch loop's")
    parser.add_argument("--torch-threads", type=int, default=None)
    parser.add_argument("--json", default=None, help="also write the figures to this file")
    args = parser.parse_args()
    peers = _peers()
    import torch

    if args.torch_threads:
        torch.set_num_threads(args.torch_threads)

    preset = apnjax.preset(args.preset)
    env_params = train_config.paper(preset).env
    reference = optimal.exact(env_params.field, env_params.start, env_params.target,
                              v0=env_params.v0, radius=env_params.target_radius).time
    info = peers.machine()
    print(f"{info['cpus']} CPUs ({info['processor']}), torch threads {info['torch_threads']}; "
          + ", ".join(f"{package} {version}" for package, version in info["versions"].items()))
    print(f"{args.preset}: T* = {reference:.4f}; goal: greedy time <= "
          f"{reference * (1 + args.tolerance):.4f}; budget {args.budget:.0f} s a learner\n",
          flush=True)

    rows = {}
    for name in args.learners:
        if name.startswith("apnjax"):
            row = apnjax_learner(apnjax_config(name, preset), reference, args)
        else:
            row = peer(name, env_params, reference, args)
            seeds = row["seeds"]
            row["steps_per_s"] = (sum(seed["agent_steps"] for seed in seeds)
                                  / max(sum(seed["seconds"] for seed in seeds), 1e-9))
            row["extrapolated_seconds"] = extrapolated_seconds(seeds, args.budget,
                                                               args.apnjax_seeds)
        rows[name] = row
        print(_line(name, row, args), flush=True)

    # A peer that never reached the goal, at the sample efficiency of its nearest apnjax
    # learner (the same algorithm only for the PyTorch loop).
    same_algorithm = {"torch-paper": "apnjax-paper", "sb3-paper": "apnjax-fast-paper-nets",
                      "sb3-default": "apnjax-fast"}
    print()
    for name, row in rows.items():
        ours = rows.get(same_algorithm.get(name, ""))
        if row["kind"] != "peer" or any(seed["reached"] for seed in row["seeds"]) or not ours:
            continue
        if ours["goal_steps_per_seed"] is None:
            print(f"{name}: neither it nor {same_algorithm[name]} reached the goal")
            continue
        estimate = args.apnjax_seeds * ours["goal_steps_per_seed"] / row["steps_per_s"]
        print(f"{name}: estimate at {same_algorithm[name]}'s {ours['goal_steps_per_seed']:,.0f} "
              f"agent-steps a seed: {estimate:,.0f} s for {args.apnjax_seeds} seeds")
    reached = {name: (row["goal_seconds"] if row["kind"] == "apnjax"
                      else row["extrapolated_seconds"])
               for name, row in rows.items()}
    for name, row in rows.items():
        if row["kind"] == "apnjax" and row["goal_seconds"] is not None:
            ratios = ", ".join(f"{other} {reached[other] / row['goal_seconds']:,.1f}x"
                               for other in rows if other != name and reached[other]
                               and rows[other]["kind"] == "peer")
            if ratios:
                print(f"{name} against the peers' extrapolated {args.apnjax_seeds} seeds "
                      f"(lower bounds where a seed did not arrive): {ratios}")
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(dict(machine=info, args=vars(args), reference=reference, rows=rows),
                      handle, indent=1, default=float)


if __name__ == "__main__":
    main()
