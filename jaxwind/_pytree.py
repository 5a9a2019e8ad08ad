"""A frozen dataclass registered as a pytree, with static fields kept out of the leaves."""

from __future__ import annotations

import dataclasses

import jax


def static_field(default=dataclasses.MISSING, **kwargs):
    """A field that is part of the tree structure (hashable configuration), not a leaf."""
    return dataclasses.field(default=default, metadata={"static": True}, **kwargs)


def pytree_dataclass(cls):
    """Make ``cls`` a frozen dataclass whose non-static fields are pytree leaves."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    fields = dataclasses.fields(cls)
    data = [f.name for f in fields if not f.metadata.get("static", False)]
    meta = [f.name for f in fields if f.metadata.get("static", False)]
    return jax.tree_util.register_dataclass(cls, data_fields=data, meta_fields=meta)


def fingerprint(tree) -> tuple:
    """A hashable digest of a pytree's structure and leaf values (NumPy-convertible leaves), for
    caching set-up computations that depend only on the values."""
    import hashlib

    import numpy as np

    leaves, treedef = jax.tree_util.tree_flatten(tree)
    h = hashlib.sha256(str(treedef).encode())
    for leaf in leaves:
        a = np.ascontiguousarray(np.asarray(leaf, dtype=float))
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return (h.hexdigest(),)
