"""Timing and memory measures shared by the benchmark scripts (run them as ``python benchmarks/<name>.py``)."""

from __future__ import annotations

import time

import numpy as np


def timed(f, *args, repeat=5):
    """(first call [s], compile included; median of ``repeat`` further calls [s]) of a JAX function."""
    import jax

    t0 = time.perf_counter()
    jax.block_until_ready(f(*args))
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(f(*args))
        times.append(time.perf_counter() - t0)
    return first, float(np.median(times))


def shard_bytes(tree) -> int:
    """Bytes on device 0 of the arrays of ``tree``: each array's shard there (or all of it)."""
    import jax

    total = 0
    for leaf in jax.tree.leaves(tree):
        if isinstance(leaf, jax.Array):
            mine = [s for s in leaf.addressable_shards if s.device == jax.devices()[0]]
            total += mine[0].data.nbytes if mine else 0
    return total
