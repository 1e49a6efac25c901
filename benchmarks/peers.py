"""Peers: agent-steps/s of Stable-Baselines3 A2C, a paper-style PyTorch loop and apnjax, in one run.

All three learn on the same environment (a preset, linear-I by default) with the paper's
networks: actor 250-50 hidden ReLU units with a softmax over the headings, critic one hidden
layer of N = n_cells units, both fed the one-hot cell image.

* SB3 A2C (default hyper-parameters, n_steps 5) on ``apnjax.gym.NavigationEnv`` with the
  one-hot image observation, 1 env and ``--sb3-envs`` envs in a ``DummyVecEnv``;
  ``net_arch=dict(pi=[250, 50], vf=[N])``.
* A paper-style PyTorch loop (SI Algorithm 1): one episode at a time on the same Gymnasium
  adapter, 10 episodes per update, Monte-Carlo returns (discount 1), advantage Q - V, Adam
  1e-4 (actor) and 2e-4 (critic).
* apnjax: the whole training loop (``apnjax.train``, paper and fast mode, rollout +
  update; live agent-steps; fast mode also with its default 256-unit critic), and its rollout
  alone (vmapped
  ``env.step`` + actor forward with the row-lookup first layer + sampling, no update),
  labelled "rollout only".

Each peer is timed over a fixed number of steps after a warm-up, cut short after
``--max-seconds`` (the table says so); apnjax excludes compile time (best of the repeats).
SB3 A2C uses tanh by default; ReLU is set here to match the other two. Needs the ``[peers]``
extra (torch, gymnasium, stable-baselines3)::

    python benchmarks/peers.py [--json out.json] [--sb3-steps 2000] [--torch-steps 10000]
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

try:
    import torch
    from stable_baselines3 import A2C
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv
except ImportError as error:  # pragma: no cover - depends on the installed extras
    raise SystemExit(f"{error}: install the peers with `pip install 'apnjax[peers]'`") from error

import apnjax
from apnjax import agents
from apnjax import config as train_config
from apnjax import env as core
from apnjax.gym import NavigationEnv
from apnjax.training import train

ACTOR_HIDDEN = (250, 50)


# ---------------------------------------------------------------- Stable-Baselines3 A2C


class _StopAfter(BaseCallback):
    """Ends ``learn`` once ``seconds`` have passed (keeps a run short on a slow machine)."""

    def __init__(self, seconds: float):
        super().__init__()
        self.seconds = seconds
        self.capped = False

    def _on_training_start(self) -> None:
        self.deadline = time.perf_counter() + self.seconds

    def _on_step(self) -> bool:
        self.capped = time.perf_counter() > self.deadline
        return not self.capped


def sb3_a2c(name: str, n_envs: int, steps: int, warmup: int, max_seconds: float,
            seed: int) -> dict:
    """SB3 A2C agent-steps/s with the paper's network sizes on ``n_envs`` adapters.

    Times ``steps`` environment steps (all envs together) after ``warmup`` of them, or fewer
    if ``max_seconds`` pass first (then ``capped`` is true).
    """
    envs = DummyVecEnv(
        [lambda: NavigationEnv.from_preset(name, observation="image") for _ in range(n_envs)]
    )
    n_cells = envs.observation_space.shape[0] * envs.observation_space.shape[1]
    policy_kwargs = dict(
        net_arch=dict(pi=list(ACTOR_HIDDEN), vf=[n_cells]), activation_fn=torch.nn.ReLU
    )
    model = A2C("MlpPolicy", envs, policy_kwargs=policy_kwargs, seed=seed, device="cpu")
    model.learn(warmup)
    done_before = model.num_timesteps
    stop = _StopAfter(max_seconds)
    start = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False, callback=stop)
    seconds = time.perf_counter() - start
    measured = model.num_timesteps - done_before
    return dict(steps=measured, seconds=seconds, steps_per_s=measured / seconds,
                capped=stop.capped)


# ---------------------------------------------------------------- paper-style PyTorch loop


def paper_networks(n_cells: int, n_headings: int):
    """The paper's actor (250-50, softmax) and critic (one hidden layer of n_cells)."""
    nn = torch.nn
    widths = (n_cells, *ACTOR_HIDDEN)
    layers = []
    for fan_in, fan_out in zip(widths[:-1], widths[1:], strict=True):
        layers += [nn.Linear(fan_in, fan_out), nn.ReLU()]
    actor = nn.Sequential(*layers, nn.Linear(widths[-1], n_headings))
    critic = nn.Sequential(nn.Linear(n_cells, n_cells), nn.ReLU(), nn.Linear(n_cells, 1))
    return actor, critic


