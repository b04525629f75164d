"""XLA's automatic partitioning of a gather-path scene (``_xla_partition.partition``) against the
unsharded scene: the static solve and d(Σu)/dE through it, a relaxation, Verlet with damage, on
1, 2 and 4 forced CPU devices; the compiled static solve's collectives and per-device shapes; the
padding layout and the refused inputs on one device.

The device count of a JAX process is fixed when JAX starts, so the multi-device checks run in a
subprocess started with ``XLA_FLAGS=--xla_force_host_platform_device_count=4``; it prints one
JSON line that the tests read.
"""

import re

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.sharding import Mesh

import _forced_devices as forced
import gpd_jax as gpd
from gpd_jax._xla_partition import partition
from gpd_jax.solvers.multigrid import GridVCycle

SOLVES = r"""
import json
import sys
import warnings
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh
import gpd_jax as gpd
from gpd_jax._xla_partition import partition

def rel(a, b):
    return float(jnp.max(jnp.abs(a[: b.shape[0]] - b)) / jnp.max(jnp.abs(b)))

def ghosts(a, n):
    return float(jnp.max(jnp.abs(a[n:]))) if a.shape[0] > n else 0.0

RELAX_STEPS, RELAX_CHUNK, VERLET_STEPS = 400, 200, 40

out = {"devices": jax.device_count()}
for path in ("gather", "stencil"):
    res = out[path] = {"static": {}, "grad_E": {}, "relaxation": {}, "verlet": {}, "ghosts": {}, "shards": {}}
    # the plate with a hole (Δx = 1 mm, side 12 mm, hole radius 3 mm, m = 3, mirror clamp: BiCGStab)
    plate = gpd.scenes.plate_with_hole(dx=1e-3, side=0.012, radius=0.003, bonds=path)
    # Verlet with damage: a centre-cracked plate pulled apart by its grips, bonds breaking
    crack = gpd.scenes.centre_crack(0.003, width=0.012, height=0.012, dx=1e-3, strain=0.02, bonds=path)
    n, n_crack = plate.particles.n, crack.particles.n
    res["n"] = [n, n_crack]
    u_ref, g_ref = static(plate)
    r_ref, it_ref = relax(plate)
    v_ref, phi_ref = verlet(crack)
    res["damaged"] = int(jnp.sum(phi_ref > 0.05))
    for p in (1, 2, 4):
        mesh = Mesh(np.array(jax.devices()[:p]), ("x",))
        # N = 148 plate and 216 cracked-plate particles: multiples of 3 p and 5 p pad both with
        # ghosts on every mesh
        scene, cracked = partition(plate, mesh, multiple=3 * p), partition(crack, mesh, multiple=5 * p)
        u, g = static(scene)
        r, it = relax(scene)
        v, phi = verlet(cracked)
        res["static"][p], res["grad_E"][p] = rel(u, u_ref), abs(g - g_ref) / abs(g_ref)
        res["relaxation"][p] = rel(r, r_ref) if it == it_ref else float("inf")
        res["verlet"][p] = max(rel(v, v_ref), float(jnp.max(jnp.abs(phi[:n_crack] - phi_ref))))
        res["ghosts"][p] = max(ghosts(u, n), ghosts(r, n), ghosts(v, n_crack), ghosts(phi, n_crack))
        table = scene.bonds.index if path == "gather" else scene.bonds.mask
        res["shards"][p] = {"n_padded": scene.particles.n, "n_crack": cracked.particles.n,
                            "v": [list(s.data.shape) for s in v.addressable_shards],
                            "table": [list(s.data.shape) for s in table.addressable_shards]}
        print(path, p, res["static"][p], res["grad_E"][p], res["relaxation"][p], res["verlet"][p], file=sys.stderr,
              flush=True)
    # the compiled static solve on 4 devices
    arrays, rest = eqx.partition(scene, eqx.is_array)
    solve = jax.jit(lambda a: gpd.solve(eqx.combine(a, rest), "static", rtol=1e-12, checks=False).u)
    res["hlo"] = solve.lower(arrays).compile().as_text()
    res["u_shards"] = [list(s.data.shape) for s in solve(arrays).addressable_shards]
    res["capacity"] = int(scene.bonds.capacity)
    res["nodes"] = [int(plate.bonds.nodes), int(scene.bonds.nodes)] if path == "stencil" else None
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def solved():
    return forced.run(forced.SOLVES + SOLVES)


PATHS = ("gather", "stencil")


@pytest.mark.slow
@pytest.mark.parametrize("path", PATHS)
def test_solves_of_the_partitioned_scene_equal_the_unsharded_ones(solved, path):
    """Static, d(Σu)/dE, relaxation and Verlet with damage on 1, 2 and 4 devices against the
    unsharded scene on its N particles, on both bond paths; the ghost particles stay exactly at 0."""
    assert solved["devices"] == 4
    res = solved[path]
    for what in ("static", "grad_E", "relaxation", "verlet"):
        assert set(res[what]) == {"1", "2", "4"}, what
        for p, err in res[what].items():
            assert err <= 1e-12, (what, p, err)
    assert all(err == 0.0 for err in res["ghosts"].values()), res["ghosts"]
    assert res["damaged"] >= 10  # bonds did break: the damage path was exercised


@pytest.mark.slow
@pytest.mark.parametrize("path", PATHS)
def test_partitioned_arrays_are_held_in_blocks_of_the_particle_axis(solved, path):
    """The particle-axis arrays in blocks of N'/P rows; the stencil's (K, G') mask in blocks of
    G'/P nodes, G' a multiple of P beyond the grid's G nodes."""
    res = solved[path]
    n, k = res["n"][0], res["capacity"]
    for p, row in res["shards"].items():
        p = int(p)
        n_padded = row["n_padded"]
        assert n_padded % (3 * p) == 0 and n < n_padded < n + 3 * p
        assert row["n_crack"] % (5 * p) == 0 and res["n"][1] < row["n_crack"] < res["n"][1] + 5 * p
        assert row["v"] == [[row["n_crack"] // p, 2]] * p  # Verlet's displacements
        if path == "gather":
            assert row["table"] == [[n_padded // p, k]] * p
        else:
            g = len(row["table"]) * row["table"][0][1]  # G' of the plate's mask
            assert g % p == 0 and g > res["nodes"][0]
            assert row["table"] == [[k, g // p]] * p


@pytest.mark.slow
@pytest.mark.parametrize("path", PATHS)
def test_the_partitioned_static_solve_reduces_its_dot_products_across_devices(solved, path):
    res = solved[path]
    hlo = res["hlo"]
    assert "all-reduce" in hlo  # the Krylov dot products and norms
    n_padded = res["shards"]["4"]["n_padded"]
    block = n_padded // 4
    assert res["u_shards"] == [[block, 2]] * 4
    # the per-device program's parameters are blocks: (N'/4, K) tables on the gather path,
    # the (K, G'/4) mask on the stencil; no parameter holds the whole particle or node axis
    entry = hlo[hlo.index("ENTRY"):]
    params = re.findall(r"(\w+\[[\d,]*\])\{?[^ ]*\s*parameter\(", entry) or re.findall(r"= (\w+\[[\d,]*\])[^=]*parameter\(", entry)
    k = res["capacity"]
    table = f"s32[{block},{k}]" if path == "gather" else f"pred[{k},{res['nodes'][1] // 4}]"
    assert table in params, params
    assert not any(f"[{n_padded}," in s or s.endswith(f"[{n_padded}]") for s in params), params
    if path == "stencil":
        assert f"pred[{k},{res['nodes'][1]}]" not in params, params


def _scene(bonds="gather"):
    p = gpd.geometry.grid([0, 0], [0.005, 0.004], 1e-3)
    dirichlet = [gpd.scene.Dirichlet(np.flatnonzero(np.asarray(p.x)[:, 0] < 1e-3))]
    load = [gpd.scene.BodyForce(np.flatnonzero(np.asarray(p.x)[:, 0] > 4e-3), jnp.array([1e6, 0.0]))]
    return gpd.Scene(p, gpd.stencil.build_bonds(p, 2.2e-3, path=bonds), gpd.BondBased(E=2e11), 2e-3,
                     dirichlet=dirichlet, loads=load, sets={"left": np.arange(4)})


def test_partition_pads_the_particle_axis_with_fixed_bondless_ghosts():
    scene = _scene()
    n = scene.particles.n  # 20
    mesh = Mesh(np.array(jax.devices()[:1]), ("x",))
    padded = partition(scene, mesh, multiple=8)
    m = padded.particles.n
    assert (n, m) == (20, 24)
    b = padded.bonds
    assert b.index.shape == (m, scene.bonds.capacity)
    index = np.asarray(b.index)
    # the scene's bonds keep their neighbours; their empty slots and the ghosts' hold the sentinel N'
    np.testing.assert_array_equal(np.asarray(b.mask), index < m)
    np.testing.assert_array_equal(index[:n], np.where(np.asarray(scene.bonds.mask), scene.bonds.index, m))
    assert not np.asarray(b.mask)[n:].any()
    assert np.all(np.asarray(b.length) > 0)
    assert np.all(np.asarray(padded.particles.volume) > 0)
    assert np.asarray(padded.fixed)[n:].all() and not np.asarray(padded.prescribed)[n:].any()
    assert not np.asarray(padded.body_force)[n:].any() and not np.asarray(padded.force)[n:].any()
    np.testing.assert_array_equal(np.asarray(padded.ghost_source)[n:], np.arange(n, m))
    assert int(padded.sets["left"].max()) < n
    # the ghosts' positions lie outside the body and apart from each other
    x = np.asarray(padded.particles.x)
    assert np.all(x[n:, 0] > x[:n, 0].max()) and len({tuple(r) for r in x[n:]}) == m - n
    # the force on the scene's particles is the unpadded one; on the ghosts 0
    u = 1e-6 * jax.random.normal(jax.random.PRNGKey(0), (m, 2))
    force = eqx.filter_jit(gpd.internal_force)
    f = force(u, padded)
    np.testing.assert_allclose(f[:n], force(u[:n], scene), rtol=1e-12, atol=0)
    assert not np.asarray(f[n:]).any()
    # every array of the particle axis is sharded along the mesh axis, the others replicated
    assert b.index.sharding.spec == jax.sharding.PartitionSpec("x")
    assert padded.material.E.sharding.spec == jax.sharding.PartitionSpec()


def test_partition_puts_the_stencil_ghosts_on_a_node_out_of_every_bond_reach():
    """The grid stencil padded: the node axis G' a multiple of the count and past G + max|step|,
    every ghost on node G' − 1 with no bond and no occupied node within any offset; the
    projection sum (the bond-based force) on the scene's particles is the unpadded one, on the
    ghosts exactly 0 (the solves with ghosts: the slow subprocess tests)."""
    scene = _scene("stencil")
    n, b0 = scene.particles.n, scene.bonds
    mesh = Mesh(np.array(jax.devices()[:1]), ("x",))
    padded = partition(scene, mesh, multiple=8)
    b, m = padded.bonds, padded.particles.n
    assert (n, m) == (20, 24) and type(b) is gpd.GridStencil
    g, reach = b.nodes, max(abs(s) for s in b.steps)
    assert g % 8 == 0 and g >= b0.nodes + reach + 1
    mask = np.asarray(b.mask)
    np.testing.assert_array_equal(mask[:, : b0.nodes], b0.mask)
    assert not mask[:, b0.nodes:].any()
    cell = np.asarray(b.cell)
    np.testing.assert_array_equal(cell[:n], b0.cell)
    assert np.all(cell[n:] == g - 1)
    grid = np.asarray(b.particle_of_node)
    occupied = np.flatnonzero(grid < m)
    np.testing.assert_array_equal(np.sort(grid[occupied]), np.arange(n))  # the ghosts occupy no node
    assert grid.size >= b._base + g + reach
    assert np.all(np.abs(b._base + g - 1 - occupied) > reach)
    # the projection sum with unmasked coefficients: it masks by the far node's occupancy alone
    u = 1e-6 * jax.random.normal(jax.random.PRNGKey(0), (m, 2))
    c = jnp.linspace(1.0, 2.0, b.capacity)[:, None]
    proj = eqx.filter_jit(lambda bonds, u, v: bonds.projection_sum(u, v, c))
    p = proj(b, u, padded.particles.volume)
    np.testing.assert_allclose(p[:n], proj(b0, u[:n], scene.particles.volume), rtol=1e-12, atol=0)
    assert not np.asarray(p[n:]).any()
    assert b.mask.sharding.spec == jax.sharding.PartitionSpec(None, "x")
    assert b.cell.sharding.spec == jax.sharding.PartitionSpec("x")


@pytest.mark.slow
def test_the_grid_multigrid_of_a_padded_stencil_drops_the_ghosts():
    """The V-cycle of the grid multigrid preconditioner on the padded stencil: the ghosts' node
    lies outside its grid (``grid_nodes`` = prod(shape)), their residual is dropped, and the
    scene's particles get the unpadded scene's correction."""
    scene = _scene("stencil")
    n = scene.particles.n
    padded = partition(scene, Mesh(np.array(jax.devices()[:1]), ("x",)), multiple=8)
    b = padded.bonds
    np.testing.assert_array_equal(np.asarray(b.grid_nodes())[n:], np.prod(b.shape))
    np.testing.assert_array_equal(b.grid_nodes()[:n], scene.bonds.grid_nodes())
    r = jax.random.normal(jax.random.PRNGKey(1), (padded.particles.n, 2))
    cycle = eqx.filter_jit(lambda bonds, fixed, r: GridVCycle(bonds, fixed)(r))
    np.testing.assert_array_equal(cycle(b, padded.fixed, r)[:n], cycle(scene.bonds, scene.fixed, r[:n]))


def test_partition_keeps_the_in_jit_checks():
    """A non-finite modulus swapped into the partitioned scene under jit trips the solver's
    eqx.error_if check of the state."""
    scene = partition(_scene(), Mesh(np.array(jax.devices()[:1]), ("x",)), multiple=8)
    run = eqx.filter_jit(lambda s, E: gpd.solve(eqx.tree_at(lambda s: s.material.E, s, E), "relaxation",
                                                max_steps=20, chunk=10).u)
    with pytest.raises(Exception, match="the relaxation blew up"):
        jax.block_until_ready(run(scene, jnp.nan))


def test_partition_rejects_what_it_cannot_partition():
    mesh = Mesh(np.array(jax.devices()[:1]), ("x",))
    with pytest.raises(ValueError, match=r"scene.bonds must be a NeighbourList \(bonds='gather'\) or a GridStencil "
                       r"\(bonds='stencil'\) for partition; got ShardedStencil"):
        partition(gpd.distributed.shard(_scene("stencil"), mesh), mesh)
    with pytest.raises(TypeError, match="mesh must be a jax.sharding.Mesh; got int"):
        partition(_scene(), 4)
    with pytest.raises(ValueError, match=r"axis must be one of the mesh's axes \('x',\); got 'y'"):
        partition(_scene(), mesh, axis="y")
    with pytest.raises(ValueError, match="multiple must be a positive integer; got 0"):
        partition(_scene(), mesh, multiple=0)
    with pytest.raises(TypeError, match="scene must be a gpd_jax.Scene; got str"):
        partition("plate", mesh)
    scene = _scene()
    lps = gpd.Scene(scene.particles, scene.bonds, gpd.StateBased(E=2e11, nu=0.3), 2e-3)
    with pytest.raises(ValueError, match=r"scene.material must be BondBased to pad the particle axis \(N = 20 is not a "
                       r"multiple of 8\)"):
        partition(lps, mesh, multiple=8)
    assert partition(lps, mesh, multiple=4).particles.n == 20  # no padding: any material
