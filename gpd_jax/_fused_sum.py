"""Several sums over one axis in a single pass: ``fused_sum((g_1, ..., g_n), axis)``.

The bond sums of the padded gather (Σ_j over the K slots of an (N, K) bond quantity, one per
force or tensor component) are where its time goes. XLA:CPU (jaxlib 0.10) hands each
single-operand ``reduce`` of these programs to its YNN library, which does not take in the gather
or the select before it: the bond term is written out as an (N, K) array and read back once
per component. XLA compiles one variadic ``reduce`` of all the components itself, with the bond
term fused in, so the bonds are read once (``benchmarks/bond_sums.py`` times both; its table is
on the documentation's benchmark page).

``jax.lax.reduce`` with several operands differentiates into a tree of slices (a JVP many times
slower than the sum), so this is a primitive with the rules of the linear map it is:
the JVP is the same sum of the tangents, the transpose a broadcast, and ``vmap`` moves the
batch axis in front.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.extend.core import Primitive
from jax.interpreters import ad, batching, mlir

fused_sum_p = Primitive("fused_sum")
fused_sum_p.multiple_results = True


def fused_sum(gs, axis: int = 1) -> tuple:
    """``tuple(jnp.sum(g, axis) for g in gs)`` in one pass over the arrays (all of one shape)."""
    gs = tuple(gs)
    shapes = {jnp.shape(g) for g in gs}
    if len(shapes) != 1:
        raise ValueError(f"fused_sum: the arrays must share one shape; got {sorted(shapes)}")
    return tuple(fused_sum_p.bind(*gs, axis=axis % len(shapes.pop())))


def slot_sum(g):
    """Σ over axis 1 of g (N, K, ...) -> (N, ...), every trailing component in one
    :func:`fused_sum`; a single component as the sum of two half-width sums, since a reduce of one
    operand would go to YNN, unfused with the gather and select that produce it."""
    n, k = g.shape[:2]
    parts = jnp.reshape(g, (n, k, -1))
    comps = [parts[..., i] for i in range(parts.shape[-1])]
    if len(comps) > 1 or k < 2:
        return jnp.reshape(jnp.stack(fused_sum(comps), -1), g.shape[:1] + g.shape[2:])
    h = k // 2
    lo, hi = fused_sum((comps[0][:, :h], comps[0][:, h:2 * h]))
    total = lo + hi if k % 2 == 0 else lo + hi + comps[0][:, -1]
    return jnp.reshape(total, g.shape[:1] + g.shape[2:])


def _add(x, y):
    return tuple(a + b for a, b in zip(x, y))


def _reduce(*gs, axis):
    return jax.lax.reduce(gs, tuple(jnp.zeros((), g.dtype) for g in gs), _add, (axis,))


def _abstract_eval(*avals, axis):
    # ``update`` keeps the inputs' other types (under shard_map, the mesh axes they vary over);
    # the sharding loses the summed axis, as jnp.sum's does
    return [a.update(shape=a.shape[:axis] + a.shape[axis + 1:],
                     sharding=a.sharding.update(spec=jax.sharding.PartitionSpec(
                         *(s for i, s in enumerate(a.sharding.spec) if i != axis)))) for a in avals]


def _transpose(cts, *gs, axis):
    # the sum's adjoint: each cotangent broadcast back along the summed axis
    return [jnp.broadcast_to(jnp.expand_dims(ad.instantiate_zeros(ct), axis), g.aval.shape) for ct, g in zip(cts, gs)]


def _batch(args, dims, axis):
    size = next(a.shape[d] for a, d in zip(args, dims) if d is not None)
    args = [batching.bdim_at_front(a, d, size) for a, d in zip(args, dims)]
    return fused_sum_p.bind(*args, axis=axis + 1), [0] * len(args)


fused_sum_p.def_impl(_reduce)
fused_sum_p.def_abstract_eval(_abstract_eval)
mlir.register_lowering(fused_sum_p, mlir.lower_fun(_reduce, multiple_results=True))
ad.deflinear2(fused_sum_p, _transpose)
batching.primitive_batchers[fused_sum_p] = _batch
