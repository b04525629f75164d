"""The sharded grid stencil against one device, on forced CPU devices: the force of
``sharded_force`` on 1, 2 and 4, and the solves of a scene sharded by ``shard`` on 4 (static,
relaxation, Verlet with damage, a gradient through the static solve; the LPS force).

The device count of a JAX process is fixed when JAX starts, so the checks run in subprocesses
started with ``XLA_FLAGS=--xla_force_host_platform_device_count=4``; each prints one JSON line
that the tests read.
"""

import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest
from jax.sharding import Mesh

import gpd_jax as gpd

SCRIPT = r"""
import json
import sys
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh
import gpd_jax as gpd

def plate():
    # 13 x 9 nodes, Δx = 1 mm, m = 3.2 (reach 3), a hole of radius 2.5 mm: unoccupied nodes
    # inside the grid, and 13 planes do not divide into 2 or 4 slabs (the last slab is padded)
    p = gpd.geometry.grid([0, 0], [0.013, 0.009], 1e-3)
    x = np.asarray(p.x)
    keep = np.linalg.norm(x - [0.0065, 0.0045], axis=1) > 2.5e-3
    p = gpd.Particles(x[keep], np.asarray(p.volume)[keep], 1e-3)
    return gpd.Scene(p, gpd.stencil.build_bonds(p, 3.2e-3, path="stencil"), gpd.BondBased(E=2e11), 3e-3)

def box():
    # 9 x 5 x 4 nodes with a spherical cavity, m = 1.6 (reach 2); 9 planes: padded slabs too
    p = gpd.geometry.grid([0, 0, 0], [9, 5, 4], 1.0)
    x = np.asarray(p.x)
    keep = np.linalg.norm(x - [4.5, 2.5, 2], axis=1) > 1.2
    p = gpd.Particles(x[keep], np.asarray(p.volume)[keep], 1.0)
    return gpd.Scene(p, gpd.stencil.build_bonds(p, 1.6, path="stencil"), gpd.BondBased(E=1e9, plane="3d"), 1.6)

def rel(a, b):
    return float(jnp.max(jnp.abs(a - b)) / jnp.max(jnp.abs(b)))

data_of = eqx.filter_jit(lambda s: s.material.bond_data(s))
force = eqx.filter_jit(gpd.internal_force)
apply = eqx.filter_jit(lambda sf, u: sf(u))
on_grid = eqx.filter_jit(lambda sf, u: sf.from_grid(sf.grid_force(sf.to_grid(u))))

def grad_E(scene, u, w, mesh):
    # a scalar of the force differentiated in the Young's modulus (through the bond data); the
    # scene's layout stays concrete (closed over), the modulus is traced
    def objective(E):
        s = eqx.tree_at(lambda s: s.material.E, scene, E)
        if mesh is None:
            return jnp.sum(w * gpd.internal_force(u, s))
        return jnp.sum(w * gpd.distributed.sharded_force(scene, mesh, s.material.bond_data(s))(u))
    return float(jax.jit(jax.grad(objective))(scene.material.E))

grad_u = eqx.filter_jit(lambda f, u, w: jax.grad(lambda u: jnp.sum(w * f(u)))(u))

out = {"devices": jax.device_count()}
for name, scene in (("plate", plate()), ("box", box())):
    u = 1e-4 * jax.random.normal(jax.random.PRNGKey(0), scene.particles.x.shape)
    w = jax.random.normal(jax.random.PRNGKey(1), scene.particles.x.shape)
    data = data_of(scene)
    ref = force(u, scene, data)
    gu_ref = grad_u(lambda v: gpd.internal_force(v, scene, data), u, w)
    gE_ref = grad_E(scene, u, w, None)
    row = {"force": {}, "grid": {}, "grad_u": {}, "grad_E": {}}
    for p in (1, 2, 4):
        mesh = Mesh(np.array(jax.devices()[:p]), ("x",))
        sf = gpd.distributed.sharded_force(scene, mesh, data)
        row["force"][p] = rel(apply(sf, u), ref)
        if p > 1:
            row["grad_u"][p] = rel(grad_u(sf, u, w), gu_ref)
        if p == 4:
            row["grid"][p] = rel(on_grid(sf, u), ref)
            row["grad_E"][p] = abs(grad_E(scene, u, w, mesh) - gE_ref) / abs(gE_ref)
    # the compiled programs on 4 devices: the particle layout and the grid layout
    row["hlo"] = jax.jit(lambda v: sf(v)).lower(u).compile().as_text()
    row["hlo_grid"] = jax.jit(lambda v: sf.grid_force(v)).lower(sf.to_grid(u)).compile().as_text()
    row["grid_shape"] = list(sf.grid) + [u.shape[1]]
    out[name] = row
    print(name, {k: row[k] for k in ("force", "grid", "grad_u", "grad_E")}, file=sys.stderr, flush=True)
# 8 planes at reach 3 cannot be cut into 4 slabs of at least 3
p = gpd.geometry.grid([0, 0], [0.008, 0.004], 1e-3)
thin = gpd.Scene(p, gpd.stencil.build_bonds(p, 3.2e-3, path="stencil"), gpd.BondBased(E=2e11), 3e-3)
try:
    gpd.distributed.sharded_force(thin, Mesh(np.array(jax.devices()), ("x",)))
except ValueError as e:
    out["thin"] = str(e)
print(json.dumps(out))
"""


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

