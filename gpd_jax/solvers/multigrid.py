"""Geometric multigrid preconditioner for static solves on a regular grid.

The nonlocal operator is spectrally equivalent, on smooth fields, to local elasticity; so is a
spring network between nearest and face-diagonal grid neighbours (unit axis springs, ½ on the
diagonals). One symmetric V-cycle of that network (damped Jacobi smoothing, aggregation of 2^d
nodes per coarse node, the same network rediscretised on every level) approximates its inverse
at the cost of a few local stencil sweeps, and preconditions Krylov solves of the nonlocal
operator with an iteration count that barely grows with the number of particles (Jacobi's grows
like 1/Δx). The V-cycle depends only on the grid's occupancy and on which components are
prescribed, never on material parameters, so it is the same under ``jax.grad`` or ``jax.vmap``
over E, ν or the horizon, and compiles into the solve (CPU or GPU).
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np

from ..stencil import GridStencil

#: Jacobi sweeps before and after each coarse correction, their damping, and the sweeps of the
#: coarsest level's solve
SWEEPS, DAMPING, COARSEST_SWEEPS = 3, 0.6, 60
#: coarsening stops when a level has at most this many nodes along its shortest axis
COARSEST = 4


def _springs(d: int):
    """Half of the spring offsets (the other half are their negatives) and their weights."""
    offsets = [o for o in itertools.product((-1, 0, 1), repeat=d) if o > (0,) * d and sum(map(abs, o)) <= 2]
    return [(o, np.asarray(o, float) / np.linalg.norm(o), 1.0 if sum(map(abs, o)) == 1 else 0.5) for o in offsets]


def _shift(a, o):
    """a[i + o] on the grid (spatial axes first), zero outside."""
    d = len(o)
    p = jnp.pad(a, [(1, 1)] * d + [(0, 0)] * (a.ndim - d))
    return p[tuple(slice(1 + k, 1 + k + n) for k, n in zip(o, a.shape[:d]))]


def _apply(u, occupied, free):
    """L u: the spring network's stiffness (−∂f/∂u) on free components, identity elsewhere."""
    d = occupied.ndim
    f = jnp.zeros_like(u)
    for o, n, w in _springs(d):
        bond = occupied & _shift(occupied, o)
        t = w * jnp.where(bond, (_shift(u, o) - u) @ n, 0.0)[..., None] * n  # on i from j = i + o
        f = f + t - _shift(t, tuple(-k for k in o))  # and its reaction on j
    return jnp.where(free, -f, u)


def _diagonal(occupied, free):
    d = occupied.ndim
    diag = jnp.zeros(occupied.shape + (d,))
    for o, n, w in _springs(d):
        bond = (occupied & _shift(occupied, o)).astype(diag.dtype)
        diag = diag + w * (bond + _shift(bond, tuple(-k for k in o)))[..., None] * n**2
    return jnp.where(free & (diag > 0), diag, 1.0)


def _blocks(a, d):
    """View a grid (padded to even sizes) as (n_1/2, 2, n_2/2, 2, ..., trailing)."""
    pad = [(0, n % 2) for n in a.shape[:d]] + [(0, 0)] * (a.ndim - d)
    a = jnp.pad(a, pad)
    shape = sum(((n // 2, 2) for n in a.shape[:d]), ()) + a.shape[d:]
    return a.reshape(shape), tuple(range(1, 2 * d, 2))


def _coarsen(occupied, free):
    d = occupied.ndim
    occ, axes = _blocks(occupied, d)
    fixed, _ = _blocks(occupied[..., None] & ~free, d)
    coarse = occ.any(axes)
    return coarse, coarse[..., None] & ~fixed.any(axes)


def _prolong(uc, shape):
    d = len(shape)
    for axis in range(d):
        uc = jnp.repeat(uc, 2, axis=axis)
    return uc[tuple(slice(0, n) for n in shape)]


class GridVCycle:
    """One symmetric V-cycle z = M r of the grid spring network, for point arrays (N, d)."""

    def __init__(self, bonds: GridStencil, fixed):
        d = len(bonds.shape)
        self.shape, self.d = bonds.shape, d
        self.node = bonds.grid_nodes()  # (N,) flat node of every particle in the unpadded grid
        size = int(np.prod(self.shape))
        occupied = jnp.zeros(size, bool).at[self.node].set(True).reshape(self.shape)
        free = jnp.zeros((size, d), bool).at[self.node].set(~fixed).reshape(self.shape + (d,))
        self.levels = [(occupied, free)]
        while min(self.levels[-1][0].shape) > COARSEST:
            self.levels.append(_coarsen(*self.levels[-1]))
        self.diagonals = [_diagonal(*level) for level in self.levels]

    def diagonal(self):
        """diag L on the particles (N, d): to scale M against the operator it preconditions."""
        return self.diagonals[0].reshape(-1, self.d)[self.node]

    def __call__(self, r):
        grid = jnp.zeros((int(np.prod(self.shape)), self.d), r.dtype).at[self.node].set(r).reshape(self.shape + (self.d,))
        return self._cycle(grid, 0).reshape(-1, self.d)[self.node]

    def _smooth(self, x, r, level, sweeps):
        occupied, free = self.levels[level]
        diag = self.diagonals[level].astype(r.dtype)

        def sweep(_, x):  # damped Jacobi
            return x + DAMPING * jnp.where(free, r - _apply(x, occupied, free), 0.0) / diag

        return jax.lax.fori_loop(0, sweeps, sweep, x)

    def _cycle(self, r, level):
        occupied, free = self.levels[level]
        r = jnp.where(free, r, 0.0)
        x = jnp.zeros_like(r)
        if level == len(self.levels) - 1:
            return self._smooth(x, r, level, COARSEST_SWEEPS)
        x = self._smooth(x, r, level, SWEEPS)
        residual, axes = _blocks(jnp.where(free, r - _apply(x, occupied, free), 0.0), self.d)
        coarse = self._cycle(residual.sum(axes), level + 1)  # forces add up over the aggregate
        x = x + jnp.where(free, _prolong(coarse, occupied.shape), 0.0)
        return self._smooth(x, r, level, SWEEPS)
