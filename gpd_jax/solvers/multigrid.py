"""Geometric multigrid preconditioner for static solves on a regular grid.

The nonlocal operator is spectrally equivalent, on smooth fields, to local elasticity; so is a
spring network between nearest and face-diagonal grid neighbours (unit axis springs, ½ on the
diagonals, on the finest grid). One symmetric V-cycle of that network (damped Jacobi smoothing,
aggregation of 2^k nodes per coarse node along the k axes longer than one node, the network
rediscretised on every level, a dense solve on the coarsest) approximates its inverse at the cost
of a few local stencil sweeps, and preconditions Krylov solves of the nonlocal operator with an
iteration count that barely grows with the number of particles (Jacobi's grows like 1/Δx).

Each level's network is weighted by its nodes' fill, the fraction of fine nodes of the body in
each coarse node: a coarse node half outside the body (an odd number of layers aggregated in
pairs, a plate edge, the rim of a hole) carries half a node's stiffness, so a thin plate keeps its
thickness on every level (five layers aggregate into 2 + 2 + ½, not three full ones). The
displacement component along an axis that has shrunk to one node has no springs and gets no
coarse correction there.

The V-cycle depends only on the grid's occupancy and on which components are prescribed, never
on material parameters, so it is the same under ``jax.grad`` or ``jax.vmap`` over E, ν or the
horizon, and compiles into the solve (CPU or GPU).

Grid fields are stored component first, (d, n_1, ..., n_d): each sweep is then one fused pass
over contiguous planes (XLA:CPU vectorises a trailing axis of length d poorly). The V-cycle
runs in float32 in float64 solves too.
"""

from __future__ import annotations

import itertools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..stencil import GridStencil

#: Jacobi sweeps before and after each coarse correction, and their damping
SWEEPS, DAMPING = 4, 0.6
#: coarsening stops at the first level with at most this many components (d × nodes), which is
#: solved exactly (a dense pseudo-inverse of its network, built once per solve)
COARSEST = 64


def _springs(d: int, h: tuple[float, ...] | None = None):
    """Every spring offset o (both signs), its unit vector n and its weight w on a grid of
    spacing h (per axis, in units of the finest spacing; default 1): n = o∘h / |o∘h| and
    w = Π h / |o∘h|², a spring network that models the same continuum on every level (1 on the
    axes and ½ on the face diagonals at h = 1; 2 and 1 on a 3-D grid coarsened once, the
    2^(k−2) of a network of spacing 2 in k dimensions)."""
    h = (1.0,) * d if h is None else h
    volume = float(np.prod(h))
    springs = []
    for o in itertools.product((-1, 0, 1), repeat=d):
        if 0 < sum(map(abs, o)) <= 2:
            v = np.asarray(o, float) * np.asarray(h, float)
            length2 = float(v @ v)
            # Python floats (weakly typed): a float32 field stays float32
            springs.append((o, tuple(float(a) for a in v / length2**0.5), volume / length2))
    return springs


def _halo(a, d):
    """a padded by one zero node on its last d (spatial) axes."""
    return jnp.pad(a, [(0, 0)] * (a.ndim - d) + [(1, 1)] * d)


def _read(padded, o):
    """a[..., i + o] from ``_halo(a)``: the node across offset o, zero outside the grid."""
    d = len(o)
    return padded[(...,) + tuple(slice(1 + k, n - 1 + k) for k, n in zip(o, padded.shape[-d:]))]


def _bond(fill, across):
    """A spring's share between two nodes of fills ``fill`` and ``across``: their mean where
    both are occupied, 0 otherwise."""
    return jnp.where((fill > 0) & (across > 0), 0.5 * (fill + across), 0.0)


def _apply(u, fill, free, h=None):
    """L u for u of shape (d, *grid): the spring network's stiffness (−∂f/∂u) on free
    components, identity elsewhere. ``fill``: each node's fill in [0, 1] (or occupancy, bool);
    ``h``: the grid spacing (:func:`_springs`). Every spring i–j = i + o is summed from both
    ends."""
    d = fill.ndim
    fill = fill.astype(u.dtype)
    up, fp = _halo(u, d), _halo(fill, d)
    f = [0.0] * d
    for o, n, w in _springs(d, h):
        du = _read(up, o) - u
        stretch = sum(n[a] * du[a] for a in range(d) if n[a])
        t = w * _bond(fill, _read(fp, o)) * stretch
        f = [f[a] + n[a] * t if n[a] else f[a] for a in range(d)]
    return jnp.where(free, -jnp.stack(f), u)


def _diagonal(fill, free, h=None):
    d = fill.ndim
    fill = fill.astype(jnp.float32) if fill.dtype == bool else fill
    fp = _halo(fill, d)
    diag = [0.0] * d
    for o, n, w in _springs(d, h):
        bond = _bond(fill, _read(fp, o))
        diag = [diag[a] + w * n[a] ** 2 * bond for a in range(d)]
    diag = jnp.stack(diag)
    return jnp.where(free & (diag > 0), diag, 1.0)


def _coarsened(shape) -> tuple[int, ...]:
    """The axes that coarsening halves: those longer than one node."""
    return tuple(a for a, n in enumerate(shape) if n > 1)


