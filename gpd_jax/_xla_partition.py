"""XLA's automatic partitioning of a scene: every particle-axis and node-axis array sharded.

:func:`partition` lays a scene on the gather path (a :class:`~gpd_jax.neighbours.NeighbourList`)
or on the grid stencil (a :class:`~gpd_jax.stencil.GridStencil`) out over one axis of a
:class:`jax.sharding.Mesh`: each device holds a contiguous block of N'/P particles of every
array whose leading axis is the particle axis (positions, volumes, the neighbour list's (N', K)
tables or the stencil's particle-to-node map ``cell``, the boundary conditions, the loads, the
gather path's intact bonds of a damage model), with :class:`~jax.sharding.NamedSharding`
``P(axis)``, and, on the stencil, a block of G'/P nodes of every bond array (K, G') (the mask,
the intact bonds) with ``P(None, axis)``. The solvers are the single-device code, unchanged:
under :func:`jax.jit` XLA's sharding propagation (GSPMD) gives every intermediate of the
particle and node axes the same layout, so the Krylov vectors, the relaxation's and Verlet's
state, and the bond quantities are sharded too; the Krylov dot products become all-reduces,
and XLA inserts what the reads of neighbour values need (on CPU an all-gather of the gathered
field before each bond sum of the gather path; on the stencil an all-gather of the point
function before it is laid onto the grid, collective-permutes of the shifted slices across the
node blocks, and an all-reduce of the node field read back at the particles). Memory per device
of the scene and of the solver state therefore falls as 1/P, apart from the gathered fields
(O(N d) per force) and, on the stencil, the flat padded grid ``particle_of_node`` (one int32 per
node of the padded grid, replicated).

The particle axis is padded to N' = a multiple of the device count with ghost particles that
take no part in the problem: they have no bonds, a positive volume (the scene's median volume),
positions outside the body, and every component fixed at u = 0 with no load; every solver
leaves them at u = 0, and the first N rows of every result are the scene's. On the gather path
every slot of a ghost holds the sentinel N' (mask False). On the stencil the node axis is
extended to G' (a multiple of the device count) by unoccupied nodes, past G + max|step_k| when
there are ghosts, and every ghost sits on the last node G' − 1: no bond offset reaches an
occupied node from there, so every bond sum there is exactly 0 (also the projection sum, which
masks by the far node's occupancy alone). The scene's sets, Dirichlet conditions and
mirrored-clamp ghosts keep their particle indices (all < N). Only bond-based scenes are padded:
the state-based and correspondence models' shape tensors are singular on a particle without
bonds.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from ._checks import is_concrete, mesh_axis, positive_int
from .geometry import Particles
from .materials import BondBased
from .neighbours import NeighbourList
from .scene import Scene
from .stencil import GridStencil


def _padded(a, n_pad: int, fill):
    """``a`` (N, ...) with ``n_pad`` rows of ``fill`` appended, as a new (writable) NumPy array."""
    a = np.asarray(a)
    return np.concatenate([a, np.full((n_pad,) + a.shape[1:], fill, a.dtype)])


def _gather_bonds(bonds: NeighbourList, n_new: int, put) -> NeighbourList:
    """The neighbour list of N' = ``n_new`` particles: the ghosts' rows and the scene's empty
    slots hold the sentinel N'."""
    n, d = bonds.index.shape[0], bonds.xi.shape[-1]
    extra = n_new - n
    index = np.asarray(bonds.index)
    index = np.where(index >= n, n_new, index)  # the sentinel of the padded list
    index = _padded(index, extra, n_new)
    radius = bonds.radius
    xi = _padded(np.asarray(bonds.xi), extra, 0.0)
    xi[n:, :, 0] = radius  # empty slots hold (radius, 0, ...), as the list builds them
    return NeighbourList(
        index=put(index),
        mask=put(index < n_new),
        xi=put(xi),
        length=put(_padded(bonds.length, extra, radius)),
        reverse_index=put(_padded(bonds.reverse_index, extra, 0)),
        radius=radius,
        xi_components=None if bonds.xi_components is None else tuple(put(xi[..., a]) for a in range(d)),
    )


