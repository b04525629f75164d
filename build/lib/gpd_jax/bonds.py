"""The bond interface every operator and material is written against.

A *bond* joins a particle i to a neighbour j in its horizon. Bond quantities are arrays whose
first two axes are (particle, bond slot): shape (N, K, ...). An implementation says how to fetch
a neighbour's value for each bond, how to find the reverse bond (j, i), and how to reduce over a
particle's bonds; operators never look at the storage. Two implementations are planned: the
padded gather of :class:`gpd_jax.neighbours.NeighbourList` (any cloud) and a stencil over
shifted arrays for regular grids (every bond offset the same for every particle).
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float


class Bonds(eqx.Module):
    """Abstract bond system.

    Attributes:
        xi: reference bond vectors ξ = x_j − x_i, broadcastable to (N, K, d) [m].
        length: |ξ|, broadcastable to (N, K) [m]; empty slots hold a safe non-zero length.
        mask: True where the slot holds a real bond, broadcastable to (N, K).
    """

    xi: eqx.AbstractVar[Float[Array, "N K d"]]
    length: eqx.AbstractVar[Float[Array, "N K"]]
    mask: eqx.AbstractVar[Bool[Array, "N K"]]

    @abc.abstractmethod
    def neighbour(self, f: Array) -> Array:
        """Value of a point function at each bond's far end: (N, ...) -> (N, K, ...); 0 on empty slots."""

    @abc.abstractmethod
    def reverse(self, g: Array) -> Array:
        """Two-point function of the reverse bond: g_ij -> g_ji, (N, K, ...) -> (N, K, ...)."""

    def sum(self, g: Array) -> Array:
        """Σ_j over each particle's bonds of a bond quantity, (N, K, ...) -> (N, ...).

        Empty slots contribute exactly zero (a ``where``, not a product, so a NaN or inf there
        cannot leak into values or gradients).
        """
        m = jnp.reshape(self.mask, jnp.shape(self.mask) + (1,) * (g.ndim - 2))
        return jnp.sum(jnp.where(m, g, jnp.zeros((), g.dtype)), axis=1)

    def difference(self, f: Array) -> Array:
        """f_j − f_i on every bond (the peridynamic state of a point function)."""
        return self.neighbour(f) - f[:, None]