def rel(a, b):
    return float(jnp.max(jnp.abs(a - b)) / jnp.max(jnp.abs(b)))

def mesh(p):
    return Mesh(np.array(jax.devices()[:p]), ("x",))

def static(scene, grad):
    # the static solve and d(Σu)/dE through it (implicit function theorem, custom_linear_solve)
    def total(E):
        u = gpd.solve(eqx.tree_at(lambda s: s.material.E, scene, E), "static", rtol=1e-12).u
        return jnp.sum(u), u
    if not grad:
        return total(scene.material.E)[1], None
    (_, u), g = jax.value_and_grad(total, has_aux=True)(scene.material.E)
    return u, float(g)

def relax(scene):
    # a fixed number of relaxation steps (rtol out of reach), so both runs take the same iterations
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        sol = gpd.solve(scene, "relaxation", rtol=1e-15, max_steps=400, chunk=200)
    return sol.u, int(sol.iterations)

def verlet(scene):
    sol = gpd.solve(scene, "verlet", steps=40)
    return sol.u, sol.damage

out = {"devices": jax.device_count()}
# the plate with a hole: Δx = 1 mm, side 12 mm, hole radius 3 mm, m = 3 (reach 3), mirror clamp
# (ghosts, BiCGStab); a 12 x 15 grid, 12 planes along x: slabs of 6 and 3 planes
plate = gpd.scenes.plate_with_hole(dx=1e-3, side=0.012, radius=0.003, bonds="stencil")
u_ref, g_ref = static(plate, True)
r_ref, it_ref = relax(plate)
# on 4 devices (each compile of a solve costs tens of seconds: the force itself is checked on 1,
# 2 and 4 devices by the script above)
sharded = gpd.distributed.shard(plate, mesh(4))
u, g = static(sharded, True)
r, it = relax(sharded)
out["static"], out["grad_E"] = {4: rel(u, u_ref)}, {4: abs(g - g_ref) / abs(g_ref)}
out["relaxation"] = {4: rel(r, r_ref) if it == it_ref else float("inf")}
print(out["static"], out["grad_E"], out["relaxation"], file=sys.stderr, flush=True)
# the compiled sharded force: halo exchanges, no gather of u
hlo = jax.jit(lambda u: gpd.internal_force(u, sharded)).lower(u_ref).compile().as_text()
out["hlo"] = {"permutes": hlo.count("collective-permute-start") or hlo.count("collective-permute("),
              "all_gather": "all-gather" in hlo}

# Verlet with damage: a centre-cracked plate (12 x 18 grid) pulled apart by its grips, bonds breaking
crack = gpd.scenes.centre_crack(0.003, width=0.012, height=0.012, dx=1e-3, strain=0.02, bonds="stencil")
v_ref, phi_ref = verlet(crack)
out["damaged"] = int(jnp.sum(phi_ref > 0.05))
v, phi = verlet(gpd.distributed.shard(crack, mesh(4)))
out["verlet_damage"] = {4: max(rel(v, v_ref), float(jnp.max(jnp.abs(phi - phi_ref))))}
print(out["damaged"], out["verlet_damage"], file=sys.stderr, flush=True)