def _blocks(a, axes, d, reduce):
    """Reduce the blocks of 2 nodes along each of ``axes`` (of a's last d, spatial, axes; odd
    sizes padded with zeros)."""
    lead = a.ndim - d
    a = jnp.pad(a, [(0, 0)] * lead + [(0, n % 2 if i in axes else 0) for i, n in enumerate(a.shape[lead:])])
    shape, pairs = list(a.shape[:lead]), []
    for i, n in enumerate(a.shape[lead:]):
        shape += [n // 2, 2] if i in axes else [n]
        if i in axes:
            pairs.append(len(shape) - 1)
    return reduce(a.reshape(shape), axis=tuple(pairs))


def _coarsen(fill, free, h):
    """The next level's (fill, free, spacing): the fill is the mean of the fine fills of each
    coarse node (empty padding counted), a component is free where no fine node is held."""
    d = fill.ndim
    axes = _coarsened(fill.shape)
    coarse = _blocks(fill, axes, d, jnp.mean)
    held = _blocks((fill > 0) & ~free, axes, d, jnp.any)
    along = jnp.asarray([n > 1 for n in coarse.shape]).reshape((d,) + (1,) * d)
    return coarse, (coarse > 0) & ~held & along, tuple(2 * s if a in axes else s for a, s in enumerate(h))


def _prolong(uc, shape):
    """The coarse field on the fine grid of ``shape``: each coarse node's value on its block."""
    d = len(shape)
    for a in _coarsened(shape):
        uc = jnp.repeat(uc, 2, axis=uc.ndim - d + a)
    return uc[(...,) + tuple(slice(0, n) for n in shape)]


def _dense_inverse(fill, free, h=None):
    """Pseudo-inverse of the network restricted to the free components (identity elsewhere), as a
    symmetric matrix on the flattened (d, *grid) field."""
    shape = free.shape
    size = int(np.prod(shape))

    def column(e):
        e = jnp.where(free, e.reshape(shape), 0.0)
        return jnp.where(free, _apply(e, fill, free, h), 0.0).ravel()

    L = jax.vmap(column)(jnp.eye(size))
    inverse = jnp.linalg.pinv(L, hermitian=True)
    return 0.5 * (inverse + inverse.T)


class GridVCycle(eqx.Module):
    """One symmetric V-cycle z = M r of the grid spring network, for point arrays (N, d).

    A pytree (the levels' fills, free components, diagonals and coarsest inverse are its array
    leaves; the grid's shape and the levels' spacings are static), so that :func:`vcycle`
    traces and lowers the V-cycle once however many times a Krylov iteration applies it."""

    shape: tuple[int, ...] = eqx.field(static=True)
    d: int = eqx.field(static=True)
    spacings: tuple[tuple[float, ...], ...] = eqx.field(static=True)
    node: jax.Array
    levels: list
    diagonals: list
    coarsest: jax.Array

    def __init__(self, bonds: GridStencil, fixed):
        d = len(bonds.shape)
        self.shape, self.d = bonds.shape, d
        self.node = bonds.grid_nodes()  # (N,) flat node of every particle in the unpadded grid
        size = int(np.prod(self.shape))
        fill = jnp.zeros(size, jnp.float32).at[self.node].set(1.0, mode="drop").reshape(self.shape)
        free = jnp.zeros((d, size), bool).at[:, self.node].set(~fixed.T, mode="drop").reshape((d,) + self.shape)
        levels, spacings = [(fill, free)], [(1.0,) * d]
        while d * levels[-1][0].size > COARSEST:
            *level, h = _coarsen(*levels[-1], spacings[-1])
            levels.append(tuple(level))
            spacings.append(h)
        self.levels, self.spacings = levels, tuple(spacings)
        # stored in the V-cycle's float32 once, not cast on every call
        self.diagonals = [_diagonal(*level, h) for level, h in zip(levels[:-1], spacings)]
        self.coarsest = _dense_inverse(*levels[-1], spacings[-1]).astype(jnp.float32)

    def diagonal(self):
        """diag L on the particles (N, d): to scale M against the operator it preconditions."""
        return self.diagonals[0].reshape(self.d, -1).at[:, self.node].get(mode="fill", fill_value=1.0).T

    def __call__(self, r):
        # in float32 whatever r's dtype: a preconditioner only approximates the inverse, and the
        # Krylov method measures the true residual (float64 plate solves keep their iteration
        # counts, and each V-cycle moves half the bytes)
        size = int(np.prod(self.shape))
        r32 = r.astype(jnp.float32).T
        grid = jnp.zeros((self.d, size), jnp.float32).at[:, self.node].set(r32, mode="drop").reshape((self.d,) + self.shape)
        return self._cycle(grid, 0).reshape(self.d, -1).at[:, self.node].get(mode="fill", fill_value=0.0).T.astype(r.dtype)

    def _smooth(self, x, r, level):
        fill, free = self.levels[level]
        h, diag = self.spacings[level], self.diagonals[level]

        def sweep(_, x):  # damped Jacobi
            return x + DAMPING * jnp.where(free, r - _apply(x, fill, free, h), 0.0) / diag

        return jax.lax.fori_loop(0, SWEEPS, sweep, x)

    def _cycle(self, r, level):
        fill, free = self.levels[level]
        r = jnp.where(free, r, 0.0)
        if level == len(self.levels) - 1:
            return (self.coarsest @ r.ravel()).reshape(r.shape)
        x = self._smooth(jnp.zeros_like(r), r, level)
        residual = jnp.where(free, r - _apply(x, fill, free, self.spacings[level]), 0.0)
        coarse = self._cycle(_blocks(residual, _coarsened(fill.shape), self.d, jnp.sum), level + 1)  # forces add up
        x = x + jnp.where(free, _prolong(coarse, fill.shape), 0.0)
        return self._smooth(x, r, level)


@eqx.filter_jit
def vcycle(cycle: GridVCycle, r):
    """``cycle(r)`` as a compiled function of its own (traced and lowered once per solve)."""
    return cycle(r)
