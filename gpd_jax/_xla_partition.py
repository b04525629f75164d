"""XLA's automatic partitioning of a gather-path scene: every particle-axis array sharded.

:func:`partition` lays a scene on the gather path (a :class:`~gpd_jax.neighbours.NeighbourList`)
out over one axis of a :class:`jax.sharding.Mesh`: each device holds a contiguous block of
N'/P particles of every array whose leading axis is the particle axis (positions, volumes, the
neighbour list's (N', K) tables, the boundary conditions, the loads, the intact bonds of a
damage model), with :class:`~jax.sharding.NamedSharding` ``P(axis)``. The solvers are the
single-device code, unchanged: under :func:`jax.jit` XLA's sharding propagation (GSPMD) gives
every intermediate of the particle axis the same layout, so the Krylov vectors, the relaxation's
and Verlet's state, and the bond quantities are sharded too; the Krylov dot products become
all-reduces, and XLA inserts what the gathers of neighbour values need (on CPU an all-gather of
the gathered field before each bond sum). Memory per device of the scene and of the solver
state therefore falls as 1/P, apart from the one gathered field.

The particle axis is padded to N' = a multiple of the device count with ghost particles that
take no part in the problem: they have no bonds (every slot holds the sentinel N', mask False),
a positive volume (the scene's median volume), positions outside the body, and every component
fixed at u = 0 with no load; every solver leaves them at u = 0, and the first N rows of every
result are the scene's. The scene's sets, Dirichlet conditions and mirrored-clamp ghosts keep
their particle indices (all < N). Only bond-based scenes are padded: the state-based and
correspondence models' shape tensors are singular on a particle without bonds.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from ._checks import is_concrete, positive_int
from .geometry import Particles
from .materials import BondBased
from .neighbours import NeighbourList
from .scene import Scene


def _mesh_axis(mesh: Mesh, axis: str | None) -> str:
    names = tuple(mesh.axis_names)
    if axis is None:
        if len(names) != 1:
            raise ValueError(f"axis must name one of the mesh's axes {names} when the mesh has more than one; got None")
        return names[0]
    if axis not in names:
        raise ValueError(f"axis must be one of the mesh's axes {names}; got {axis!r}")
    return axis


def _padded(a, n_pad: int, fill):
    """``a`` (N, ...) with ``n_pad`` rows of ``fill`` appended, as a new (writable) NumPy array."""
    a = np.asarray(a)
    return np.concatenate([a, np.full((n_pad,) + a.shape[1:], fill, a.dtype)])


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
            :class:`~gpd_jax.neighbours.NeighbourList`), concrete (partition outside jit; the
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

    Raises ValueError when the bonds are not a neighbour list, the scene is traced, ``axis``
    is not an axis of ``mesh``, ``multiple`` is not a multiple of the device count, or the
    particle count needs padding and the material is not bond-based (the padding particles have
    no bonds, which the state-based and correspondence models' shape tensors cannot take).
    """
    if not isinstance(scene, Scene):
        raise TypeError(f"scene must be a gpd_jax.Scene; got {type(scene).__name__}")
    bonds = scene.bonds
    if type(bonds) is not NeighbourList:
        raise ValueError(f"scene.bonds must be a NeighbourList (bonds='gather') for partition; got {type(bonds).__name__}: "
                         "build the scene with bonds='gather'")
    if not isinstance(mesh, Mesh):
        raise TypeError(f"mesh must be a jax.sharding.Mesh; got {type(mesh).__name__}")
    axis = _mesh_axis(mesh, axis)
    devices = int(mesh.shape[axis])
    positive_int("multiple", multiple, allow_none=True)
    multiple = devices if multiple is None else int(multiple)
    if multiple % devices:
        raise ValueError(f"multiple must be a multiple of the {devices} devices of mesh axis {axis!r}; got {multiple}")
    arrays = (scene.particles.x, scene.particles.volume, bonds.index, bonds.reverse_index, scene.fixed, scene.prescribed,
              scene.ghost_source, scene.intact)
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

    def put(a):
        """``a`` laid out in particle blocks, remembered so that it is not replicated below."""
        a = jax.device_put(jnp.asarray(a), blocks)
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

    index = np.asarray(bonds.index)
    index = np.where(index >= n, n_new, index)  # the sentinel of the padded list
    index = _padded(index, extra, n_new)
    radius = bonds.radius
    xi = _padded(np.asarray(bonds.xi), extra, 0.0)
    xi[n:, :, 0] = radius  # empty slots hold (radius, 0, ...), as the list builds them
    new_bonds = NeighbourList(
        index=put(index),
        mask=put(index < n_new),
        xi=put(xi),
        length=put(_padded(bonds.length, extra, radius)),
        reverse_index=put(_padded(bonds.reverse_index, extra, 0)),
        radius=radius,
        xi_components=None if bonds.xi_components is None else tuple(put(xi[..., a]) for a in range(d)),
    )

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
    if scene.intact is not None:
        new = eqx.tree_at(lambda s: s.intact, new, put(_padded(scene.intact, extra, False)))

    ids = {id(a) for a in placed}
    replicated = NamedSharding(mesh, P())

    def place(leaf):
        if id(leaf) in ids or not isinstance(leaf, jax.Array) or not is_concrete(leaf):
            return leaf
        return jax.device_put(leaf, replicated)

    return jax.tree.map(place, new)