def returns_to_go(rewards: np.ndarray, discount: float) -> np.ndarray:
    """The Monte-Carlo return from every step of one episode: G_t = r_t + discount G_(t+1)."""
    returns = np.empty(len(rewards), np.float64)
    running = 0.0
    for t in range(len(rewards) - 1, -1, -1):
        running = rewards[t] + discount * running
        returns[t] = running
    return returns


def paper_update(actor, critic, actor_opt, critic_opt, episodes, discount: float = 1.0) -> None:
    """One A2C update (SI Algorithm 1) from a list of (images, actions, rewards) episodes."""
    images = torch.from_numpy(np.concatenate([e[0] for e in episodes]))
    actions = torch.from_numpy(np.concatenate([e[1] for e in episodes]))
    returns = torch.from_numpy(
        np.concatenate([returns_to_go(e[2], discount) for e in episodes]).astype(np.float32)
    )
    lengths = torch.tensor([len(e[1]) for e in episodes])
    values = critic(images).squeeze(-1)
    advantages = returns - values.detach()
    log_probs = torch.distributions.Categorical(logits=actor(images)).log_prob(actions)
    actor_loss = -(log_probs * advantages).sum() / len(episodes)
    # (1/K) sum_i (1/T_i) sum_t (V - Q)^2: weight each step by 1 / its episode's length.
    weights = torch.repeat_interleave(1.0 / lengths, lengths)
    critic_loss = (weights * (values - returns) ** 2).sum() / len(episodes)
    for optimiser, loss in ((actor_opt, actor_loss), (critic_opt, critic_loss)):
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()


def run_episode(gym_env, actor):
    """One episode of the actor's sampled policy: (images, actions, rewards) arrays."""
    image, _ = gym_env.reset()
    images, actions, rewards = [], [], []
    while True:
        flat = image.reshape(-1)
        with torch.no_grad():
            logits = actor(torch.from_numpy(flat))
        action = int(torch.distributions.Categorical(logits=logits).sample())
        image, reward, terminated, truncated, _ = gym_env.step(action)
        images.append(flat)
        actions.append(action)
        rewards.append(reward)
        if terminated or truncated:
            return np.stack(images), np.array(actions), np.array(rewards)


def paper_torch_loop(name: str, steps: int, episodes_per_update: int, max_seconds: float,
                     seed: int) -> dict:
    """Agent-steps/s of a paper-style loop: one episode at a time, K episodes per update.

    Times whole updates until ``steps`` steps are done or ``max_seconds`` have passed
    (then ``capped`` is true), after one warm-up update.
    """
    torch.manual_seed(seed)
    gym_env = NavigationEnv.from_preset(name, observation="image")
    n_cells = int(np.prod(gym_env.observation_space.shape))
    actor, critic = paper_networks(n_cells, gym_env.action_space.n)
    actor_opt = torch.optim.Adam(actor.parameters(), lr=1e-4)
    critic_opt = torch.optim.Adam(critic.parameters(), lr=2e-4)
    gym_env.reset(seed=seed)

    def one_update():
        episodes = [run_episode(gym_env, actor) for _ in range(episodes_per_update)]
        paper_update(actor, critic, actor_opt, critic_opt, episodes)
        return sum(len(e[1]) for e in episodes)

    one_update()  # warm-up
    measured, updates, seconds = 0, 0, 0.0
    start = time.perf_counter()
    while measured < steps and seconds < max_seconds:
        measured += one_update()
        updates += 1
        seconds = time.perf_counter() - start
    return dict(
        steps=measured, seconds=seconds, steps_per_s=measured / seconds,
        mean_episode_length=measured / (updates * episodes_per_update),
        capped=measured < steps,
    )


