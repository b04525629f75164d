"""The bond interface every operator and material is written against.

A *bond* joins a particle i to a neighbour j in its horizon. Bond quantities are arrays whose
first two axes are the bond system's own: (particle, bond slot), shape (N, K, ...), for the
padded gather; (bond slot, grid node), (K, G, ...), for the grid stencil. Code that combines
them only through ``here``, ``neighbour``, ``reverse``, ``sum`` and broadcasting over trailing
axes runs on both. An implementation says how to fetch
a neighbour's value for each bond, how to find the reverse bond (j, i), and how to reduce over a
particle's bonds; operators never look at the storage. Two implementations exist: the
padded gather of :class:`gpd_jax.neighbours.NeighbourList` (any cloud) and the stencil over
shifted arrays of :class:`gpd_jax.stencil.GridStencil` for regular grids (every bond offset the
same for every particle; its particle axis is the grid's nodes, so point functions reach bonds
through :meth:`Bonds.here` rather than ``f[:, None]``).
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from ._fused_sum import slot_sum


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

    @property
    def unrolls(self) -> bool:
        """Whether :meth:`projection_sum` unrolls a loop over bond slots (the grid stencil)."""
        return False

    @property
    def n_points(self) -> int:
        """Number of particles N of the point functions the bonds act on."""
        return jnp.shape(self.mask)[0]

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
        return slot_sum(jnp.where(m, g, jnp.zeros((), g.dtype)))  # one pass over the bonds

    def here(self, f: Array) -> Array:
        """Value of a point function at each bond's near end, broadcastable against bond
        quantities: (N, ...) -> (N, 1, ...)."""
        return f[:, None]

    def pair_sum(self, fn, points, bond_data=()):
        """Σ_j fn(p_i, p_j, b_ij, ξ_ij, |ξ_ij|) over each particle's bonds, (N, ...).

        ``points`` is a pytree of point functions (N, ...), ``bond_data`` one of bond
        quantities; ``fn`` receives them at the bond's near end (:meth:`here`), at its far end
        (:meth:`neighbour`) and on the bond, with the bond vector and length, and must only
        combine them elementwise and over trailing axes. This is the fused form of
        ``sum(fn(here(p), neighbour(p), b, xi, length))``: the stencil evaluates it one bond
        slot at a time without forming any (N, K) array.
        """
        pi = jax.tree.map(self.here, points)
        pj = jax.tree.map(self.neighbour, points)
        return self.sum(fn(pi, pj, bond_data, self.xi, self.length))

    def projection_sum(self, u: Array, v: Array, c: Array) -> Array:
        """Σ_j c_ij v_j (ξ ⊗ ξ)(u_j − u_i), (N, d): the linear bond-based force sum (Eq. 84 with
        c_ij = c ω g / |ξ|³), for displacements u (N, d), a point weight v (N,) (the volume) and a
        bond coefficient c that is symmetric, c_ij = c_ji (the pairwise force's balance of
        momentum; the grid stencil reads it once per pair). Implementations may specialise it
        (the gather and the stencil do)."""

        def bond(pi, pj, c, xi, r):
            (ui, _), (uj, vj) = pi, pj
            e = sum(xi[..., a] * (uj - ui)[..., a] for a in range(xi.shape[-1]))  # written out: see pair_sum
            return (e * c * vj)[..., None] * xi

        return self.pair_sum(bond, (u, v), c)

    def difference(self, f: Array) -> Array:
        """f_j − f_i on every bond (the peridynamic state of a point function)."""
        return self.neighbour(f) - self.here(f)
