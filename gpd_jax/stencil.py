"""Bond sums on a regular grid as a fixed stencil over shifted arrays.

When every particle sits at a node of a regular grid of spacing Δx (holes, notches and the
outside of a curved boundary are simply unoccupied nodes), every particle has the same set of
bond offsets o_k (integer vectors with |o_k| Δx <= horizon_max + margin). A neighbour's value is
then a *static slice* of the point function laid out on the grid, shifted by o_k; no index table
is gathered per bond. Bond quantities live on the grid's nodes, offset-major: shape (K, G, ...)
with K the number of offsets and G the number of nodes of the grid's bounding box (occupied or
not), so that every bond slot is one contiguous grid array and the sum over bonds is an
accumulation of K arrays (XLA fuses it; the node-major (G, K) layout ran several times slower
on CPU). ``mask`` says which (offset, node) pairs join two particles. Code written against
:class:`~gpd_jax.bonds.Bonds` (``here``, ``neighbour``, ``sum``) never sees the axis order. Point functions keep the particle
layout (N, ...): they are laid onto the grid by one gather of G rows and read back by one of N.

:func:`build_bonds` picks this path for particles on a grid (``path="auto"``) and the padded
gather of :class:`~gpd_jax.neighbours.NeighbourList` for any other cloud; either can be forced.
Both give the same forces to rounding.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from . import neighbours
from ._checks import choice, positive
from .bonds import Bonds
from .geometry import Particles

PATHS = ("auto", "stencil", "gather")

#: bond slots per step of the stencil's loops over slots (compile time against loop overhead)
UNROLL = 4

#: bond slots per step of :meth:`GridStencil.projection_sum`'s loop over the slots (the fastest
#: of 4, 8 and 16 on 3-D grids of 10⁵ nodes, K = 122 and 178, and on 2-D grids of 10⁵ nodes)
ROLLED_UNROLL = 8

#: the most bond slots for which :attr:`GridStencil.unrolls` holds: the static solve applies the
#: force itself as its operator and, on grids of ``HALF_MIN_NODES``, :meth:`GridStencil.projection_sum`
#: unrolls into static slices (2-D horizons up to m ≈ 4.4; 3-D's K = 178 at m = 3 would compile
#: 178 copies of the bond term)
STATIC_SLOTS = 64
#: ... and the fewest grid nodes (below, the faster compile matters more than the run)
STATIC_MIN_NODES = 5000

#: the fewest grid nodes for which :meth:`GridStencil.projection_sum` runs the unrolled half
#: stencil (three times the bond terms to compile; it pays where the (K, G) coefficients stream
#: from memory, as on 2-D grids of 10⁶ nodes; on smaller grids the loop over the slots is faster)
HALF_MIN_NODES = 200_000

#: the smallest size [bytes] of the (K, G) bond coefficients for which the loop over the slots of
#: :meth:`GridStencil.projection_sum` runs as a half stencil (each undirected bond's coefficient
#: read once, twice the bond terms per step). Off by default (2**62): on the 2-core CPU host the
#: loop over every slot runs faster in wall time even on 3-D grids of 10⁵ nodes, where the
#: coefficients stream from memory; set it lower where memory bandwidth limits the bond sum
ROLLED_HALF_MIN_BYTES = 2**62

#: the smallest fraction of occupied grid nodes for which ``path="auto"`` takes the stencil
MIN_FILL = 0.25


class GridStencil(Bonds):
    """Bonds of particles on a regular grid, evaluated as shifted slices.

    Attributes:
        offsets: the K bond offsets o_k in grid steps (static), ordered as in ``xi``.
        shape: the grid's node counts per direction (static); G = prod(shape).
        reach: padding of the grid in nodes, max_k |o_k|_inf (static).
        reverse_slot: slot of −o_k for every k (static).
        radius: the search radius horizon_max + margin [m] (static).
        cell: node of every particle, (N,) (see the layout note below).
        particle_of_node: particle at every node of the padded grid, flat, (prod(shape + 2 reach),);
            N marks an unoccupied node.
        xi: o_k Δx, shape (K, 1, d) [m].
        length: |o_k| Δx, shape (K, 1) [m].
        mask: (K, G) True where both the node and the node + o_k hold a particle.
    """

    cell: Int[Array, " N"]
    particle_of_node: Int[Array, " Gp"]
    xi: Float[Array, "K 1 d"]
    length: Float[Array, "K 1"]
    mask: Bool[Array, "K G"]
    offsets: tuple[tuple[int, ...], ...] = eqx.field(static=True)
    shape: tuple[int, ...] = eqx.field(static=True)
    reach: int = eqx.field(static=True)
    reverse_slot: tuple[int, ...] = eqx.field(static=True)
    radius: float = eqx.field(static=True)

    @property
    def n(self) -> int:
        return self.cell.shape[0]

    @property
    def n_points(self) -> int:
        return self.cell.shape[0]

    @property
    def capacity(self) -> int:
        return len(self.offsets)

    @property
    def n_bonds(self) -> int:
        """Number of (directed) bonds i -> j."""
        return int(np.asarray(self.mask).sum())

    @property
    def unrolls(self) -> bool:
        """Whether the K bond slots are few enough to unroll (``STATIC_SLOTS``, on at least
        ``STATIC_MIN_NODES`` nodes): :meth:`projection_sum` then unrolls its loop over them where it
        also :attr:`halves`, and the static solve applies the force itself as its operator."""
        return len(self.offsets) <= STATIC_SLOTS and self.nodes >= STATIC_MIN_NODES

    # --- layout ------------------------------------------------------------------------------
    # Nodes are numbered by their flat (C-order) index in the grid padded by ``reach`` on every
    # side, counted from the first interior node: node n has padded index ``base + n``, so the
    # neighbour across offset o_k is node n + step_k, a *contiguous* slice for every k.

    @property
    def _strides(self) -> tuple[int, ...]:
        padded = [s + 2 * self.reach for s in self.shape]
        return tuple(int(np.prod(padded[i + 1:])) for i in range(len(padded)))

    @property
    def _base(self) -> int:
        return self.reach * sum(self._strides)

    @property
    def nodes(self) -> int:
        """Number of nodes G in the bond arrays' node axis."""
        return int(np.shape(self.mask)[1])

    def grid_nodes(self):
        """Flat (C-order) index of every particle's node in the unpadded grid of ``shape``, (N,);
        prod(shape), one past the last, for a particle on a node outside the grid (the padding
        particles of :func:`gpd_jax._xla_partition.partition`), which a scatter then drops."""
        padded = tuple(n + 2 * self.reach for n in self.shape)
        coords = [c - self.reach for c in jnp.unravel_index(self._base + self.cell, padded)]
        inside = self._base + self.cell < int(np.prod(padded))
        for c, n in zip(coords, self.shape):
            inside = inside & (c >= 0) & (c < n)
        flat = jnp.ravel_multi_index(tuple(coords), self.shape, mode="clip")
        return jnp.where(inside, flat, int(np.prod(self.shape)))

    def _padded(self, f):
        """Point function (N, ...) on the flat padded grid (G_p, ...); 0 on unoccupied nodes."""
        return jnp.take(f, self.particle_of_node, axis=0, mode="fill", fill_value=0)

    def _at(self, padded, step, lo=0, hi=None):
        """``padded`` read at node n + step for the nodes lo <= n < hi (default all)."""
        start = self._base + step
        return padded[start + lo : start + (self.nodes if hi is None else hi)]

    def here(self, f):
        return self._at(self._padded(f), 0)[None]

    def _slots(self, padded, fn=lambda k, x: x):
        """(K, G, ...) array of ``fn(k, padded read at node + step_k)``, filled slot by slot
        (a loop of contiguous copies; XLA:CPU's concatenate of K slices is much slower)."""
        n, k_slots = self.nodes, len(self.offsets)
        steps = jnp.asarray(self.steps, jnp.int32) + self._base
        proto = jax.eval_shape(lambda: fn(0, padded[:n]))
        out = jnp.zeros((k_slots,) + proto.shape, proto.dtype)

        def body(k, out):
            return out.at[k].set(fn(k, jax.lax.dynamic_slice_in_dim(padded, steps[k], n, 0)))

        out = jax.lax.fori_loop(0, k_slots, body, out)
        return jnp.where(_expand(self.mask, out.ndim), out, jnp.zeros((), out.dtype))

    def neighbour(self, f):
        return self._slots(self._padded(f))

    def difference(self, f):
        p = self._padded(f)
        centre = self._at(p, 0)
        return self._slots(p, lambda k, x: x - centre)

    def reverse(self, g):
        g = jnp.broadcast_to(g, jnp.broadcast_shapes(jnp.shape(g), jnp.shape(self.mask) + (1,) * (g.ndim - 2)))
        # g_ji for the bond (i, j = i + o_k) is slot −o_k of node j: node-pad every slot by the
        # largest step so that node n + step_k is always a valid read
        reach = max(abs(s) for s in self.steps)
        n = self.nodes
        pad = [(0, 0), (reach, reach)] + [(0, 0)] * (g.ndim - 2)
        padded = jnp.pad(g[jnp.asarray(self.reverse_slot)], pad)
        steps = jnp.asarray(self.steps, jnp.int32) + reach
        out = jnp.zeros_like(g)

        def body(k, out):
            return out.at[k].set(jax.lax.dynamic_slice_in_dim(padded[k], steps[k], n, 0))

        out = jax.lax.fori_loop(0, len(self.offsets), body, out)
        return jnp.where(_expand(self.mask, out.ndim), out, jnp.zeros((), out.dtype))

    def sum(self, g):
        # an accumulation over the K slots (XLA:CPU's reduce over the major axis is far slower)
        g = jnp.broadcast_to(g, jnp.broadcast_shapes(jnp.shape(g), jnp.shape(self.mask) + (1,) * (g.ndim - 2)))
        zero = jnp.zeros((), g.dtype)

        def body(k, acc):
            return acc + jnp.where(_expand(self.mask[k], g.ndim - 1), g[k], zero)

        return self._at_particles(
            lambda g: jax.lax.fori_loop(0, len(self.offsets), body, jnp.zeros(g.shape[1:], g.dtype), unroll=UNROLL), g)

    def pair_sum(self, fn, points, bond_data=()):
        padded = jax.tree.map(self._padded, points)
        pi = jax.tree.map(lambda p: self._at(p, 0), padded)
        steps = jnp.asarray(self.steps, jnp.int32) + self._base
        n = self.nodes
        bond_data = jax.tree.map(lambda b: jnp.broadcast_to(b, (len(self.offsets),) + jnp.shape(b)[1:]), bond_data)

        def term(k, read):
            t = fn(pi, jax.tree.map(read, padded), jax.tree.map(lambda b: b[k], bond_data), self.xi[k], self.length[k])
            return jnp.where(_expand(self.mask[k], t.ndim), t, jnp.zeros((), t.dtype))

        def body(k, acc):
            return acc + term(k, lambda p: jax.lax.dynamic_slice_in_dim(p, steps[k], n, 0))

        shape = jax.eval_shape(lambda: term(0, lambda p: p[:n]))
        return self._at_particles(
            lambda: jax.lax.fori_loop(0, len(self.offsets), body, jnp.zeros(shape.shape, shape.dtype), unroll=UNROLL))

    def projection_sum(self, u, v, c):
        # A loop over the slots (:meth:`_rolled_projection`), except on large grids with few
        # slots (:attr:`unrolls` and :attr:`halves`): there one static slice per slot in a
        # Python loop, on component planes, skipping the zero components of each offset, as a
        # half stencil. c is symmetric (c_ij = c_ji), so away from the first and last
        # ``max(steps)`` nodes each pair ±o_k reads one coefficient array, c_k at n for the
        # bond n -> n + o_k and c_k at n − o_k for the bond n -> n − o_k: the (K, G) stream of
        # coefficients, which then comes from memory, halves. Missing neighbours are masked by
        # the occupancy of the far node, a shifted read like the points'; an unoccupied centre
        # node is dropped by the final take.
        c = jnp.broadcast_to(c, (len(self.offsets),) + jnp.shape(c)[1:])
        if not (self.unrolls and self.halves):
            if self.rolled_halves(c):
                return self._at_particles(lambda *a: self._rolled_half_projection(*a), u, v, c)
            return self._at_particles(lambda *a: self._rolled_projection(*a), u, v, c)  # a bound method would be hashed
        d, nodes, reach = u.shape[-1], self.nodes, max(self.steps)

        def total(u, v, c):
            plane, volume, occupied = self._planes(u, v)

            def segment(lo, hi, half):  # the force on nodes lo <= n < hi, component planes
                at = lambda p, step: self._at(p, step, lo, hi)  # noqa: E731
                coef = lambda k, step: c[k] if c.shape[1] == 1 else c[k, lo - step : hi - step]  # noqa: E731
                centre = [at(p, 0) for p in plane]
                force = [jnp.zeros(hi - lo, u.dtype) for _ in range(d)]
                for k in self.half_slots if half else range(len(self.offsets)):
                    step, xi = self.steps[k], self.xi[k, 0]
                    axes = [a for a in range(d) if self.offsets[k][a]]
                    ahead = sum(xi[a] * (at(plane[a], step) - centre[a]) for a in axes)
                    t = jnp.where(at(occupied, step), ahead * coef(k, 0) * at(volume, step), 0.0)
                    if half:
                        behind = sum(xi[a] * (centre[a] - at(plane[a], -step)) for a in axes)
                        t = t - jnp.where(at(occupied, -step), behind * coef(k, step) * at(volume, -step), 0.0)
                    for a in axes:
                        force[a] = force[a] + t * xi[a]
                return jnp.stack(force)

            # the first max(steps) nodes have no c_k at n − o_k: every slot there, and at the
            # last as many too (three segments: a two-segment split runs slower on XLA:CPU)
            return jnp.concatenate(
                [segment(0, reach, False), segment(reach, nodes - reach, True), segment(nodes - reach, nodes, False)], axis=1)

        return self._at_particles(total, u, v, c, node_axis=-1)

    def _planes(self, u, v):
        """The padded component planes of u, the padded weight v and the occupancy of
        projection_sum's two loops."""
        return [self._padded(u[:, a]) for a in range(u.shape[-1])], self._padded(v), self.particle_of_node < self.n

    def _rolled_projection(self, u, v, c):
        """The node field (G, d) of :meth:`projection_sum` as a loop over the slots (dynamic
        slices of the component planes (G,) of u), ``ROLLED_UNROLL`` slots per step, summed
        into one (G, d) array: XLA:CPU fuses each step into one pass that reads c once and
        computes every bond term once for all d components (d separate (G,) sums would compile
        to d passes, each recomputing the bond terms and reading c again)."""
        d, n = u.shape[-1], self.nodes
        plane, volume, occupied = self._planes(u, v)
        centre = [self._at(p, 0) for p in plane]
        steps = jnp.asarray(self.steps, jnp.int32) + self._base
        xi = self.xi[:, 0]

        def body(k, force):
            at = lambda p: jax.lax.dynamic_slice_in_dim(p, steps[k], n, 0)  # noqa: E731
            t = jnp.where(at(occupied), sum(xi[k, a] * (at(plane[a]) - centre[a]) for a in range(d)) * c[k] * at(volume), 0.0)
            return force + t[:, None] * xi[k]

        return jax.lax.fori_loop(0, len(self.offsets), body, jnp.zeros((n, d), u.dtype), unroll=ROLLED_UNROLL)

    def _rolled_half_projection(self, u, v, c):
        """:meth:`_rolled_projection` over the half slots (:attr:`half_slots`, one of each ±o_k):
        each step computes the bond n -> n + o_k with c_k at n and the bond n -> n − o_k with
        c_k at n − o_k (c is symmetric, so c_{−k} at n is c_k at n − o_k), so that every
        undirected bond's coefficient streams from memory once; the second read is
        ``max(steps)`` nodes behind the first and comes from cache. Below node ``step_k`` the
        read n − o_k falls before the node axis: it is taken from the flat (K G,) coefficients,
        where it lands in the previous slot's row, and masked out, since every node before the
        first grid node is padding (unoccupied). The half slots are the last K/2 (the offsets
        are sorted lexicographically, and a flat step is positive exactly for the
        lexicographically positive offsets)."""
        d, n = u.shape[-1], self.nodes
        plane, volume, occupied = self._planes(u, v)
        centre = [self._at(p, 0) for p in plane]
        half = self.half_slots
        first = half[0]
        steps = jnp.asarray([self.steps[k] for k in half], jnp.int32)
        xi = self.xi[:, 0]
        flat, width = jnp.reshape(c, (-1,)), c.shape[1]

        def body(i, force):
            # xi[k, a] indexed in one step: XLA:CPU runs a slice of a dynamic slice xi[k][a] slower
            k, step = i + first, steps[i]
            ahead = lambda p: jax.lax.dynamic_slice_in_dim(p, self._base + step, n, 0)  # noqa: E731
            behind = lambda p: jax.lax.dynamic_slice_in_dim(p, self._base - step, n, 0)  # noqa: E731
            c_ahead = jax.lax.dynamic_slice_in_dim(flat, k * width, n, 0)
            c_behind = jax.lax.dynamic_slice_in_dim(flat, k * width - step, n, 0)
            t = jnp.where(ahead(occupied),
                          sum(xi[k, a] * (ahead(plane[a]) - centre[a]) for a in range(d)) * c_ahead * ahead(volume), 0.0)
            t = t - jnp.where(behind(occupied),
                              sum(xi[k, a] * (centre[a] - behind(plane[a])) for a in range(d)) * c_behind * behind(volume), 0.0)
            return force + t[:, None] * xi[k]

        return jax.lax.fori_loop(0, len(half), body, jnp.zeros((n, d), u.dtype), unroll=ROLLED_UNROLL)

    @property
    def halves(self) -> bool:
        """Whether :meth:`projection_sum` runs the half stencil (from ``HALF_MIN_NODES`` nodes,
        where it :attr:`unrolls`)."""
        return self.nodes >= max(HALF_MIN_NODES, 4 * max(self.steps))

    def rolled_halves(self, c) -> bool:
        """Whether the loop over the slots of :meth:`projection_sum` runs over the half slots
        (:meth:`_rolled_half_projection`): where the coefficients c (K, G) take at least
        ``ROLLED_HALF_MIN_BYTES`` and vary from node to node, and every half slot's read n − o_k
        stays inside the flat coefficients."""
        half = self.half_slots
        big = c.ndim == 2 and c.shape[1] > 1 and c.size * c.dtype.itemsize >= ROLLED_HALF_MIN_BYTES
        return big and half == tuple(range(len(self.offsets) - len(half), len(self.offsets))) and half[0] * c.shape[1] >= max(self.steps)

    @property
    def half_slots(self) -> tuple[int, ...]:
        """Slots of the lexicographically positive offsets (flat step > 0): one of each ±o_k."""
        return tuple(k for k, step in enumerate(self.steps) if step > 0)

    def _behind_barrier(self, total, *args):
        """``total(*args)`` run as the branch of a ``lax.cond`` on a traced, always-true
        predicate: a fusion barrier. Without it XLA:CPU fuses the whole bond loop into the
        final gather at the particles (and the (d, G) planes into an interleaved (G, d) stack)
        and evaluates it particle by particle, unvectorised, several times slower.
        (``lax.optimization_barrier`` is removed before fusion on CPU and does not help.)"""
        total = jax.jit(total)  # traced once: the shape below and the branch share the trace
        proto = jax.eval_shape(total, *args)
        zeros = lambda *a: jax.tree.map(lambda p: jnp.zeros(p.shape, p.dtype), proto)  # noqa: E731
        return jax.lax.cond(self.particle_of_node[0] >= 0, total, zeros, *args)

    def _at_particles(self, total, *args, node_axis=0):
        """``total(*args)``, a node field (G, ...) — or node-last planes (..., G) when
        ``node_axis=-1`` — computed behind :meth:`_behind_barrier` and read back at the
        particles' nodes, (N, ...)."""
        out = self._behind_barrier(total, *args)
        return jnp.moveaxis(jnp.take(out, self.cell, axis=node_axis), node_axis, 0)

    @property
    def steps(self) -> tuple[int, ...]:
        """Flat node step of every offset."""
        st = self._strides
        return tuple(int(sum(a * b for a, b in zip(o, st))) for o in self.offsets)


