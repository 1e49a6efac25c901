"""The seed axis spread over devices with ``jax.sharding``.

Seeds never talk to each other except to agree on a loop's trip count, so a run of many seeds
is data parallel: ``train(cfg, seeds=N)`` lays its seeds over a one-axis ``Mesh`` of the
devices (``jax.devices()`` by default: every GPU or TPU, and on several hosts after
``jax.distributed.initialize()`` every host's devices) and XLA partitions the one compiled
program along that axis. Each device holds and updates only its own seeds' tables.

The mesh takes the largest number of the given devices that divides the number of seeds
(choose ``seeds`` as a multiple of the device count to use them all). With one device
everything here is the identity.
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence

import jax
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

SEED_AXIS = "seed"


def seed_mesh(seeds: int, devices: Sequence[jax.Device] | None = None) -> Mesh:
    """A one-axis mesh named ``"seed"`` over the devices that share ``seeds`` evenly.

    Args:
        seeds: the number of seeds to spread.
        devices: the devices to use (default: ``jax.devices()``, all processes' devices).

    Returns:
        A ``Mesh`` over the first d devices, d the largest divisor of ``seeds`` that is at
        most ``len(devices)``.

    Raises:
        ValueError: no devices, or ``seeds`` not a positive integer.
    """
    if isinstance(seeds, bool) or not isinstance(seeds, numbers.Integral) or seeds < 1:
        raise ValueError(f"seeds must be an integer >= 1, got {seeds!r}")
    devices = list(jax.devices() if devices is None else devices)
    if not devices:
        raise ValueError("devices must name at least one device")
    if not all(isinstance(d, jax.Device) for d in devices):
        raise TypeError(f"devices must be jax.Device objects, got {devices!r}")
    used = max(d for d in range(1, len(devices) + 1) if seeds % d == 0)
    return Mesh(np.asarray(devices[:used]), (SEED_AXIS,))


def _seed_spec(seed_axis: int) -> PartitionSpec:
    return PartitionSpec(*(None,) * seed_axis, SEED_AXIS)


def _spec(x, seed_axis: int) -> PartitionSpec:
    return PartitionSpec() if np.ndim(x) <= seed_axis else _seed_spec(seed_axis)


def constrain(tree, mesh: Mesh, seed_axis: int = 0):
    """Inside ``jit``: lays every leaf with a seed axis over ``mesh`` (others replicated).

    Args:
        tree: a pytree of arrays whose axis ``seed_axis`` runs over seeds.
        mesh: from ``seed_mesh``.
        seed_axis: the position of the seed axis (1 under a sweep's value axis).

    Returns:
        The same tree, with sharding constraints.
    """
    return jax.tree.map(lambda x: jax.lax.with_sharding_constraint(
        x, NamedSharding(mesh, _spec(x, seed_axis))), tree)


def per_device(fn, mesh: Mesh, keys, *replicated, seed_axis: int = 0):
    """``fn(local_keys, *replicated)`` on every device of ``mesh``, for its own seeds.

    Args:
        fn: maps a device's share of ``keys`` (and the ``replicated`` arguments) to a pytree
            whose axis ``seed_axis`` runs over those seeds.
        mesh: from ``seed_mesh``.
        keys: one entry per seed (leading axis).
        *replicated: arguments every device sees whole.
        seed_axis: the position of the seed axis in ``fn``'s outputs.

    Returns:
        ``fn``'s outputs over all seeds, sharded along the seed axis.
    """
    in_specs = (_seed_spec(0),) + (PartitionSpec(),) * len(replicated)
    return jax.shard_map(fn, mesh=mesh, in_specs=in_specs,
                         out_specs=_seed_spec(seed_axis))(keys, *replicated)


def is_key(x) -> bool:
    """Whether ``x`` is a typed PRNG key array (moved between hosts as its raw data)."""
    return isinstance(x, jax.Array) and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def distribute(tree, mesh: Mesh, seed_axis: int = 0):
    """Places host or single-device values over ``mesh`` (the same values on every process).

    Args:
        tree: a pytree of arrays (NumPy or JAX, PRNG keys included), identical on every
            process.
        mesh: from ``seed_mesh``.
        seed_axis: the position of the seed axis.

    Returns:
        The tree as global ``jax.Array``s sharded along the seed axis.
    """
    def place(x):
        if not isinstance(x, np.ndarray | jax.Array):
            return x
        if is_key(x):
            return jax.random.wrap_key_data(place(jax.random.key_data(x)),
                                            impl=jax.random.key_impl(x))
        host = np.asarray(x)
        sharding = NamedSharding(mesh, _spec(host, seed_axis))
        return jax.make_array_from_callback(host.shape, sharding, lambda index: host[index])

    return jax.tree.map(place, gather(tree), is_leaf=is_key)


def gather(tree):
    """Copies every leaf that spans other processes' devices to every process.

    On one host (every array fully addressable) this returns ``tree`` unchanged.

    Args:
        tree: a pytree of arrays.

    Returns:
        The tree with each non-addressable ``jax.Array`` replaced by a local one.
    """
    def local(x):
        if not isinstance(x, jax.Array) or x.is_fully_addressable:
            return x
        if is_key(x):
            return jax.random.wrap_key_data(local(jax.random.key_data(x)),
                                            impl=jax.random.key_impl(x))
        return jax.numpy.asarray(multihost_utils.process_allgather(x, tiled=True))

    return jax.tree.map(local, tree, is_leaf=is_key)


__all__ = ["SEED_AXIS", "constrain", "distribute", "gather", "is_key", "per_device", "seed_mesh"]