# LPS: three pair sums per force (dilatation, deviatoric sum, force state), each with its halo
lps = gpd.scenes.plate_with_hole(dx=1e-3, side=0.012, radius=0.003, model="lps", bonds="stencil")
w = 1e-6 * jax.random.normal(jax.random.PRNGKey(0), lps.particles.x.shape)
f_ref = jax.jit(lambda u: gpd.internal_force(u, lps))(w)
sharded = gpd.distributed.shard(lps, mesh(4))
f = jax.jit(lambda u: gpd.internal_force(u, sharded))
out["lps"] = rel(f(w), f_ref)
hlo = f.lower(w).compile().as_text()
out["lps_permutes"] = hlo.count("collective-permute-start") or hlo.count("collective-permute(")
print(json.dumps(out))
"""


def _run(script: str) -> dict:
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=4", "JAX_ENABLE_X64": "1",
           "JAX_PLATFORMS": "cpu", "GPD_JAX_COMPILATION_CACHE": "0"}
    done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=1200)
    assert done.returncode == 0, done.stderr[-4000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def sharded():
    return _run(SCRIPT)


@pytest.fixture(scope="module")
def solved():
    return _run(SOLVES)


SCENES = ("plate", "box")


@pytest.mark.slow
@pytest.mark.parametrize("name", SCENES)
def test_sharded_force_equals_the_single_device_force(sharded, name):
    assert sharded["devices"] == 4
    for layout in ("force", "grid"):
        for p, err in sharded[name][layout].items():
            assert err <= 1e-12, (name, layout, p, err)


@pytest.mark.slow
@pytest.mark.parametrize("name", SCENES)
def test_gradients_through_the_sharded_force_equal_the_single_device_ones(sharded, name):
    for what in ("grad_u", "grad_E"):
        for p, err in sharded[name][what].items():
            assert err <= 1e-12, (name, what, p, err)


@pytest.mark.slow
def test_slabs_thinner_than_the_halo_are_refused(sharded):
    assert "a slab needs at least reach = 3 planes: use at most 2 devices" in sharded["thin"]


def _all_gathers_of(hlo: str, dims) -> list[str]:
    """The all-gather instructions of ``hlo`` whose result has the shape ``dims``."""
    shape = "f64[" + ",".join(map(str, dims)) + "]"
    return [line for line in hlo.splitlines() if "all-gather" in line and shape in line.split("=")[1]]


@pytest.mark.slow
@pytest.mark.parametrize("name", SCENES)
def test_the_sharded_force_exchanges_halos_and_gathers_no_displacement(sharded, name):
    row = sharded[name]
    for hlo in (row["hlo"], row["hlo_grid"]):
        assert "collective-permute" in hlo
        assert not _all_gathers_of(hlo, row["grid_shape"])
    # the grid layout stays sharded: neighbour exchanges only, no gather or reduction over devices
    assert "all-gather" not in row["hlo_grid"] and "all-reduce" not in row["hlo_grid"]


def _small_scene(path="stencil"):
    p = gpd.geometry.grid([0, 0], [0.005, 0.004], 1e-3)
    return gpd.Scene(p, gpd.stencil.build_bonds(p, 2.2e-3, path=path), gpd.BondBased(E=2e11), 2e-3)


def test_sharded_force_rejects_what_it_cannot_shard():
    mesh = Mesh(np.array(jax.devices()[:1]), ("x",))
    with pytest.raises(ValueError, match="scene.bonds must be a GridStencil"):
        gpd.distributed.sharded_force(_small_scene("gather"), mesh)
    scene = _small_scene()
    lps = gpd.Scene(scene.particles, scene.bonds, gpd.StateBased(E=2e11, nu=0.3), 2e-3)
    with pytest.raises(ValueError, match="scene.material must be BondBased"):
        gpd.distributed.sharded_force(lps, mesh)
    with pytest.raises(ValueError, match=r"axis must be one of the mesh's axes \('x',\); got 'y'"):
        gpd.distributed.sharded_force(scene, mesh, axis="y")
    with pytest.raises(ValueError, match="num_processes must be an integer >= 1; got 0"):
        gpd.distributed.initialize("127.0.0.1:1", num_processes=0, process_id=0)
    with pytest.raises(ValueError, match=r"process_id must lie in \[0, 1\]"):
        gpd.distributed.initialize("127.0.0.1:1", num_processes=2, process_id=2)


@pytest.mark.slow
def test_solves_of_the_sharded_scene_equal_the_single_device_ones(solved):
    """Static, relaxation, Verlet with damage and d(Σu)/dE on 4 devices against one device."""
    assert solved["devices"] == 4
    for what in ("static", "grad_E", "relaxation", "verlet_damage"):
        assert solved[what], what
        for p, err in solved[what].items():
            assert err <= 1e-12, (what, p, err)
    assert solved["damaged"] >= 10  # bonds did break: the damage path was exercised


@pytest.mark.slow
def test_the_sharded_lps_force_equals_the_single_device_one(solved):
    assert solved["lps"] <= 1e-12
    assert solved["lps_permutes"] == 6  # three halo exchanges, each both ways


@pytest.mark.slow
def test_the_sharded_scene_exchanges_halos_and_gathers_nothing(solved):
    assert solved["hlo"]["permutes"] == 2 and not solved["hlo"]["all_gather"]


def test_shard_rejects_what_it_cannot_shard():
    mesh = Mesh(np.array(jax.devices()[:1]), ("x",))
    with pytest.raises(TypeError, match="scene must be a gpd_jax.Scene; got NeighbourList"):
        gpd.distributed.shard(_small_scene("gather").bonds, mesh)
    with pytest.raises(TypeError, match="mesh must be a jax.sharding.Mesh; got int"):
        gpd.distributed.shard(_small_scene(), 4)
    with pytest.raises(ValueError, match=r"axis must be one of the mesh's axes \('x',\); got 'y'"):
        gpd.distributed.shard(_small_scene(), mesh, axis="y")
