"""The sharded neighbour list (``shard`` of a scene with ``bonds="gather"``) against one device.

The host-side blocks are checked in process: every block's extended array, rebuilt from its
own particles and the rows its neighbours send, must give back the list's own neighbour table.
The solves run in a subprocess with four forced CPU devices (the device count of a JAX process
is fixed when JAX starts): the static solve and d(Σu)/dE through it, a relaxation of a fixed
number of steps and a Verlet run with damage on 1, 2 and 4 devices, the LPS force on 4, the
compiled force's collectives, and the same force with its halos left empty (which must differ).
"""


import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.sharding import Mesh

import _forced_devices as forced
import gpd_jax as gpd
from gpd_jax.distributed import _blocks

SOLVES = r"""
import json
import sys
import warnings
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec
import gpd_jax as gpd

def rel(a, b):
    return float(jnp.max(jnp.abs(a - b)) / jnp.max(jnp.abs(b)))

def mesh(p):
    return Mesh(np.array(jax.devices()[:p]), ("x",))

RELAX_STEPS, RELAX_CHUNK, VERLET_STEPS = 200, 100, 30

out = {"devices": jax.device_count()}
# the plate with a hole on the neighbour list: 148 particles (mirror ghosts included), δ = 3 mm
plate = gpd.scenes.plate_with_hole(dx=1e-3, side=0.012, radius=0.003, bonds="gather")
crack = gpd.scenes.centre_crack(0.003, width=0.012, height=0.012, dx=1e-3, strain=0.02, bonds="gather")
u_ref, g_ref = static(plate)
r_ref, it_ref = relax(plate)
v_ref, phi_ref = verlet(crack)
out["damaged"] = int(jnp.sum(phi_ref > 0.05))
for key in ("static", "grad_E", "relaxation", "verlet_damage", "blocks"):
    out[key] = {}
for p in (1, 2, 4):
    sharded = gpd.distributed.shard(plate, mesh(p))
    u, g = static(sharded)
    r, it = relax(sharded)
    v, phi = verlet(gpd.distributed.shard(crack, mesh(p)))
    out["static"][p], out["grad_E"][p] = rel(u, u_ref), abs(g - g_ref) / abs(g_ref)
    out["relaxation"][p] = rel(r, r_ref) if it == it_ref else float("inf")
    out["verlet_damage"][p] = max(rel(v, v_ref), float(jnp.max(jnp.abs(phi - phi_ref))))
    out["blocks"][p] = [sharded.bonds.block, sharded.bonds.halo]
    print(p, {k: out[k][p] for k in ("static", "grad_E", "relaxation", "verlet_damage", "blocks")}, file=sys.stderr,
          flush=True)

# the compiled force on 4 devices: halo exchanges, no gather of u; and with its halos left empty
# (every send list pointing at the padding row) the force must be wrong
w = 1e-6 * jax.random.normal(jax.random.PRNGKey(0), plate.particles.x.shape)
force = eqx.filter_jit(gpd.internal_force)
f_ref = force(w, plate)
hlo = jax.jit(lambda u: gpd.internal_force(u, sharded)).lower(w).compile().as_text()
shape = "f64[" + ",".join(map(str, w.shape)) + "]"
out["hlo"] = {"permutes": hlo.count("collective-permute-start") or hlo.count("collective-permute("),
              "all_gather_u": [line for line in hlo.splitlines() if "all-gather" in line and shape in line.split("=")[1]]}
b = sharded.bonds
empty = NamedSharding(b.mesh, PartitionSpec("x"))
blind = eqx.tree_at(lambda s: (s.bonds.send_up, s.bonds.send_down), sharded,
                    tuple(jax.device_put(jnp.full_like(a, b.block), empty) for a in (b.send_up, b.send_down)))
out["force_4"], out["no_halo_4"] = rel(force(w, sharded), f_ref), rel(force(w, blind), f_ref)

# LPS: three pair sums per force (dilatation, deviatoric sum, force state), each with its halo
lps = gpd.scenes.plate_with_hole(dx=1e-3, side=0.012, radius=0.003, model="lps", bonds="gather")
f_ref = jax.jit(lambda u: gpd.internal_force(u, lps))(w)
sharded = gpd.distributed.shard(lps, mesh(4))
f = jax.jit(lambda u: gpd.internal_force(u, sharded))
out["lps"] = rel(f(w), f_ref)
hlo = f.lower(w).compile().as_text()
out["lps_permutes"] = hlo.count("collective-permute-start") or hlo.count("collective-permute(")
# on 3 devices the last block is padded (148 = 3 x 50 - 2): the force and its gradient in u stay
# those of one device (the padding rows see finite values, their bonds masked off)
x = jax.random.normal(jax.random.PRNGKey(1), w.shape)
grad = eqx.filter_jit(lambda s, u: jax.grad(lambda u: jnp.sum(x * gpd.internal_force(u, s)))(u))
three = gpd.distributed.shard(lps, mesh(3))
out["lps_3"] = max(rel(force(w, three), f_ref), rel(grad(three, w), grad(lps, w)))
out["padding_3"] = 3 * three.bonds.block - lps.particles.n

# 7 particles in a row, bonds to 3 on each side: 4 blocks of 2 would reach two blocks on, 3 of 3 do not
x = np.stack([np.arange(7.0), np.zeros(7)], 1)
row = gpd.Particles(x, np.ones(7), 1.0)
bar = gpd.Scene(row, gpd.neighbours.build(row, 2.6), gpd.BondBased(E=1.0), 2.6)
try:
    gpd.distributed.shard(bar, mesh(4))
except ValueError as e:
    out["too_many"] = str(e)
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def solved():
    return forced.run(forced.SOLVES + SOLVES)


@pytest.mark.slow
def test_solves_of_the_sharded_gather_scene_equal_the_single_device_ones(solved):
    """Static, d(Σu)/dE, relaxation and Verlet with damage on 1, 2 and 4 devices against one."""
    assert solved["devices"] == 4
    for what in ("static", "grad_E", "relaxation", "verlet_damage"):
        assert sorted(solved[what]) == ["1", "2", "4"], what
        for p, err in solved[what].items():
            assert err <= 1e-12, (what, p, err)
    assert solved["damaged"] >= 10  # bonds did break: the damage path was exercised
    assert solved["force_4"] <= 1e-12


@pytest.mark.slow
def test_the_halo_carries_the_neighbouring_blocks(solved):
    # the blocks do need their neighbours' rows: with the halos left empty the force is wrong
    assert solved["no_halo_4"] > 1e-2
    assert solved["blocks"]["4"][1] >= 1


@pytest.mark.slow
def test_the_sharded_gather_lps_force_equals_the_single_device_one(solved):
    assert solved["lps"] <= 1e-12
    assert solved["padding_3"] == 2 and solved["lps_3"] <= 1e-12  # with a padded block, and d/du
    assert solved["lps_permutes"] == 6  # three halo exchanges, each both ways


@pytest.mark.slow
def test_the_sharded_gather_force_exchanges_halos_and_gathers_no_displacement(solved):
    assert solved["hlo"]["permutes"] == 2  # one exchange of (u, V), both ways
    assert not solved["hlo"]["all_gather_u"]


@pytest.mark.slow
def test_blocks_whose_bonds_pass_the_adjacent_blocks_are_refused(solved):
    assert "mesh axis 'x' has 4 devices" in solved["too_many"]
    assert "use at most 3 devices" in solved["too_many"]


def _cloud():
    # a jittered cloud of 6 x 5 particles, δ = 2.2 Δx (an irregular neighbour table)
    rng = np.random.default_rng(0)
    x = np.stack(np.meshgrid(np.arange(6.0), np.arange(5.0), indexing="ij"), -1).reshape(-1, 2)
    x = x + 0.2 * rng.uniform(-1, 1, x.shape)
    return gpd.Particles(x, np.ones(len(x)), 1.0)


@pytest.mark.parametrize("p", [1, 2, 3])  # 30 particles: blocks of 30, 15, 10
def test_every_block_rebuilds_its_neighbour_table_from_its_halos(p):
    bonds = gpd.neighbours.build(_cloud(), 2.2)
    index = np.asarray(bonds.index)
    n = index.shape[0]
    lay = _blocks(index, np.asarray(_cloud().x)[:, 0], p)
    b, h = lay.size, lay.halo
    own = lay.own.reshape(p, b)
    up, down = lay.up.reshape(p, h), lay.down.reshape(p, h)
    assert sorted(own.ravel()[own.ravel() < n]) == list(range(n))
    pad = np.append(own, np.full((p, 1), n), axis=1)  # row b: the padding of the send lists
    none = np.full(h, n)
    for q in range(p):
        # the particles of block q's extended array: own rows, rows from q − 1, from q + 1, nothing
        ext = np.concatenate([own[q], pad[q - 1][up[q - 1]] if q > 0 else none,
                              pad[q + 1][down[q + 1]] if q < p - 1 else none, [n]])
        mine = own[q] < n
        np.testing.assert_array_equal(ext[lay.local.reshape(p, b, -1)[q][mine]], index[own[q][mine]])


def test_a_padded_last_block_rebuilds_its_table_too():
    p = gpd.Particles(np.asarray(_cloud().x)[:-1], np.ones(29), 1.0)  # 29 particles: blocks of 15, 14 + 1 padding
    bonds = gpd.neighbours.build(p, 2.2)
    index = np.asarray(bonds.index)
    lay = _blocks(index, np.asarray(p.x)[:, 0], 2)
    own, local = lay.own.reshape(2, -1), lay.local.reshape(2, lay.size, -1)
    assert lay.size == 15 and own[1, -1] == 29 and np.all(local[1, -1] == lay.size + 2 * lay.halo)
    ext = np.concatenate([own[1], np.append(own[0], 29)[lay.up.reshape(2, -1)[0]], np.full(lay.halo, 29), [29]])
    np.testing.assert_array_equal(ext[local[1, :-1]], index[own[1, :-1]])


def test_blocks_thinner_than_the_horizon_are_not_laid_out():
    x = np.stack([np.arange(12.0), np.zeros(12)], 1)
    bonds = gpd.neighbours.build(gpd.Particles(x, np.ones(12), 1.0), 2.5)  # bonds reach 3 particles on
    assert _blocks(np.asarray(bonds.index), x[:, 0], 4) is not None  # blocks of 3
    assert _blocks(np.asarray(bonds.index), x[:, 0], 6) is None  # blocks of 2: bonds skip a block


def _cloud_scene():
    p = _cloud()
    return gpd.Scene(p, gpd.neighbours.build(p, 2.2), gpd.BondBased(E=1e9), 2.2)


@pytest.mark.slow
def test_the_one_device_gather_shard_gives_the_list_sums():
    # in process, on a one-device mesh: the block path (shard_map, no exchange) on its own
    scene = _cloud_scene()
    p = scene.particles
    sharded = gpd.distributed.shard(scene, Mesh(np.array(jax.devices()[:1]), ("x",)))
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    u = jax.random.normal(keys[0], p.x.shape)
    v = jax.random.uniform(keys[1], (p.n,))
    c = jax.random.normal(keys[2], scene.bonds.index.shape)

    @eqx.filter_jit
    def sums(bonds):
        pair = bonds.pair_sum(lambda pi, pj, b, xi, r: (pj[0] - pi[0]) * b[..., None] * pj[1][..., None] / r[..., None],
                              (u, v), c)
        return bonds.projection_sum(u, v, c), pair

    for got, ref in zip(sums(sharded.bonds), sums(scene.bonds)):
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * float(jnp.max(jnp.abs(ref))))


def test_shard_takes_a_gather_scene_and_rejects_bad_arguments():
    scene = _cloud_scene()
    mesh = Mesh(np.array(jax.devices()[:1]), ("x",))
    sharded = gpd.distributed.shard(scene, mesh)
    assert isinstance(sharded.bonds, gpd.distributed.ShardedNeighbours)
    assert (sharded.bonds.block, sharded.bonds.halo) == (scene.particles.n, 1)
    again = gpd.distributed.shard(sharded, mesh)  # a sharded scene shards again from its list
    assert again.bonds.block == sharded.bonds.block
    with pytest.raises(ValueError, match=r"axis must be one of the mesh's axes \('x',\); got 'y'"):
        gpd.distributed.shard(scene, mesh, axis="y")
    with pytest.raises(TypeError, match="mesh must be a jax.sharding.Mesh; got int"):
        gpd.distributed.shard(scene, 4)


def test_shard_with_xla_partition_pads_and_shards_the_particle_axis():
    scene = _cloud_scene()
    mesh = Mesh(np.array(jax.devices()[:1]), ("x",))
    sharded = gpd.distributed.shard(scene, mesh, partition="xla")
    assert isinstance(sharded.bonds, gpd.neighbours.NeighbourList)
    assert not isinstance(sharded.bonds, gpd.distributed.ShardedNeighbours)
    assert sharded.particles.n == scene.particles.n  # one device: nothing to pad
    assert sharded.particles.x.sharding.spec == jax.sharding.PartitionSpec("x")
    with pytest.raises(ValueError, match="partition must be 'halo' or 'xla'; got 'gspmd'"):
        gpd.distributed.shard(scene, mesh, partition="gspmd")
