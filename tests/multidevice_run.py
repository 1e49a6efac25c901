"""Runs a small training on several devices or processes; driven by ``test_sharding.py``.

``python multidevice_run.py devices OUT [MODES] [quick]``: under
``XLA_FLAGS=--xla_force_host_platform_device_count=2``, trains on both fake CPU devices and
on one, and checks them against each other here (the sharding is only visible in-process);
``quick`` skips the checks of a run resumed on other devices and of a sweep.
``python multidevice_run.py process RANK N PORT OUT``: one of N processes of a
``jax.distributed`` run on CPU; rank 0 pickles the host copy of the result to OUT.
"""

import pickle
import sys

import jax
from test_train import _fast, _host, _leaves_close, _paper

from apnjax import (
    sharding,
    training,  # noqa: E402
)


def _devices_of(result) -> int:
    return len(jax.tree.leaves(result.state.actor.params)[0].sharding.device_set)


def on_two_devices(out: str, modes: str = "fast,paper", extent: str = "full") -> None:
    assert len(jax.devices()) == 2, jax.devices()
    assert len(sharding.seed_mesh(3).devices) == 1  # 3 seeds do not split over 2 devices
    assert len(sharding.seed_mesh(4).devices) == 2
    for cfg in [{"fast": _fast, "paper": _paper}[mode]() for mode in modes.split(",")]:
        one = training.train(cfg, seeds=4, key=3, progress=False, devices=jax.devices()[:1])
        two = training.train(cfg, seeds=4, key=3, progress=False)
        assert (_devices_of(one), _devices_of(two)) == (1, 2)
        _leaves_close((one.state, one.curves, one.greedy), (two.state, two.curves, two.greedy))
        if extent == "quick":
            continue
        # Half on two devices, the rest on one: the same as the whole on two.
        half = training.train(cfg, seeds=4, key=3, progress=False, stop_after=cfg.curve_every)
        rest = training.resume(half, progress=False, devices=jax.devices()[:1])
        _leaves_close((rest.state, rest.curves), (two.state, two.curves))
    if extent == "quick":
        with open(out, "w") as file:
            file.write("ok")
        return
    cfg = _fast()
    swept = training.sweep(cfg, seeds=2, key=3, progress=False, actor_lr=[1e-3, 3e-3])
    alone = training.sweep(cfg, seeds=2, key=3, progress=False, devices=jax.devices()[:1],
                           actor_lr=[1e-3, 3e-3])
    for a, b in zip(swept, alone, strict=True):
        _leaves_close((a.state, a.curves), (b.state, b.curves))
    with open(out, "w") as file:
        file.write("ok")


def in_process(rank: int, processes: int, port: str, out: str) -> None:
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=f"localhost:{port}",
                               num_processes=processes, process_id=rank)
    assert len(jax.devices()) == processes and len(jax.local_devices()) == 1
    result = training.train(_fast(), seeds=4, key=3, progress=False)
    if rank == 0:
        with open(out, "wb") as file:
            pickle.dump(_host((result.state, result.curves, result.greedy)), file)
    jax.distributed.shutdown()


if __name__ == "__main__":
    if sys.argv[1] == "devices":
        on_two_devices(*sys.argv[2:5])
    else:
        in_process(int(sys.argv[2]), int(sys.argv[3]), sys.argv[4], sys.argv[5])
