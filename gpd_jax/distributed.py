"""Several devices and processes on JAX's own sharding: domain decomposition of the bond sums.

The grid of a scene on a regular grid (:class:`~gpd_jax.stencil.GridStencil`) is cut along its
first axis into equal slabs over one axis of a :class:`jax.sharding.Mesh`. Each device lays its
slab out of the point functions (u, V, and for the state-based models θ and the other point
values of the force state), receives from each neighbouring device the ``reach`` planes next to
its slab (its halo, reach = ⌈(horizon_max + margin)/Δx⌉ nodes) by :func:`jax.lax.ppermute`
inside :func:`jax.shard_map`, and sums the bonds of its slab's nodes, with the same bond offsets
and in the same order as the stencil's own sums, so the result is that of one device to
rounding. No communication layer of the project's own: the halo exchange is a
collective-permute of XLA, and reverse-mode differentiation transposes it into the opposite
exchange.

A scene on a neighbour list (:class:`~gpd_jax.neighbours.NeighbourList`, any cloud) is cut
into blocks of particles instead: the particles sorted along their first coordinate (stable),
P blocks of B = ⌈N/P⌉ of them (the last padded), one per device. On the host every block gets
its neighbour table as rows of its extended array [its B rows | the H rows it needs from block
p − 1 | the H it needs from block p + 1] and the lists of its rows that blocks p ± 1 need;
inside :func:`jax.shard_map` each device sends those rows of the point functions with
:func:`jax.lax.ppermute`, gathers its bonds from the extended array in the list's slot order
and sums them as the list does. The blocks' bonds must stay within the adjacent blocks (a
block at least a horizon wide along x).

:func:`shard` is the one switch: ``gpd.solve(gpd.distributed.shard(scene, mesh), method)``
runs every solver ("static", "relaxation", "verlet", with or without damage) and its
derivatives with the scene's bond sums sharded. It returns a :class:`~gpd_jax.scene.Scene`
whose bonds are a :class:`ShardedStencil`: a grid stencil whose two force sums,
:meth:`~ShardedStencil.projection_sum` (bond-based, Eq. 84) and :meth:`~ShardedStencil.pair_sum`
(the LPS dilatation, deviatoric sum and force state; the correspondence model's sums), run
slab by slab (or a :class:`ShardedNeighbours`, whose two sums run block by block); the
solvers, the materials and the damage model are the single-device code, unchanged (the
solvers sit above this module in the import layers and do not know it). What is sharded and
what is not:

- sharded: the O(N K) work of every force evaluation (each device sums its slab's or block's
  bonds; the bond quantities (K, G) or (N, K) enter replicated and each device reads only its
  slab's nodes or its block's rows of them);
  communication per force: one halo exchange of 2 × reach planes (2 × H rows of a block) per
  pair sum (one for the bond-based force, three for LPS), and one all-reduce (``psum``) of the
  particles' forces, (N, d), which assembles the result in the particle layout the solvers
  carry;
- replicated on every device: the particle-layout vectors of the solvers (the Krylov vectors
  and their dot products, the relaxation's norms, Verlet's updates: O(N) work, no collectives),
  the bond data, the Jacobi diagonal and the multigrid preconditioner, and the damage model's
  bond history and survival (K, G) or (N, K), all computed by the stencil's or the list's own
  code on every device.
  The particle arrays stay in the particle layout (N, ...) because a
  :class:`~jax.sharding.NamedSharding` of the particle axis needs N to be a multiple of the
  device count, which a scene's particle count is not in general.

:func:`sharded_force` builds the bond-based force alone (:class:`ShardedForce`), in the particle
layout or in a grid layout that keeps every field in slabs; :func:`initialize` joins several
processes (one or more devices each) into one JAX runtime, after which a mesh over
:func:`jax.devices` spans all of them.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P
from jaxtyping import Array, Float, Int

from . import _xla_partition, materials
from ._checks import is_concrete, mesh_axis
from ._fused_sum import fused_sum, slot_sum
from .neighbours import NeighbourList
from .scene import Scene
from .stencil import ROLLED_UNROLL, UNROLL, GridStencil


def initialize(coordinator_address: str | None = None, num_processes: int | None = None, process_id: int | None = None,
               local_device_ids=None, **kwargs) -> None:
    """Join this process to a multi-process JAX runtime (:func:`jax.distributed.initialize`).

    Call it once, before any other JAX call, in every process of the job. On a cluster JAX
    detects the job (Slurm, Open MPI, Kubernetes, cloud TPU) and every argument may be left
    out; elsewhere give all three:

    Args:
        coordinator_address: "host:port" of process 0, which every process can reach
            (e.g. "127.0.0.1:12345" for processes on one machine).
        num_processes: number of processes of the job (>= 1).
        process_id: this process's rank, 0 <= process_id < num_processes.
        local_device_ids: the local devices this process drives (default all).
        **kwargs: passed on to :func:`jax.distributed.initialize`.

    Two processes on one machine run the same script, each with its own rank::

        python run.py 0 & python run.py 1

    where ``run.py`` begins with
    ``gpd.distributed.initialize("127.0.0.1:12345", num_processes=2, process_id=int(sys.argv[1]))``.
    Under Slurm, ``srun --ntasks=2 python run.py`` with a bare ``gpd.distributed.initialize()``.
    After it :func:`jax.devices` lists the devices of every process, and a ``Mesh`` over them
    shards a scene across processes as across local devices.
    """
    if num_processes is not None and (not isinstance(num_processes, int) or num_processes < 1):
        raise ValueError(f"num_processes must be an integer >= 1; got {num_processes!r}")
    if process_id is not None and num_processes is not None and not 0 <= process_id < num_processes:
        raise ValueError(f"process_id must lie in [0, {num_processes - 1}] (num_processes = {num_processes}); got {process_id!r}")
    jax.distributed.initialize(coordinator_address, num_processes, process_id, local_device_ids=local_device_ids, **kwargs)


class ShardedForce(eqx.Module):
    """The bond-based force density of a grid scene, sharded in slabs along the grid's first axis.

    Call it on displacements in the particle layout, ``force(u)``, (N, d) -> (N, d) [N/m^3]
    (u and f replicated on every device; the slabs' forces are summed into f), or work in the
    grid layout, which stays sharded: :meth:`to_grid`, :meth:`grid_force`, :meth:`from_grid`.

    Attributes:
        coefficient: the bond coefficients c_ij = c ω g / |ξ|³ [N/m^6] of
            :meth:`BondBased.bond_data <gpd_jax.materials.BondBased.bond_data>` on the grid,
            (K, X, n_1, ...), zero where a slot holds no bond; sharded along X.
        volume: V_j [m^3] on the grid, (X, n_1, ...), 0 on unoccupied nodes; sharded along X.
        particle_at: the particle at every grid node, flat (X n_1 ...,); N on unoccupied nodes.
        node: every particle's flat grid node, (N,).
        xi: the bond vectors o_k Δx, (K, d) [m].
        offsets: the K bond offsets o_k in grid steps (static).
        grid: the grid's node counts (X, n_1, ...) (static): the stencil's grid with its first
            count rounded up to a multiple of the device count (the added planes are empty).
        reach: the halo's width in planes, max_k |o_k|_inf (static).
        mesh: the device mesh (static).
        axis: the mesh axis the slabs are laid along (static).
    """

    coefficient: Float[Array, "K X ..."]
    volume: Float[Array, "X ..."]
    particle_at: Int[Array, " G"]
    node: Int[Array, " N"]
    xi: Float[Array, "K d"]
    offsets: tuple[tuple[int, ...], ...] = eqx.field(static=True)
    grid: tuple[int, ...] = eqx.field(static=True)
    reach: int = eqx.field(static=True)
    mesh: Mesh = eqx.field(static=True)
    axis: str = eqx.field(static=True)

    @property
    def devices(self) -> int:
        """Number of slabs (devices along :attr:`axis`)."""
        return int(self.mesh.shape[self.axis])

    @property
    def slab(self) -> int:
        """Planes per slab, X / :attr:`devices`."""
        return self.grid[0] // self.devices

    def _spec(self, leading: int = 0) -> P:
        return P(*([None] * leading), self.axis)

    def to_grid(self, u: Float[Array, "N d"]) -> Float[Array, "X ... d"]:
        """Point values (N, ...) laid on the grid, (X, n_1, ..., ...), 0 on unoccupied nodes,
        sharded along X."""
        g = jnp.take(u, self.particle_at, axis=0, mode="fill", fill_value=0).reshape(self.grid + u.shape[1:])
        return jax.lax.with_sharding_constraint(g, NamedSharding(self.mesh, self._spec()))

    def from_grid(self, g: Float[Array, "X ... d"]) -> Float[Array, "N d"]:
        """Grid values (X, n_1, ..., ...) read at the particles, (N, ...)."""
        return jnp.take(g.reshape((-1,) + g.shape[len(self.grid):]), self.node, axis=0)

    def grid_force(self, u: Float[Array, "X ... d"]) -> Float[Array, "X ... d"]:
        """Force density f [N/m^3] on the grid of the displacements u [m] on the grid,
        (X, n_1, ..., d), both sharded along X (Eq. 84, slab by slab with a halo exchange)."""
        d = len(self.grid)
        if u.shape != self.grid + (d,):
            raise ValueError(f"u must have the grid's shape {self.grid + (d,)}; got {u.shape}")
        run = jax.shard_map(self._slab_force, mesh=self.mesh, in_specs=(self._spec(1), self._spec(), self._spec()),
                            out_specs=self._spec())
        return run(self.coefficient, self.volume, u)

    def __call__(self, u: Float[Array, "N d"]) -> Float[Array, "N d"]:
        """Force density f (N, d) [N/m^3] of the displacements u (N, d) [m], as
        :meth:`BondBased.force_density <gpd_jax.materials.BondBased.force_density>`. Every
        device lays its slab out of u, exchanges halos, sums its bonds and reads the force at
        its own particles; one sum over the devices assembles f."""
        n, d = self.node.shape[0], len(self.grid)
        if u.shape != (n, d):
            raise ValueError(f"u must have shape (N, d) = {(n, d)}; got {u.shape}")
        plane = int(np.prod(self.grid[1:]))

        def local(c, v, particle_at, u):
            slab = jnp.take(u, particle_at, axis=0, mode="fill", fill_value=0).reshape(v.shape + (d,))
            f = self._slab_force(c, v, slab).reshape(-1, d)
            first = jax.lax.axis_index(self.axis) * (self.slab * plane)  # this slab's first flat node
            at = self.node - first
            at = jnp.where((at >= 0) & (at < f.shape[0]), at, f.shape[0])  # other slabs' particles: 0
            mine = jnp.take(f, at, axis=0, mode="fill", fill_value=0)
            return jax.lax.psum(mine, self.axis)

        run = jax.shard_map(local, mesh=self.mesh, in_specs=(self._spec(1), self._spec(), self._spec(), P()), out_specs=P())
        return run(self.coefficient, self.volume, self.particle_at, u)

    def _slab_force(self, c, v, u):
        return _slab_projection(c, v, u, self.offsets, self.xi, self.reach, self.axis, self.devices)


def _halo(w, reach: int, axis: str, devices: int):
    """The slab w (b, n_1, ..., C) with ``reach`` planes of its neighbours' slabs before and
    after it along the first axis (:func:`jax.lax.ppermute`; zeros beyond the grid's ends) and
    ``reach`` zero nodes on both sides of every other axis: (b + 2 reach, n_1 + 2 reach, ..., C)."""
    r, p = reach, devices
    if p > 1:
        # the slab's last r planes go up to device i + 1 and its first r down to i − 1; the
        # end slabs receive zeros (no particles beyond the grid)
        below = jax.lax.ppermute(w[-r:], axis, [(i, i + 1) for i in range(p - 1)])
        above = jax.lax.ppermute(w[:r], axis, [(i + 1, i) for i in range(p - 1)])
    else:
        below = above = jnp.zeros((r,) + w.shape[1:], w.dtype)
    return jnp.pad(jnp.concatenate([below, w, above], axis=0), [(0, 0)] + [(r, r)] * (w.ndim - 2) + [(0, 0)])


def _slab_projection(c, v, u, offsets, xi, reach: int, axis: str, devices: int):
    """The bond-based force (Eq. 84) on one slab (b, n_1, ..., d) from its coefficients
    (K, b, ...) (or (K, 1, ...), one per slot), volumes (b, ...) and displacements, after
    receiving the halos of u and V in one exchange; the bonds and their order are those of
    :meth:`GridStencil.projection_sum <gpd_jax.stencil.GridStencil.projection_sum>`."""
    d = u.shape[-1]
    w = jnp.concatenate([u, v[..., None]], axis=-1)  # one exchange carries u and V
    ext = _halo(w, reach, axis, devices)
    starts = jnp.asarray(offsets, jnp.int32) + reach
    xi = jnp.reshape(xi, (len(offsets), d)).astype(u.dtype)

    def body(k, force):
        far = jax.lax.dynamic_slice(ext, tuple(starts[k]) + (jnp.int32(0),), w.shape)
        e = sum(xi[k, a] * (far[..., a] - u[..., a]) for a in range(d))
        t = e * c[k] * far[..., d]
        return force + t[..., None] * xi[k]

    return jax.lax.fori_loop(0, len(offsets), body, jnp.zeros_like(u), unroll=ROLLED_UNROLL)


@eqx.filter_jit
def _bond_data(scene):
    return scene.material.bond_data(scene)


@eqx.filter_jit
def _on_grid(data, mask, volume, g_of_node, particle_at, shape, grid):
    """The bond coefficients (K, G) of the stencil, zero off its bonds, and the volumes (N,) on
    the sharded grid: (K, X, n_1, ...) and (X, n_1, ...)."""
    k = mask.shape[0]
    c = jnp.where(mask, jnp.broadcast_to(data, mask.shape), 0)[:, g_of_node].reshape((k,) + shape)
    c = jnp.pad(c, [(0, 0), (0, grid[0] - shape[0])] + [(0, 0)] * (len(shape) - 1))
    return c, jnp.take(volume, particle_at, mode="fill", fill_value=0).reshape(grid)


def sharded_force(scene: Scene, mesh: Mesh, data=None, *, axis: str | None = None) -> ShardedForce:
    """The scene's internal force density sharded over ``mesh`` in slabs along the grid's first
    axis (:class:`ShardedForce`); equal to ``gpd.internal_force(u, scene, data)`` to rounding.

    Args:
        scene: a scene on the grid stencil (``bonds="stencil"``, or "auto" on a grid) with a
            :class:`~gpd_jax.materials.BondBased` material.
        mesh: the devices, e.g. ``Mesh(jax.devices(), ("x",))``.
        data: the material's bond data (default ``scene.material.bond_data(scene)``); pass it
            in to differentiate through it.
        axis: the mesh axis to lay the slabs along (default the mesh's only axis).

    Raises ValueError when the bonds are not a grid stencil, the material is not bond-based,
    ``axis`` is not an axis of ``mesh``, or the slabs would be thinner than the halo (fewer
    planes than ``reach`` per device).
    """
    if not isinstance(scene.bonds, GridStencil):
        raise ValueError(f"scene.bonds must be a GridStencil (bonds='stencil') for sharded_force; got "
                         f"{type(scene.bonds).__name__}")
    if not isinstance(scene.material, materials.BondBased):
        raise ValueError(f"scene.material must be BondBased for sharded_force; got {type(scene.material).__name__}")
    bonds = scene.bonds
    lay = _layout(bonds, mesh, axis, "sharded_force", "build the sharded force outside jit, closing over the scene, and "
                  "pass traced bond data as data")
    axis, grid, r, shape = lay.axis, lay.grid, bonds.reach, tuple(bonds.shape)
    node, particle_at = lay.node, lay.particle_at
    data = _bond_data(scene) if data is None else data
    c, volume = _on_grid(data, bonds.mask, scene.volume, lay.slot[: int(np.prod(shape))], particle_at, shape, grid)
    if is_concrete(c, volume):
        c = jax.device_put(c, NamedSharding(mesh, P(None, axis)))
        volume = jax.device_put(volume, NamedSharding(mesh, P(axis)))
    return ShardedForce(
        coefficient=c,
        volume=volume,
        particle_at=jnp.asarray(particle_at),
        node=jnp.asarray(node, jnp.int32),
        xi=bonds.xi[:, 0],
        offsets=bonds.offsets,
        grid=grid,
        reach=r,
        mesh=mesh,
        axis=axis,
    )


class _Layout(NamedTuple):
    axis: str
    grid: tuple[int, ...]
    slot: np.ndarray
    node: np.ndarray
    particle_at: np.ndarray


def _layout(bonds: GridStencil, mesh: Mesh, axis: str | None, caller: str, hint: str) -> _Layout:
    """The slabs of the stencil's grid over ``mesh``: the mesh axis, the grid rounded up to whole
    slabs (X, n_1, ...), and, flat in C order over that grid, the stencil's node axis G of every
    grid node (``slot``, G on the added planes) and the particle at every node (``particle_at``,
    N on unoccupied ones); ``node``: every particle's flat grid node (N,)."""
    if not is_concrete(bonds.cell, bonds.mask):
        raise ValueError(f"scene.bonds must be concrete for {caller} (it lays the grid out on the host): {hint}")
    axis = mesh_axis(mesh, axis)
    p = int(mesh.shape[axis])
    shape, r = tuple(bonds.shape), bonds.reach
    slab = -(-shape[0] // p)
    if slab < r:
        raise ValueError(f"mesh axis {axis!r} has {p} devices, which cut the grid's {shape[0]} planes into slabs of {slab}; "
                         f"a slab needs at least reach = {r} planes: use at most {shape[0] // r} devices")
    grid = (slab * p,) + shape[1:]
    # the stencil's node axis G of every grid node (C order): its flat padded index less the base;
    # the added planes come last, so the first prod(shape) flat indices are the stencil's grid's
    coords = np.indices(shape).reshape(len(shape), -1).T
    slot = np.full(int(np.prod(grid)), bonds.nodes, np.int32)
    slot[: coords.shape[0]] = (coords + r) @ np.asarray(bonds._strides) - bonds._base
    node = bonds._base + np.asarray(bonds.cell)  # flat padded index of every particle's node
    node = np.ravel_multi_index(tuple(np.stack(np.unravel_index(node, [s + 2 * r for s in shape])) - r), grid)
    n = node.shape[0]
    particle_at = np.full(int(np.prod(grid)), n, np.int32)
    particle_at[node] = np.arange(n)
    return _Layout(axis, grid, slot, node.astype(np.int32), particle_at)


class ShardedStencil(GridStencil):
    """A :class:`~gpd_jax.stencil.GridStencil` whose bond sums over the particles run in slabs
    over the devices of a mesh: :meth:`projection_sum` (the bond-based force, Eq. 84) and
    :meth:`pair_sum` (the state-based and correspondence sums: the LPS dilatation, its
    deviatoric sum and its force state, Eq. 84 with the force state of the material) each lay
    their point functions on the device's slab, receive ``reach`` planes of them from each
    neighbouring device (:func:`jax.lax.ppermute` under :func:`jax.shard_map`), sum the bonds of
    the slab's nodes and read the sums at the slab's particles; one ``psum`` over the devices
    assembles the result (N, ...). The bond quantities (K, G) enter replicated and every device
    reads only its slab's nodes of them. Every other bond operation (``here``, ``neighbour``,
    ``sum``, ``reverse``: the bond data, the Jacobi diagonal, the damage history) is the
    stencil's own, on every device.

    Attributes (besides the stencil's):
        slot: the stencil's node G of every node of the slabbed grid, flat (X n_1 ...,); G on the
            added planes; sharded along X.
        slab_particle: the particle at every node of the slabbed grid, flat; N on unoccupied
            nodes; sharded along X.
        node: every particle's flat node of the slabbed grid, (N,).
        grid: the slabbed grid's node counts (X, n_1, ...) (static): the stencil's grid with its
            first count rounded up to a multiple of the device count (the added planes are empty).
        mesh: the device mesh (static).
        axis: the mesh axis the slabs are laid along (static).
    """

    slot: Int[Array, " X"]
    slab_particle: Int[Array, " X"]
    node: Int[Array, " N"]
    grid: tuple[int, ...] = eqx.field(static=True)
    mesh: Mesh = eqx.field(static=True)
    axis: str = eqx.field(static=True)

    @property
    def devices(self) -> int:
        """Number of slabs (devices along :attr:`axis`)."""
        return int(self.mesh.shape[self.axis])

    @property
    def unrolls(self) -> bool:
        """False: the static solve linearises the sharded force (``jax.linearize``) rather than
        applying it as its own operator, whose transpose under shard_map JAX cannot form."""
        return False

    @property
    def stencil(self) -> GridStencil:
        """The unsharded stencil: the same bonds on one device."""
        return GridStencil(**{f.name: getattr(self, f.name) for f in dataclasses.fields(GridStencil)})

    def _run(self, local, replicated, bond):
        """``local(slot, particle_at, (mask, xi, length, node), replicated, bond)`` under
        shard_map: the two tables sharded along the slabs, the stencil's arrays, ``replicated``
        and ``bond`` (pytrees) replicated. (Every array enters as an argument: an array placed
        on the mesh cannot be closed over inside shard_map.)"""
        spec = P(self.axis)
        run = jax.shard_map(local, mesh=self.mesh, in_specs=(spec, spec, P(), P(), P()), out_specs=P())
        return run(self.slot, self.slab_particle, (self.mask, self.xi, self.length, self.node), replicated, bond)

    def _slab(self, f, particle_at):
        """A point function (N, ...) on the device's slab (b, n_1, ..., ...); 0 on unoccupied nodes."""
        g = jnp.take(f, particle_at, axis=0, mode="fill", fill_value=0)
        return g.reshape((-1,) + self.grid[1:] + f.shape[1:])

    def _bond_slab(self, b, slot):
        """A bond quantity (K, G, ...) (or (K, 1, ...)) at the device's slab nodes, flat:
        (K, b n_1 ..., ...) (or as it is)."""
        if jnp.shape(b)[1] == 1:
            return b
        return jnp.take(b, slot, axis=1, mode="fill", fill_value=0)

    def _to_particles(self, f, node):
        """A slab's node values (b n_1 ..., ...) read at the particles (their flat nodes ``node``)
        and summed over the slabs: (N, ...), each particle's value from the slab that holds it."""
        m = f.shape[0]
        at = node - jax.lax.axis_index(self.axis) * m  # this slab's flat nodes start at index · m
        at = jnp.where((at >= 0) & (at < m), at, m)  # other slabs' particles: 0
        return jax.lax.psum(jnp.take(f, at, axis=0, mode="fill", fill_value=0), self.axis)

    def projection_sum(self, u, v, c):
        """Σ_j c_ij V_j (ξ ⊗ ξ)(u_j − u_i) (N, d), as :meth:`GridStencil.projection_sum
        <gpd_jax.stencil.GridStencil.projection_sum>`, slab by slab with one halo exchange of u
        and V."""
        k, d = len(self.offsets), u.shape[-1]
        c = jnp.broadcast_to(c, (k,) + jnp.shape(c)[1:])

        def local(slot, particle_at, shared, points, c):
            (mask, xi, _, node), (u, v) = shared, points
            cs = jnp.where(self._bond_slab(mask, slot), self._bond_slab(c, slot), 0)
            slab_u, slab_v = self._slab(u, particle_at), self._slab(v, particle_at)
            cs = cs.reshape((k,) + (slab_v.shape if cs.shape[1] > 1 else (1,) * slab_v.ndim))
            f = _slab_projection(cs, slab_v, slab_u, self.offsets, xi, self.reach, self.axis, self.devices)
            return self._to_particles(f.reshape(-1, d), node)

        return self._run(local, (u, v), c)

    def pair_sum(self, fn, points, bond_data=()):
        """Σ_j fn(p_i, p_j, b_ij, ξ_ij, |ξ_ij|) (N, ...), as :meth:`GridStencil.pair_sum
        <gpd_jax.stencil.GridStencil.pair_sum>`, slab by slab: the point functions of
        ``points`` cross to the neighbouring slabs in one halo exchange."""
        k, r = len(self.offsets), self.reach
        bond_data = jax.tree.map(lambda b: jnp.broadcast_to(b, (k,) + jnp.shape(b)[1:]), bond_data)
        leaves, tree = jax.tree.flatten(points)
        dtype = jnp.result_type(*leaves)

        def local(slot, particle_at, shared, leaves, bond_data):
            mask, xi, length, node = shared
            slabs = [self._slab(f, particle_at) for f in leaves]
            lead = slabs[0].shape[: len(self.grid)]
            m = int(np.prod(lead))
            widths = [int(np.prod(f.shape[1:])) for f in leaves]
            w = jnp.concatenate([s.reshape(lead + (-1,)).astype(dtype) for s in slabs], axis=-1)  # one exchange
            ext = _halo(w, r, self.axis, self.devices)
            starts = jnp.asarray(self.offsets, jnp.int32) + r
            cut = np.cumsum([0] + widths)

            def unpack(flat):
                return tree.unflatten([flat[:, a:b].reshape((m,) + f.shape[1:]).astype(f.dtype)
                                       for a, b, f in zip(cut[:-1], cut[1:], leaves)])

            pi = unpack(w.reshape(m, -1))
            bd = jax.tree.map(lambda b: self._bond_slab(b, slot), bond_data)
            ms = self._bond_slab(mask, slot)

            def term(k, far):
                t = fn(pi, unpack(far.reshape(m, -1)), jax.tree.map(lambda b: b[k], bd), xi[k], length[k])
                return jnp.where(jnp.reshape(ms[k], (m,) + (1,) * (t.ndim - 1)), t, jnp.zeros((), t.dtype))

            def body(k, acc):
                return acc + term(k, jax.lax.dynamic_slice(ext, tuple(starts[k]) + (jnp.int32(0),), w.shape))

            # the first slot starts the sum: a carry that varies over the devices from the start
            first = term(0, jax.lax.dynamic_slice(ext, tuple(starts[0]) + (jnp.int32(0),), w.shape))
            acc = jax.lax.fori_loop(1, k, body, first, unroll=UNROLL)
            return self._to_particles(acc, node)

        return self._run(local, leaves, bond_data)


class _Blocks(NamedTuple):
    own: np.ndarray  # (P B,) every block's particles, sorted along x_1; N pads the last block
    local: np.ndarray  # (P B, K) the neighbours as rows of the block's extended array; B + 2H: none
    up: np.ndarray  # (P H,) the rows of each block that block p + 1 needs; B pads
    down: np.ndarray  # (P H,) the rows of each block that block p − 1 needs; B pads
    size: int  # B
    halo: int  # H


def _blocks(index: np.ndarray, x0: np.ndarray, p: int) -> _Blocks | None:
    """The particles sorted along their first coordinate ``x0`` (stable) and cut into ``p``
    blocks of B = ⌈N/p⌉, with the neighbour table of every block in its extended array
    [its B rows | H rows from block p − 1 | H rows from block p + 1 | a zero row] and the send
    lists of that exchange; None when a block's bonds reach beyond the adjacent blocks."""
    n, k = index.shape
    b = -(-n // p)
    order = np.argsort(x0, kind="stable")
    own = np.full(p * b, n, np.int64)
    own[:n] = order
    block = np.empty(n, np.int64)
    block[order] = np.arange(n) // b
    row = np.empty(n, np.int64)
    row[order] = np.arange(n) % b
    real = index < n
    safe = np.where(real, index, 0)
    step = np.where(real, block[safe] - block[:, None], 0)  # block of j less block of i, per bond
    if np.any(np.abs(step) > 1):
        return None
    # every block's particles, the far ends of their bonds and the step to the far end's block
    blocks = []
    for q in range(p):
        mine = own[q * b:(q + 1) * b]
        mine = mine[mine < n]
        j, s, r = index[mine], step[mine], real[mine]
        # the far ends it needs from the block below (step −1) and from the one above (+1), sorted
        blocks.append((j, s, r, np.unique(j[r & (s == -1)]), np.unique(j[r & (s == 1)])))
    h = max([1] + [max(len(below), len(above)) for *_, below, above in blocks])
    up, down = np.full((p, h), b, np.int64), np.full((p, h), b, np.int64)
    local = np.full((p * b, k), b + 2 * h, np.int64)
    for q, (j, s, r, below, above) in enumerate(blocks):
        if q > 0:
            up[q - 1, : len(below)] = row[below]
        if q < p - 1:
            down[q + 1, : len(above)] = row[above]
        at = np.full(j.shape, b + 2 * h, np.int64)
        at[r & (s == 0)] = row[j[r & (s == 0)]]
        at[r & (s == -1)] = b + np.searchsorted(below, j[r & (s == -1)])
        at[r & (s == 1)] = b + h + np.searchsorted(above, j[r & (s == 1)])
        local[q * b: q * b + len(j)] = at
    i32 = np.int32
    return _Blocks(own.astype(i32), local.astype(i32), up.reshape(-1).astype(i32), down.reshape(-1).astype(i32), b, h)


class ShardedNeighbours(NeighbourList):
    """A :class:`~gpd_jax.neighbours.NeighbourList` whose bond sums over the particles run in
    blocks of particles over the devices of a mesh: the particles sorted along their first
    coordinate and cut into P blocks of B = ⌈N/P⌉, one per device. :meth:`projection_sum` (the
    bond-based force, Eq. 84) and :meth:`pair_sum` (the state-based and correspondence sums: the
    LPS dilatation, its deviatoric sum and its force state) each take the device's block of
    their point functions, send to the blocks before and after it the rows those need (their
    halos, :func:`jax.lax.ppermute` under :func:`jax.shard_map`, one exchange per sum), sum the
    bonds of the block's particles over its extended rows [own | halo from below | halo from
    above] in the list's own slot order, and write the sums at the block's particles; one
    ``psum`` over the devices assembles the result (N, ...). The bond quantities (N, K, ...)
    enter replicated and every device reads its block's rows of them. Every other bond
    operation (``here``, ``neighbour``, ``sum``, ``reverse``: the bond data, the Jacobi diagonal,
    the damage history) is the list's own, on every device.

    Attributes (besides the list's):
        own: every block's particles (P B,), sorted along x_1; N pads the last block; sharded
            along the blocks.
        local: every block's neighbour table (P B, K): the far end of slot (i, k) as a row of the
            block's extended array [B own rows | H rows from block p − 1 | H rows from block
            p + 1 | a zero row], B + 2H on empty slots; sharded along the blocks.
        send_up: the rows of each block that block p + 1 needs (P H,), B pads; sharded.
        send_down: the rows of each block that block p − 1 needs (P H,), B pads; sharded.
        block: B, particles per block (static).
        halo: H, rows per halo (the largest a block needs from one neighbour) (static).
        mesh: the device mesh (static).
        axis: the mesh axis the blocks are laid along (static).
    """

    # keyword-only: the list's last field has a default
    own: Int[Array, " PB"] = eqx.field(kw_only=True)
    local: Int[Array, "PB K"] = eqx.field(kw_only=True)
    send_up: Int[Array, " PH"] = eqx.field(kw_only=True)
    send_down: Int[Array, " PH"] = eqx.field(kw_only=True)
    block: int = eqx.field(static=True, kw_only=True)
    halo: int = eqx.field(static=True, kw_only=True)
    mesh: Mesh = eqx.field(static=True, kw_only=True)
    axis: str = eqx.field(static=True, kw_only=True)

    @property
    def devices(self) -> int:
        """Number of blocks (devices along :attr:`axis`)."""
        return int(self.mesh.shape[self.axis])

    @property
    def neighbours(self) -> NeighbourList:
        """The unsharded list: the same bonds on one device."""
        return NeighbourList(**{f.name: getattr(self, f.name) for f in dataclasses.fields(NeighbourList)})

    def _run(self, local, shared, points, bond):
        """``local(tables, shared, points, bond)`` under shard_map: ``tables`` (own, local,
        send_up, send_down) sharded along the blocks, the other pytrees replicated."""
        spec = P(self.axis)
        run = jax.shard_map(local, mesh=self.mesh, in_specs=((spec,) * 4, P(), P(), P()), out_specs=P())
        return run((self.own, self.local, self.send_up, self.send_down), shared, points, bond)

    def _rows(self, b, own):
        """A point function (N, ...) or bond quantity (N, K, ...) at the block's particles
        (B, ...); one that broadcasts over the particles as it is. The padding rows (own = N)
        repeat the last particle's values, so that every value they see stays finite (their
        bonds are masked off and their sums dropped)."""
        if jnp.ndim(b) >= 1 and jnp.shape(b)[0] == self.n and self.n > 1:
            return jnp.take(b, jnp.minimum(own, self.n - 1), axis=0)
        return b

    def _mask(self, mask, own):
        """The bond mask at the block's particles (B, K): False on the padding rows."""
        return jnp.take(mask, own, axis=0, mode="fill", fill_value=False)

    def _extend(self, w, up, down):
        """The block's rows w (B, C) with the rows the blocks before and after it send
        (:func:`jax.lax.ppermute`; zeros at the ends) and a zero row: (B + 2H + 1, C)."""
        h, c, p = self.halo, w.shape[1], self.devices
        if p > 1:
            send = lambda rows: jnp.take(w, rows, axis=0, mode="fill", fill_value=0)  # noqa: E731
            below = jax.lax.ppermute(send(up), self.axis, [(i, i + 1) for i in range(p - 1)])
            above = jax.lax.ppermute(send(down), self.axis, [(i + 1, i) for i in range(p - 1)])
        else:
            below = above = jnp.zeros((h, c), w.dtype)
        return jnp.concatenate([w, below, above, jnp.zeros((1, c), w.dtype)])

    def _to_particles(self, f, own):
        """The block's sums (B, ...) written at its particles and summed over the blocks: (N, ...)."""
        out = jnp.zeros((self.n,) + f.shape[1:], f.dtype).at[own].set(f, mode="drop")
        return jax.lax.psum(out, self.axis)

    def projection_sum(self, u, v, c):
        """Σ_j c_ij V_j (ξ ⊗ ξ)(u_j − u_i) (N, d), as :meth:`NeighbourList.projection_sum
        <gpd_jax.neighbours.NeighbourList.projection_sum>`, block by block with one halo
        exchange of u and V."""
        d = u.shape[1]
        xi = self.xi_components or tuple(self.xi[..., a] for a in range(d))

        def local(tables, shared, points, c):
            own, index, up, down = tables
            (mask, xi), (u, v) = shared, points
            w = jnp.concatenate([self._rows(u, own), self._rows(v, own)[:, None].astype(u.dtype)], axis=1)
            ext = self._extend(w, up, down)
            xi = [self._rows(x, own) for x in xi]
            e = sum(xi[a] * (ext[:, a][index] - w[:, a, None]) for a in range(d))
            e = e * jnp.where(self._mask(mask, own), self._rows(c, own), 0.0) * ext[:, d][index].astype(v.dtype)
            return self._to_particles(jnp.stack(fused_sum(e * xi[a] for a in range(d)), -1), own)

        return self._run(local, (self.mask, xi), (u, v), c)

    def pair_sum(self, fn, points, bond_data=()):
        """Σ_j fn(p_i, p_j, b_ij, ξ_ij, |ξ_ij|) (N, ...), as :meth:`Bonds.pair_sum
        <gpd_jax.bonds.Bonds.pair_sum>`, block by block: the point functions of ``points`` cross
        to the neighbouring blocks in one halo exchange."""
        leaves, tree = jax.tree.flatten(points)
        dtype = jnp.result_type(*leaves)
        widths = [int(np.prod(f.shape[1:])) for f in leaves]
        cut = np.cumsum([0] + widths)

        def local(tables, shared, leaves, bond_data):
            own, index, up, down = tables
            mask, xi, length = shared
            mask, xi, length = self._mask(mask, own), self._rows(xi, own), self._rows(length, own)
            rows = [self._rows(f, own) for f in leaves]
            w = jnp.concatenate([r.reshape(r.shape[0], -1).astype(dtype) for r in rows], axis=1)  # one exchange
            far = self._extend(w, up, down)[index]

            def unpack(flat):
                lead = flat.shape[:-1]
                return tree.unflatten([flat[..., a:b].reshape(lead + f.shape[1:]).astype(f.dtype)
                                       for a, b, f in zip(cut[:-1], cut[1:], leaves)])

            pi = jax.tree.map(lambda f: f[:, None], unpack(w))
            bd = jax.tree.map(lambda b: self._rows(b, own), bond_data)
            g = fn(pi, unpack(far), bd, xi, length)
            m = jnp.reshape(mask, jnp.shape(mask) + (1,) * (g.ndim - 2))
            return self._to_particles(slot_sum(jnp.where(m, g, jnp.zeros((), g.dtype))), own)

        return self._run(local, (self.mask, self.xi, self.length), leaves, bond_data)


def _shard_neighbours(bonds: NeighbourList, x: np.ndarray, mesh: Mesh, axis: str | None) -> ShardedNeighbours:
    """The list's blocks over ``mesh`` (:class:`ShardedNeighbours`), the particles sorted along x_1."""
    if not is_concrete(bonds.index, bonds.mask):
        raise ValueError("scene.bonds must be concrete for shard (it cuts the particles into blocks on the host): shard "
                         "the scene outside jit and swap traced parameters in afterwards")
    axis = mesh_axis(mesh, axis)
    p = int(mesh.shape[axis])
    index, x0 = np.asarray(bonds.index), np.asarray(x)[:, 0]
    lay = _blocks(index, x0, p)
    if lay is None:
        fits = next(q for q in range(p - 1, 0, -1) if _blocks(index, x0, q) is not None)
        raise ValueError(f"mesh axis {axis!r} has {p} devices, which cut the {index.shape[0]} particles (sorted along x) "
                         f"into blocks of {-(-index.shape[0] // p)} whose bonds reach beyond the adjacent blocks: use at "
                         f"most {fits} devices")
    on_blocks = NamedSharding(mesh, P(axis))
    return ShardedNeighbours(
        **{f.name: getattr(bonds, f.name) for f in dataclasses.fields(NeighbourList)},
        own=jax.device_put(lay.own, on_blocks),
        local=jax.device_put(lay.local, on_blocks),
        send_up=jax.device_put(lay.up, on_blocks),
        send_down=jax.device_put(lay.down, on_blocks),
        block=lay.size,
        halo=lay.halo,
        mesh=mesh,
        axis=axis,
    )


def shard(scene: Scene, mesh: Mesh, *, axis: str | None = None, partition: str = "halo") -> Scene:
    """The scene with its bond sums sharded over ``mesh``: what :func:`gpd_jax.solve` (every
    method), :func:`gpd_jax.internal_force` and their derivatives take unchanged, with the results
    of the unsharded scene to rounding.

    A grid stencil's bonds become a :class:`ShardedStencil`: the grid cut into slabs along its
    first axis, one per device of the mesh axis, whose force sums (bond-based, LPS,
    correspondence) run slab by slab with a halo exchange. A neighbour list's become a
    :class:`ShardedNeighbours`: the particles sorted along their first coordinate and cut into
    one block per device, whose force sums run block by block with a halo exchange. The scene's
    other arrays are placed on the mesh, replicated (:class:`jax.sharding.NamedSharding`), so the
    solvers' vectors and the bond data are on every device.

    With ``partition="xla"`` the scene's particle axis itself is sharded instead and XLA's
    automatic partitioning decides the communication (``gpd_jax._xla_partition.partition``):
    the solvers' vectors and the bond data are split over the devices (memory per device falls
    as 1/P, the Krylov dot products become all-reduces), the particle axis is padded with fixed
    particles without bonds to a multiple of the device count, and the first N rows of every
    result are the scene's.

    Args:
        scene: a scene on the grid stencil (``bonds="stencil"``, or "auto" on a grid) or on a
            neighbour list (``bonds="gather"``, any cloud); the bonds must be concrete (shard
            outside jit; the material, loads and other float leaves may be swapped or traced
            afterwards, e.g. ``eqx.tree_at`` on ``material.E`` under :func:`jax.grad`).
        mesh: the devices, e.g. ``Mesh(jax.devices(), ("x",))``.
        axis: the mesh axis to lay the slabs or blocks along (default the mesh's only axis).
        partition: "halo" (slabs or blocks with a halo exchange, the scene's N rows) or "xla"
            (the particle axis sharded, padded to a multiple of the device count).

    Raises TypeError when ``scene`` is not a Scene or ``mesh`` not a Mesh; ValueError when the
    bonds are neither a grid stencil nor a neighbour list, ``axis`` is not an axis of ``mesh``,
    the slabs would be thinner than the halo (fewer planes than ``reach`` per device), or a
    block's bonds would reach beyond the adjacent blocks (both name the most devices allowed).
    """
    if not isinstance(scene, Scene):
        raise TypeError(f"scene must be a gpd_jax.Scene; got {type(scene).__name__}")
    bonds = scene.bonds
    if not isinstance(bonds, (GridStencil, NeighbourList)):
        raise ValueError(f"scene.bonds must be a GridStencil (bonds='stencil') or a NeighbourList (bonds='gather') for "
                         f"shard; got {type(bonds).__name__}: build the scene with bonds='stencil' or bonds='gather'")
    if not isinstance(mesh, Mesh):
        raise TypeError(f"mesh must be a jax.sharding.Mesh; got {type(mesh).__name__}")
    if partition not in ("halo", "xla"):
        raise ValueError(f"partition must be 'halo' or 'xla'; got {partition!r}")
    if partition == "xla":
        return _xla_partition.partition(scene, mesh, axis)
    if isinstance(bonds, NeighbourList):
        if isinstance(bonds, ShardedNeighbours):
            bonds = bonds.neighbours
        sharded = _shard_neighbours(bonds, scene.particles.x, mesh, axis)
        keep = (sharded.own, sharded.local, sharded.send_up, sharded.send_down)
    else:
        if isinstance(bonds, ShardedStencil):
            bonds = bonds.stencil
        lay = _layout(bonds, mesh, axis, "shard", "shard the scene outside jit and swap traced parameters in afterwards")
        on_slabs = NamedSharding(mesh, P(lay.axis))
        sharded = ShardedStencil(
            **{f.name: getattr(bonds, f.name) for f in dataclasses.fields(GridStencil)},
            slot=jax.device_put(lay.slot, on_slabs),
            slab_particle=jax.device_put(lay.particle_at, on_slabs),
            node=jnp.asarray(lay.node),
            grid=lay.grid,
            mesh=mesh,
            axis=lay.axis,
        )
        keep = (sharded.slot, sharded.slab_particle)
    replicated = NamedSharding(mesh, P())

    def place(leaf):
        if any(leaf is k for k in keep):  # sharded along the slabs or blocks already
            return leaf
        return jax.device_put(leaf, replicated) if isinstance(leaf, jax.Array) and is_concrete(leaf) else leaf

    scene = eqx.tree_at(lambda s: s.bonds, scene, sharded)
    return jax.tree.map(place, scene)
