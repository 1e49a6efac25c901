"""Frozen dataclasses that are JAX pytrees: the parameter classes of fields, env and config."""

from __future__ import annotations

import dataclasses

import jax


def pytree_dataclass(cls):
    """Makes ``cls`` a frozen dataclass and a JAX pytree.

    Fields declared with ``dataclasses.field(metadata={"static": True})`` become static
    (part of the tree structure, hashed by ``jit``); all others are leaves. Unflattening
    calls the constructor (and so ``__post_init__``) with the leaves and static values.

    The class is registered as a custom pytree node, not with
    ``jax.tree_util.register_dataclass``: in jax 0.10 the tree structures of two
    ``register_dataclass`` classes with as many leaves compare equal (``LinearFlow(k)`` and
    ``ShearFlow(k)``) while their hashes differ, so a ``jit`` cache could, on a hash
    collision, run the program compiled for one class on the other. It did: about one
    process in 25 flew the shear flow as the linear one. Custom nodes compare their types.
    """
    cls = dataclasses.dataclass(frozen=True)(cls)
    fields = dataclasses.fields(cls)
    leaves = tuple(field.name for field in fields if not field.metadata.get("static", False))
    statics = tuple(field.name for field in fields if field.metadata.get("static", False))
    keys = tuple(jax.tree_util.GetAttrKey(name) for name in leaves)

    def flatten(instance):
        return (tuple(getattr(instance, name) for name in leaves),
                tuple(getattr(instance, name) for name in statics))

    def flatten_with_keys(instance):
        children, aux = flatten(instance)
        return tuple(zip(keys, children, strict=True)), aux

    def unflatten(aux, children):
        return cls(**dict(zip(leaves, children, strict=True)),
                   **dict(zip(statics, aux, strict=True)))

    jax.tree_util.register_pytree_with_keys(cls, flatten_with_keys, unflatten, flatten)
    return cls


def static(**kwargs):
    """A dataclass field that is static for JAX (a Python value, not a leaf)."""
    return dataclasses.field(metadata={"static": True}, **kwargs)
