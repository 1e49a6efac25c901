"""Frozen dataclasses that are JAX pytrees: the parameter classes of fields, env and config."""

from __future__ import annotations

import dataclasses

import jax


def pytree_dataclass(cls):
    """Makes ``cls`` a frozen dataclass and a JAX pytree.

    Fields declared with ``dataclasses.field(metadata={"static": True})`` become static
    (part of the tree structure, hashed by ``jit``); all others are leaves.
    """
    return jax.tree_util.register_dataclass(dataclasses.dataclass(frozen=True)(cls))


def static(**kwargs):
    """A dataclass field that is static for JAX (a Python value, not a leaf)."""
    return dataclasses.field(metadata={"static": True}, **kwargs)
