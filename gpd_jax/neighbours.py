"""Padded neighbour lists, built once on the host in the reference configuration."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int
from scipy.spatial import cKDTree

from ._checks import positive, positive_int
from ._fused_sum import fused_sum
from .bonds import Bonds
from .geometry import Particles


class NeighbourList(Bonds):
    """Padded gather over an (N, K) table of neighbour indices (any particle cloud).

    Attributes:
        index: neighbour j of bond slot (i, k), shape (N, K); empty slots hold the sentinel N.
        mask: ``index < N``.
        xi: bond vectors x_j − x_i, shape (N, K, d) [m]; empty slots hold (radius, 0, ...).
        length: |ξ|, shape (N, K) [m]; empty slots hold the search radius (never 0).
        reverse_index: slot of i in j's list, so that bond (j, i) is (index, reverse_index).
        radius: the search radius the list was built for [m] (horizon_max + margin).
        xi_components: the components of ``xi`` as d separate (N, K) arrays, or None:
            :meth:`projection_sum` reads them (slicing ξ[..., a] out of the (N, K, d) array in
            every call cost it ~3x in a prototype).
    """

    index: Int[Array, "N K"]
    mask: Bool[Array, "N K"]
    xi: Float[Array, "N K d"]
    length: Float[Array, "N K"]
    reverse_index: Int[Array, "N K"]
    radius: float = eqx.field(static=True)
    xi_components: tuple[Float[Array, "N K"], ...] | None = None

    @property
    def n(self) -> int:
        return self.index.shape[0]

    @property
    def capacity(self) -> int:
        return self.index.shape[1]

    @property
    def n_bonds(self) -> int:
        """Number of (directed) bonds i -> j."""
        return int(np.asarray(self.mask).sum())

    def neighbour(self, f):
        return jnp.take(f, self.index, axis=0, mode="fill", fill_value=0)

    def reverse(self, g):
        return g.at[self.index, self.reverse_index].get(mode="fill", fill_value=0)

    def projection_sum(self, u, v, c):
        # gathers of (N,) columns with a zero row for the sentinel, and (N, K) arrays only
        # (XLA:CPU gathers and reduces (N, K, d) arrays several times slower); the d sums in one pass
        d = u.shape[1]
        index = self.index
        pad = lambda f: jnp.concatenate([f, jnp.zeros((1,), f.dtype)])  # noqa: E731
        xi = self.xi_components or [self.xi[..., a] for a in range(d)]
        e = sum(xi[a] * (pad(u[:, a])[index] - u[:, a, None]) for a in range(d)) * jnp.where(self.mask, c, 0.0)
        e = e * pad(v)[index]
        return jnp.stack(fused_sum(e * xi[a] for a in range(d)), -1)


def build(
    particles: Particles,
    horizon_max: float,
    *,
    margin: float | None = None,
    capacity: int | None = None,
) -> NeighbourList:
    """Neighbour list of all pairs closer than ``horizon_max + margin`` (cKDTree, on the host).

    Args:
        particles: the reference cloud.
        horizon_max: the largest horizon δ [m] any later computation will use; smaller horizons
            are then ordinary float parameters (bonds beyond δ get zero weight).
        margin: extra search distance [m]; default spacing/2, the layer that partial-volume
            weights of bonds crossing the horizon need.
        capacity: number of slots K per particle; default the largest neighbourhood. Extra slots
            are empty; a capacity below the largest neighbourhood is an error.

    The list is symmetric (j ∈ H_i ⟺ i ∈ H_j). Raises ValueError for a horizon below the
    spacing or above the body's size, duplicate particles, and particles left without any
    neighbour (naming them).
    """
    positive("horizon_max", horizon_max)
    h = particles.spacing
    if horizon_max < h:
        raise ValueError(
            f"horizon_max must be >= the particle spacing {h} (m = δ/Δx >= 1, in practice >= 2); got {horizon_max}"
        )
    margin = 0.5 * h if margin is None else margin
    positive("margin", margin, allow_zero=True)
    x = np.asarray(particles.x, dtype=np.float64)
    n, d = x.shape
    size = float(np.max(x.max(0) - x.min(0))) + h
    if horizon_max > size:
        raise ValueError(f"horizon_max must not exceed the body's size {size:.6g} m; got {horizon_max}")
    radius = float(horizon_max + margin)

    pairs = cKDTree(x).query_pairs(radius, output_type="ndarray")
    rij = np.linalg.norm(x[pairs[:, 1]] - x[pairs[:, 0]], axis=1)
    if np.any(rij <= 1e-9 * h):
        a, b = pairs[np.argmax(rij <= 1e-9 * h)]
        raise ValueError(f"particles must be distinct: particles {a} and {b} share the position {x[a].tolist()}")

    i = np.concatenate([pairs[:, 0], pairs[:, 1]])
    j = np.concatenate([pairs[:, 1], pairs[:, 0]])
    order = np.lexsort((j, i))
    i, j = i[order], j[order]
    counts = np.bincount(i, minlength=n)
    lonely = np.flatnonzero(counts == 0)
    if lonely.size:
        shown = ", ".join(f"{p} at {x[p].tolist()}" for p in lonely[:5])
        raise ValueError(
            f"{lonely.size} particle(s) have no neighbour within horizon_max + margin = {radius:.6g} m "
            f"(e.g. {shown}); increase horizon_max or remove them"
        )
    k_max = int(counts.max())
    positive_int("capacity", capacity, allow_none=True)
    if capacity is None:
        capacity = k_max
    elif capacity < k_max:
        raise ValueError(f"capacity must be >= the largest neighbourhood ({k_max} bonds); got {capacity}")

    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    slot = np.arange(i.size) - start[i]
    key = i * n + j  # sorted ascending by construction
    back = slot[np.searchsorted(key, j * n + i)]

    index = np.full((n, capacity), n, dtype=np.int32)
    reverse = np.zeros((n, capacity), dtype=np.int32)
    xi = np.zeros((n, capacity, d))
    xi[..., 0] = radius
    index[i, slot] = j
    reverse[i, slot] = back
    xi[i, slot] = x[j] - x[i]
    dtype = particles.x.dtype
    return NeighbourList(
        index=jnp.asarray(index),
        mask=jnp.asarray(index < n),
        xi=jnp.asarray(xi, dtype),
        length=jnp.asarray(np.linalg.norm(xi, axis=-1), dtype),
        reverse_index=jnp.asarray(reverse),
        radius=radius,
        xi_components=tuple(jnp.asarray(xi[..., a], dtype) for a in range(xi.shape[-1])),
    )