# ---------------------------------------------------------------- apnjax


def _timed(run, repeats: int) -> tuple[float, list[tuple[float, int]]]:
    """Compile + first-run seconds of ``run(key)``, then (seconds, int result) of each repeat."""
    start = time.perf_counter()
    jax.block_until_ready(run(jax.random.key(0)))
    compile_s = time.perf_counter() - start
    runs = []
    for repeat in range(repeats):
        start = time.perf_counter()
        result = jax.block_until_ready(run(jax.random.key(repeat + 1)))
        runs.append((time.perf_counter() - start, int(result)))
    return compile_s, runs


def _seed_actors(params: core.EnvParams, seeds: int):
    actor = agents.Actor(params.n_cells, params.n_headings, ACTOR_HIDDEN)
    keys = jax.random.split(jax.random.key(0), seeds)
    variables = jax.vmap(lambda key: actor.init(key, jnp.int32(0)))(keys)
    return actor, variables


def apnjax_rollout_paper(params: core.EnvParams, seeds: int, episodes: int, repeats: int):
    """Rollout only, paper mode: per seed ``episodes`` complete masked episodes (no update).

    Live steps are those inside an episode; the fixed-length scans also simulate masked ones.
    """
    actor, variables = _seed_actors(params, seeds)

    def seed_rollouts(seed_variables, key):
        def policy(policy_key, cell):
            return jax.random.categorical(policy_key, actor.apply(seed_variables, cell))

        keys = jax.random.split(key, episodes)
        trajectories = jax.vmap(core.rollout, in_axes=(0, None, None))(keys, params, policy)
        return trajectories.live.sum()

    run = jax.jit(
        lambda key: jax.vmap(seed_rollouts)(variables, jax.random.split(key, seeds)).sum()
    )
    compile_s, runs = _timed(run, repeats)
    seconds, live = max(runs, key=lambda run: run[1] / run[0])
    simulated = seeds * episodes * params.max_steps
    return dict(
        steps=live, seconds=seconds, steps_per_s=live / seconds, compile_s=compile_s,
        live_fraction=live / simulated, simulated_steps_per_s=simulated / seconds,
    )


def apnjax_rollout_batch(params: core.EnvParams, seeds: int, n_envs: int, n_steps: int,
                         repeats: int):
    """Rollout only, fast-mode shape: per seed ``n_envs`` auto-resetting envs x ``n_steps``."""
    actor, variables = _seed_actors(params, seeds)
    step_all = jax.vmap(core.step, in_axes=(0, 0, 0, None))

    def seed_rollout(seed_variables, key):
        cells, states = jax.vmap(core.reset, in_axes=(0, None))(
            jax.random.split(key, n_envs), params
        )
        start_cell, start_state = cells[0], jax.tree.map(lambda leaf: leaf[0], states)

        def one_step(carry, step_key):
            cells, states = carry
            action_key, env_key = jax.random.split(step_key)
            logits = actor.apply(seed_variables, cells)
            actions = jax.random.categorical(action_key, logits)
            cells, states, _, terminated, truncated, _ = step_all(
                jax.random.split(env_key, n_envs), states, actions, params
            )
            done = terminated | truncated
            # Every start is the same state: finished envs restart there.
            states = jax.tree.map(
                lambda fresh, moved: jnp.where(
                    done.reshape(-1, *([1] * (moved.ndim - 1))), fresh, moved
                ),
                start_state, states,
            )
            cells = jnp.where(done, start_cell, cells)
            return (cells, states), done.sum()

        _, finished = jax.lax.scan(one_step, (cells, states), jax.random.split(key, n_steps))
        return finished.sum()

    run = jax.jit(
        lambda key: jax.vmap(seed_rollout)(variables, jax.random.split(key, seeds)).sum()
    )
    compile_s, runs = _timed(run, repeats)
    seconds, finished = min(runs)
    steps = seeds * n_envs * n_steps
    return dict(steps=steps, seconds=seconds, steps_per_s=steps / seconds, compile_s=compile_s,
                episodes_finished=finished)