def _expand(mask, ndim):
    return jnp.reshape(mask, jnp.shape(mask) + (1,) * (ndim - jnp.ndim(mask)))


def grid_indices(particles: Particles, *, tol: float = 1e-6, rounding: bool = False) -> np.ndarray | None:
    """Integer grid coordinates (N, d) of the particles if they all sit on the nodes of a grid
    of their spacing Δx (to ``tol`` Δx), counted from the lowest node; else None.
    ``rounding=True`` widens the tolerance to the rounding of the positions' dtype, so that a
    float32 grid is still a grid (:attr:`Scene.lattice`; the bond path keeps the strict test)."""
    eps = float(np.finfo(np.asarray(particles.x).dtype).eps)
    x = np.asarray(particles.x, dtype=np.float64)
    h = particles.spacing
    q = (x - x.min(0)) / h
    idx = np.rint(q)
    if rounding:
        tol = max(tol, 16 * eps * (float(np.abs(x).max()) / h + float(q.max(initial=0.0))))
    if not np.all(np.abs(q - idx) <= tol):
        return None
    return idx.astype(np.int64)


def build(particles: Particles, horizon_max: float, *, margin: float | None = None) -> GridStencil:
    """Stencil bonds of all node pairs closer than ``horizon_max + margin`` (the same pairs as
    :func:`gpd_jax.neighbours.build`). Raises ValueError when the particles are not on a grid
    of their spacing, share a node, or a particle has no neighbour."""
    positive("horizon_max", horizon_max)
    h = particles.spacing
    if horizon_max < h:
        raise ValueError(
            f"horizon_max must be >= the particle spacing {h} (m = δ/Δx >= 1, in practice >= 2); got {horizon_max}"
        )
    margin = 0.5 * h if margin is None else margin
    positive("margin", margin, allow_zero=True)
    idx = grid_indices(particles)
    if idx is None:
        raise ValueError("particles must lie on the nodes of a regular grid of their spacing for the stencil path; "
                         "use path='gather' (gpd_jax.neighbours.build) for this cloud")
    n, d = idx.shape
    radius = float(horizon_max + margin)
    shape = tuple(int(s) for s in idx.max(0) + 1)
    size = float(max(shape) * h)
    if horizon_max > size:
        raise ValueError(f"horizon_max must not exceed the body's size {size:.6g} m; got {horizon_max}")
    flat = np.ravel_multi_index(tuple(idx.T), shape)
    if np.unique(flat).size != n:
        dup = np.flatnonzero(np.bincount(flat) > 1)[0]
        a, b = np.flatnonzero(flat == dup)[:2]
        raise ValueError(f"particles must be distinct: particles {a} and {b} share the grid node {idx[a].tolist()}")

    reach = int(np.floor(radius / h + 1e-12))
    axes = np.meshgrid(*[np.arange(-reach, reach + 1)] * d, indexing="ij")
    offs = np.stack([a.ravel() for a in axes], 1)
    r = np.linalg.norm(offs * h, axis=1)
    offs = offs[(r > 0) & (r <= radius)]
    order = np.lexsort(offs.T[::-1])  # lexicographic, like the gather path's sorted neighbours
    offs = offs[order]
    reach = int(np.abs(offs).max())
    lookup = {tuple(o): k for k, o in enumerate(offs.tolist())}
    reverse_slot = tuple(lookup[tuple((-o).tolist())] for o in offs)

    padded_shape = tuple(s + 2 * reach for s in shape)
    strides = [int(np.prod(padded_shape[i + 1:])) for i in range(d)]
    pflat = (idx + reach) @ np.asarray(strides)
    base = reach * sum(strides)
    nodes = int((np.asarray(shape) - 1 + reach) @ np.asarray(strides)) - base + 1
    particle_of_node = np.full(int(np.prod(padded_shape)), n, np.int32)
    particle_of_node[pflat] = np.arange(n)
    occupied = particle_of_node < n
    steps = offs @ np.asarray(strides)
    mask = np.stack([occupied[base : base + nodes] & occupied[base + st : base + st + nodes] for st in steps])
    flat = pflat - base
    counts = mask.sum(0)[flat]
    lonely = np.flatnonzero(counts == 0)
    if lonely.size:
        x = np.asarray(particles.x)
        shown = ", ".join(f"{p} at {x[p].tolist()}" for p in lonely[:5])
        raise ValueError(
            f"{lonely.size} particle(s) have no neighbour within horizon_max + margin = {radius:.6g} m "
            f"(e.g. {shown}); increase horizon_max or remove them"
        )
    dtype = particles.x.dtype
    xi = offs * h
    return GridStencil(
        cell=jnp.asarray(flat, jnp.int32),
        particle_of_node=jnp.asarray(particle_of_node),
        xi=jnp.asarray(xi[:, None], dtype),
        length=jnp.asarray(np.linalg.norm(xi, axis=1)[:, None], dtype),
        mask=jnp.asarray(mask),
        offsets=tuple(tuple(int(a) for a in o) for o in offs),
        shape=shape,
        reach=reach,
        reverse_slot=reverse_slot,
        radius=radius,
    )


def on_grid(particles: Particles) -> bool:
    """Whether ``path="auto"`` takes the stencil: the particles sit on the nodes of a grid of
    their spacing and fill at least ``MIN_FILL`` of its bounding box."""
    idx = grid_indices(particles)
    if idx is None:
        return False
    return idx.shape[0] >= MIN_FILL * float(np.prod(idx.max(0) + 1))


def build_bonds(particles: Particles, horizon_max: float, *, path: str = "auto", margin: float | None = None) -> Bonds:
    """The bond system for ``particles`` and ``horizon_max`` [m].

    ``path``: "stencil" (:class:`GridStencil`, particles on a regular grid), "gather"
    (:class:`~gpd_jax.neighbours.NeighbourList`, any cloud) or "auto" (the stencil when
    :func:`on_grid`, else the gather).
    """
    choice("path", path, PATHS)
    if path == "auto":
        path = "stencil" if on_grid(particles) else "gather"
    if path == "stencil":
        return build(particles, horizon_max, margin=margin)
    return neighbours.build(particles, horizon_max, margin=margin)