def _stencil_bonds(bonds: GridStencil, n_new: int, multiple: int, put, nodes) -> GridStencil:
    """The grid stencil of N' = ``n_new`` particles on G' nodes, G' a multiple of ``multiple``.

    The node axis is extended past the grid's last node by unoccupied nodes (mask False); when
    the particle axis is padded, G' >= G + max|step_k| + 1 and every ghost sits on node G' - 1,
    farther than any bond offset from every occupied node, so that each bond sum (the masked
    ones and :meth:`~gpd_jax.stencil.GridStencil.projection_sum`, which masks by the far node's
    occupancy) is exactly 0 there. The flat padded grid ``particle_of_node`` is extended with
    unoccupied entries (now N') so that every shifted read of the G' nodes stays inside it. The
    (K, G') mask is placed on ``nodes`` (sharded along G'), the per-particle ``cell`` in particle
    blocks, the flat grid and the (K, 1, ...) offsets replicated."""
    n, g = bonds.cell.shape[0], bonds.nodes
    extra = n_new - n
    reach = max(abs(s) for s in bonds.steps)
    g_new = -(-(g + (reach + 1 if extra else 0)) // multiple) * multiple
    cell = np.concatenate([np.asarray(bonds.cell), np.full(extra, g_new - 1, np.int32)])
    grid = np.asarray(bonds.particle_of_node)
    grid = np.where(grid >= n, n_new, grid).astype(grid.dtype)
    size = max(grid.size, bonds._base + g_new + reach)
    grid = np.concatenate([grid, np.full(size - grid.size, n_new, grid.dtype)])
    mask = np.zeros((bonds.capacity, g_new), bool)
    mask[:, :g] = np.asarray(bonds.mask)
    return eqx.tree_at(lambda b: (b.cell, b.particle_of_node, b.mask), bonds,
                       (put(cell), jnp.asarray(grid), put(mask, nodes)))


def partition(scene: Scene, mesh: Mesh, axis: str | None = None, *, multiple: int | None = None) -> Scene:
    """The scene with its particle axis sharded over ``mesh`` for XLA's automatic partitioning:
    what :func:`gpd_jax.solve` (every method) and :func:`gpd_jax.internal_force` take unchanged,
    with the results of the unsharded scene to rounding on its particles.

    The particle count N is padded to N' (a multiple of the mesh axis's device count) with ghost
    particles that are fixed at u = 0 and carry no bonds and no load; every array whose leading
    axis is the particle axis is placed on ``NamedSharding(mesh, P(axis))`` (each device holds
    N'/P rows), every other array is replicated. Under :func:`jax.jit` the solvers' vectors
    follow that layout, their dot products become all-reduces, and XLA gathers the neighbour
    values each bond sum reads.

    Args:
        scene: a scene on the gather path (``bonds="gather"``: a
            :class:`~gpd_jax.neighbours.NeighbourList`) or on the grid stencil
            (``bonds="stencil"``: a :class:`~gpd_jax.stencil.GridStencil`, whose (K, G) bond
            arrays are laid out in blocks of G'/P nodes), concrete (partition outside jit; the
            material and other float leaves may be swapped or traced afterwards, e.g.
            ``eqx.tree_at`` on ``material.E`` under :func:`jax.grad`).
        mesh: the devices, e.g. ``Mesh(jax.devices(), ("x",))``.
        axis: the mesh axis the particle blocks are laid along (default the mesh's only axis).
        multiple: pad N to a multiple of this count (default the device count of ``axis``;
            it must be a multiple of that count).

    Returns:
        A :class:`~gpd_jax.scene.Scene` of N' particles: a solve's u, v and damage have N' rows,
        the first N of which are the scene's; the ghosts' rows are 0 (damage 0 too, since
        they have no bonds).

    Raises ValueError when the bonds are neither a neighbour list nor a grid stencil, the scene
    is traced, ``axis`` is not an axis of ``mesh``, ``multiple`` is not a multiple of the device
    count, or the particle count needs padding and the material is not bond-based (the padding
    particles have no bonds, which the state-based and correspondence models' shape tensors
    cannot take).
    """
    if not isinstance(scene, Scene):
        raise TypeError(f"scene must be a gpd_jax.Scene; got {type(scene).__name__}")
    bonds = scene.bonds
    if type(bonds) not in (NeighbourList, GridStencil):
        raise ValueError(f"scene.bonds must be a NeighbourList (bonds='gather') or a GridStencil (bonds='stencil') for "
                         f"partition; got {type(bonds).__name__}")
    if not isinstance(mesh, Mesh):
        raise TypeError(f"mesh must be a jax.sharding.Mesh; got {type(mesh).__name__}")
    axis = mesh_axis(mesh, axis)
    devices = int(mesh.shape[axis])
    positive_int("multiple", multiple, allow_none=True)
    multiple = devices if multiple is None else int(multiple)
    if multiple % devices:
        raise ValueError(f"multiple must be a multiple of the {devices} devices of mesh axis {axis!r}; got {multiple}")
    arrays = (scene.particles.x, scene.particles.volume, scene.fixed, scene.prescribed, scene.ghost_source, scene.intact,
              *(a for a in jax.tree.leaves(bonds) if isinstance(a, jax.Array)))
    if not is_concrete(arrays):
        raise ValueError("scene must be concrete for partition (it pads the particle axis on the host): partition the "
                         "scene outside jit and swap traced parameters in afterwards")

    n, d = scene.particles.x.shape
    n_new = -(-n // multiple) * multiple
    extra = n_new - n
    if extra and not isinstance(scene.material, BondBased):
        raise ValueError(
            f"scene.material must be BondBased to pad the particle axis (N = {n} is not a multiple of {multiple}): the "
            f"padding particles have no bonds, where the {type(scene.material).__name__} model's shape tensors are "
            "singular; use a scene whose particle count is a multiple of the device count, or distributed.shard"
        )
    blocks = NamedSharding(mesh, P(axis))
    placed = []

    def put(a, spec=blocks):
        """``a`` laid out in particle blocks (or ``spec``), remembered so that it is not replicated below."""
        a = jax.device_put(jnp.asarray(a), spec)
        placed.append(a)
        return a

    x = np.asarray(scene.particles.x)
    h = scene.particles.spacing
    # the ghosts on a line beyond the body's largest first coordinate, one spacing apart
    ghost_x = np.tile(x.min(0), (extra, 1))
    ghost_x[:, 0] = x[:, 0].max() + h * np.arange(1, extra + 1)
    volume = np.asarray(scene.particles.volume)
    particles = Particles(np.concatenate([x, ghost_x]).astype(x.dtype),
                          _padded(volume, extra, np.median(volume)), h)
    particles = eqx.tree_at(lambda p: (p.x, p.volume), particles, (put(particles.x), put(particles.volume)))

    if isinstance(bonds, GridStencil):
        new_bonds = _stencil_bonds(bonds, n_new, multiple, put, NamedSharding(mesh, P(None, axis)))
    else:
        new_bonds = _gather_bonds(bonds, n_new, put)

    leaves = {
        "fixed": put(_padded(scene.fixed, extra, True)),
        "prescribed": put(_padded(scene.prescribed, extra, 0.0)),
        "body_force": put(_padded(scene.body_force, extra, 0.0)),
        "force": put(_padded(scene.force, extra, 0.0)),
        "ghost_source": put(np.concatenate([np.asarray(scene.ghost_source), np.arange(n, n_new, dtype=np.int32)])),
        "ghost_scale": put(_padded(scene.ghost_scale, extra, 1.0)),
    }
    names = tuple(leaves)
    new = eqx.tree_at(lambda s: (s.particles, s.bonds) + tuple(getattr(s, k) for k in names), scene,
                      (particles, new_bonds) + tuple(leaves[k] for k in names))
    if scene.intact is not None and isinstance(bonds, GridStencil):  # (K, G): the new nodes' bonds absent
        intact = np.zeros(new_bonds.mask.shape, bool)
        intact[:, : bonds.nodes] = np.asarray(scene.intact)
        new = eqx.tree_at(lambda s: s.intact, new, put(intact, NamedSharding(mesh, P(None, axis))))
    elif scene.intact is not None:
        new = eqx.tree_at(lambda s: s.intact, new, put(_padded(scene.intact, extra, False)))

    ids = {id(a) for a in placed}
    replicated = NamedSharding(mesh, P())

    def place(leaf):
        if id(leaf) in ids or not isinstance(leaf, jax.Array) or not is_concrete(leaf):
            return leaf
        return jax.device_put(leaf, replicated)

    return jax.tree.map(place, new)