def apnjax_train(cfg, seeds: int, repeats: int) -> dict:
    """Live agent-steps/s of ``apnjax.train`` (rollout + update), compile excluded.

    The first call compiles; the timed calls reuse the compiled chunk (same static config).
    """
    start = time.perf_counter()
    jax.block_until_ready(train(cfg, seeds=seeds, progress=False).state)
    compile_s = time.perf_counter() - start
    best = None
    for repeat in range(repeats):
        start = time.perf_counter()
        state = jax.block_until_ready(
            train(cfg, seeds=seeds, key=repeat + 1, progress=False).state
        )
        seconds = time.perf_counter() - start
        live, simulated = int(state.agent_steps.sum()), int(state.simulated_steps.sum())
        if best is None or live / seconds > best["steps_per_s"]:
            best = dict(steps=live, seconds=seconds, steps_per_s=live / seconds,
                        compile_s=compile_s, live_fraction=live / simulated,
                        updates_per_s=cfg.n_updates / seconds)
    return best


def apnjax_figures(name: str, args) -> list[tuple[str, dict]]:
    """apnjax's rows of the table: the trainer, then rollout-only throughput."""
    params = apnjax.preset(name).env
    paper = train_config.paper(params, n_updates=args.paper_updates,
                               curve_every=args.paper_updates,
                               row_updates=args.paper_row_updates)
    fast = train_config.fast(params, n_updates=args.fast_updates, curve_every=args.fast_updates,
                             critic_hidden=None, actor_hidden=ACTOR_HIDDEN)
    return [
        (f"apnjax train, paper mode ({args.seeds} seeds, {args.paper_updates} updates, "
         f"{args.paper_row_updates} rows)", apnjax_train(paper, args.seeds, args.train_repeats)),
        (f"apnjax train, fast mode ({args.seeds} seeds, {args.fast_updates} updates)",
         apnjax_train(fast, args.seeds, args.train_repeats)),
        (f"apnjax train, fast mode, 256-unit critic ({args.seeds} seeds)",
         apnjax_train(train_config.replace(fast, critic_hidden=256), args.seeds,
                      args.train_repeats)),
        (f"apnjax rollout only, paper shape ({args.seeds} seeds x {args.episodes} episodes)",
         apnjax_rollout_paper(params, args.seeds, args.episodes, args.repeats)),
        (f"apnjax rollout only, fast shape ({args.seeds} seeds x {args.batch_envs} envs x "
         f"{args.batch_steps} steps)",
         apnjax_rollout_batch(params, args.seeds, args.batch_envs, args.batch_steps,
                              args.repeats)),
    ]


# ---------------------------------------------------------------- main


def machine() -> dict:
    versions = {
        package: importlib.metadata.version(package)
        for package in ("jax", "jaxlib", "flax", "torch", "stable_baselines3", "gymnasium",
                        "numpy")
    }
    return dict(
        cpus=os.cpu_count(), torch_threads=torch.get_num_threads(),
        processor=platform.processor() or platform.machine(),
        jax_devices=[str(device) for device in jax.devices()], versions=versions,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="linear-I")
    parser.add_argument("--sb3-steps", type=int, default=2_000,
                        help="timed SB3 steps with 1 env (x --sb3-envs with several)")
    parser.add_argument("--sb3-envs", type=int, default=10)
    parser.add_argument("--sb3-warmup", type=int, default=50,
                        help="untimed SB3 steps first (x --sb3-envs with several)")
    parser.add_argument("--torch-steps", type=int, default=10_000,
                        help="timed steps of the paper-style loop (whole updates)")
    parser.add_argument("--max-seconds", type=float, default=20.0,
                        help="cap on each peer's timed phase (fewer steps if reached)")
    parser.add_argument("--torch-threads", type=int, default=os.cpu_count(),
                        help="torch.set_num_threads (default: the CPU count)")
    parser.add_argument("--paper-row-updates", default="dense", choices=("dense", "lazy"),
                        help="apnjax paper mode's table optimiser (dense: as PyTorch)")
    parser.add_argument("--episodes", type=int, default=10, help="episodes per update (K)")
    parser.add_argument("--seeds", type=int, default=20, help="apnjax seeds")
    parser.add_argument("--batch-envs", type=int, default=256)
    parser.add_argument("--batch-steps", type=int, default=16)
    parser.add_argument("--repeats", type=int, default=3, help="timed apnjax rollout runs")
    parser.add_argument("--paper-updates", type=int, default=5,
                        help="updates of one timed apnjax paper-mode training run")
    parser.add_argument("--fast-updates", type=int, default=3,
                        help="updates of one timed apnjax fast-mode training run")
    parser.add_argument("--train-repeats", type=int, default=1,
                        help="timed apnjax training runs (best counts)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", default=None, help="also write the figures to this file")
    args = parser.parse_args()

    torch.set_num_threads(args.torch_threads)
    info = machine()
    print(f"{info['cpus']} CPUs ({info['processor']}), torch threads {info['torch_threads']}, "
          f"jax devices {info['jax_devices']}")
    print(", ".join(f"{package} {version}" for package, version in info["versions"].items()))
    print(f"preset {args.preset}; wall-clock on this machine, noisy if it is shared\n")

    peers = [
        ("SB3 A2C, 1 env",
         sb3_a2c(args.preset, 1, args.sb3_steps, args.sb3_warmup, args.max_seconds, args.seed)),
        (f"SB3 A2C, {args.sb3_envs} envs (DummyVecEnv)",
         sb3_a2c(args.preset, args.sb3_envs, args.sb3_steps * args.sb3_envs,
                 args.sb3_warmup * args.sb3_envs, args.max_seconds, args.seed)),
        (f"paper-style PyTorch loop ({args.episodes} episodes / update)",
         paper_torch_loop(args.preset, args.torch_steps, args.episodes, args.max_seconds,
                          args.seed)),
    ]
    ours = apnjax_figures(args.preset, args)

    width = max(len(label) for label, _ in peers + ours)
    print(f"{'':<{width}} {'agent-steps/s':>14} {'steps':>9} {'seconds':>8}")
    for label, row in peers + ours:
        note = "  (time cap reached)" if row.get("capped") else ""
        print(f"{label:<{width}} {row['steps_per_s']:>14,.0f} {row['steps']:>9,} "
              f"{row['seconds']:>8.2f}{note}")
    print()
    for label, row in ours:
        details = [f"compile + first run {row['compile_s']:.1f} s"]
        if "live_fraction" in row:
            details.append(f"live fraction {row['live_fraction']:.3f}")
        if "updates_per_s" in row:
            details.append(f"{row['updates_per_s']:.1f} updates/s")
        print(f"{label}: " + ", ".join(details))
    for label, row in peers:
        if "mean_episode_length" in row:
            print(f"{label}: mean episode length {row['mean_episode_length']:.1f} steps")

    ratios = {
        ours_label: {peer_label: row["steps_per_s"] / peer["steps_per_s"]
                     for peer_label, peer in peers}
        for ours_label, row in ours
    }
    print("\nratio apnjax / peer (agent-steps/s)")
    short = [label.split(" (")[0] for label, _ in peers]
    print(f"{'':<{width}} " + " ".join(f"{label:>26}" for label in short))
    for ours_label, by_peer in ratios.items():
        print(f"{ours_label:<{width}} " + " ".join(f"{r:>25,.0f}x" for r in by_peer.values()))

    if args.json:
        record = dict(
            machine=info, args=vars(args),
            rows=[dict(label=label, **row) for label, row in peers + ours], ratios=ratios,
        )
        with open(args.json, "w") as handle:
            json.dump(record, handle, indent=1)


if __name__ == "__main__":
    main()
