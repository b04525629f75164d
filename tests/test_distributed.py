"""The sharded grid stencil against one device, on forced CPU devices: the force of
``sharded_force`` on 1, 2 and 4 devices, the LPS force of a scene sharded by ``shard`` on 4, and
the solves of the sharded plate on 1, 2 and 4 (static, d(Σu)/dE through it, relaxation, Verlet
with damage), each against the unsharded scene.

The device count of a JAX process is fixed when JAX starts, so the checks run in subprocesses
started with ``XLA_FLAGS=--xla_force_host_platform_device_count=4``. Three of them start
together and each prints one JSON line that the tests read: the forces (:data:`SCRIPT`), the
unsharded solves with those on one device, and those on two and four devices (:data:`SOLVES`);
the solutions come back as arrays and are compared here. Compilation dominates their time
(every solve compiles anew on every mesh), so the subprocesses compile with XLA's backend
optimisation level 0 (``--xla_backend_optimization_level=0``: no LLVM optimisation passes,
IEEE arithmetic as at the default level) and each solve is one compiled program.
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
        # one compiled program per layout, run and read: the force and its HLO
        run = jax.jit(lambda v, sf=sf: sf(v)).lower(u).compile()
        row["force"][p] = rel(run(u), ref)
        if p > 1:
            row["grad_u"][p] = rel(grad_u(sf, u, w), gu_ref)
        if p == 4:
            run_grid = jax.jit(lambda g, sf=sf: sf.grid_force(g)).lower(sf.to_grid(u)).compile()
            row["grid"][p] = rel(sf.from_grid(run_grid(sf.to_grid(u))), ref)
            row["grad_E"][p] = abs(grad_E(scene, u, w, mesh) - gE_ref) / abs(gE_ref)
            # the compiled programs on 4 devices: the particle layout and the grid layout
            row["hlo"], row["hlo_grid"] = run.as_text(), run_grid.as_text()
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
# a scene sharded by shard with the LPS model: three pair sums per force (dilatation,
# deviatoric sum, force state), each with its halo exchange, on 4 devices
lps = gpd.scenes.plate_with_hole(dx=1e-3, side=0.012, radius=0.003, model="lps", bonds="stencil")
w = 1e-6 * jax.random.normal(jax.random.PRNGKey(0), lps.particles.x.shape)
f_ref = jax.jit(lambda u: gpd.internal_force(u, lps))(w)
sharded = gpd.distributed.shard(lps, Mesh(np.array(jax.devices()), ("x",)))
f = jax.jit(lambda u: gpd.internal_force(u, sharded)).lower(w).compile()
out["lps"] = rel(f(w), f_ref)
hlo = f.as_text()
out["lps_permutes"] = hlo.count("collective-permute-start") or hlo.count("collective-permute(")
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

@eqx.filter_jit
def static(scene):
    # the static solve and d(Σu)/dE through it (implicit function theorem, custom_linear_solve),
    # one compiled program for both
    def total(E):
        u = gpd.solve(eqx.tree_at(lambda s: s.material.E, scene, E), "static", rtol=1e-12).u
        return jnp.sum(u), u
    (_, u), g = jax.value_and_grad(total, has_aux=True)(scene.material.E)
    return u, g

def relax(scene):
    # a fixed number of relaxation steps (rtol out of reach), so every run takes the same iterations
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return gpd.solve(scene, "relaxation", rtol=1e-15, max_steps=400, chunk=200)

# the plate with a hole: Δx = 1 mm, side 12 mm, hole radius 3 mm, m = 3 (reach 3), mirror clamp
# (ghosts, BiCGStab); a 12 x 15 grid, 12 planes along x: slabs of 12, 6 and 3 planes
plate = gpd.scenes.plate_with_hole(dx=1e-3, side=0.012, radius=0.003, bonds="stencil")
# Verlet with damage: a centre-cracked plate (12 x 18 grid) pulled apart by its grips, bonds
# breaking; 36 = 6² steps, checkpointed chunks of 6 with no remainder (one scan body to compile)
crack = gpd.scenes.centre_crack(0.003, width=0.012, height=0.012, dx=1e-3, strain=0.02, bonds="stencil")
out = {"devices": jax.device_count(), "solves": {}}
for p in map(int, sys.argv[1].split(",")):  # device counts; 0: the unsharded scene
    mesh = Mesh(np.array(jax.devices()[:p]), ("x",))
    scene, cracked = (plate, crack) if p == 0 else (gpd.distributed.shard(plate, mesh), gpd.distributed.shard(crack, mesh))
    u, g = static(scene)
    relaxed = relax(scene)
    dynamic = gpd.solve(cracked, "verlet", steps=36)
    out["solves"][p] = {"static": np.asarray(u).tolist(), "grad_E": float(g), "relaxation": np.asarray(relaxed.u).tolist(),
                        "iterations": int(relaxed.iterations), "verlet": np.asarray(dynamic.u).tolist(),
                        "damage": np.asarray(dynamic.damage).tolist()}
    print(p, "devices solved", file=sys.stderr, flush=True)
    if p == 4:
        # the compiled sharded force: halo exchanges, no gather of u
        hlo = jax.jit(lambda u: gpd.internal_force(u, scene)).lower(u).compile().as_text()
        out["hlo"] = {"permutes": hlo.count("collective-permute-start") or hlo.count("collective-permute("),
                      "all_gather": "all-gather" in hlo}
print(json.dumps(out))
"""

#: the subprocesses' device count, and XLA's backend optimisation level 0 (compile time)
ENV = {"XLA_FLAGS": "--xla_force_host_platform_device_count=4 --xla_backend_optimization_level=0", "JAX_ENABLE_X64": "1",
       "JAX_PLATFORMS": "cpu", "GPD_JAX_COMPILATION_CACHE": "0"}

#: the subprocesses: a script and its arguments
RUNS = {"forces": (SCRIPT,), "solves_0_1": (SOLVES, "0,1"), "solves_2_4": (SOLVES, "2,4")}


@pytest.fixture(scope="module")
def runs():
    """The JSON line of every subprocess of :data:`RUNS`, all started together."""
    pipes = dict(stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    procs = {name: subprocess.Popen([sys.executable, "-c", *args], env={**os.environ, **ENV}, **pipes)
             for name, args in RUNS.items()}
    try:
        done = {name: p.communicate(timeout=1200) for name, p in procs.items()}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
    for name, p in procs.items():
        assert p.returncode == 0, (name, done[name][1][-4000:])
    return {name: json.loads(out.strip().splitlines()[-1]) for name, (out, _) in done.items()}


@pytest.fixture(scope="module")
def sharded(runs):
    return runs["forces"]


@pytest.fixture(scope="module")
def solved(runs):
    """The solves on 0 (unsharded), 1, 2 and 4 devices, and the HLO of the force on 4."""
    first, second = runs["solves_0_1"], runs["solves_2_4"]
    assert first["devices"] == second["devices"] == 4
    return {"solves": {**first["solves"], **second["solves"]}, "hlo": second["hlo"]}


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


def _rel(a, b) -> float:
    """max |a − b| / max |b|."""
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape, (a.shape, b.shape)
    return float(np.abs(a - b).max() / np.abs(b).max())


def solve_errors(solved: dict, devices: int) -> dict:
    """The relative differences of the solves on ``devices`` devices from the unsharded ones:
    the static u, d(Σu)/dE, the relaxed u, Verlet's u, and the damage (absolute; it lies in [0, 1])."""
    ref, got = solved["solves"]["0"], solved["solves"][str(devices)]
    assert got["iterations"] == ref["iterations"]  # the same relaxation steps
    return {"static": _rel(got["static"], ref["static"]), "grad_E": _rel(got["grad_E"], ref["grad_E"]),
            "relaxation": _rel(got["relaxation"], ref["relaxation"]), "verlet": _rel(got["verlet"], ref["verlet"]),
            "damage": float(np.abs(np.subtract(got["damage"], ref["damage"])).max())}


@pytest.mark.slow
@pytest.mark.parametrize("devices", [1, 2, 4])
def test_solves_of_the_sharded_scene_equal_the_single_device_ones(solved, devices):
    """Static, d(Σu)/dE, relaxation and Verlet with damage on 1, 2 and 4 devices against the
    unsharded scene (1 device: the slab code with no neighbour)."""
    errors = solve_errors(solved, devices)
    print(f"\n{devices} devices:", {what: f"{err:.1e}" for what, err in errors.items()})
    for what, err in errors.items():
        assert err <= 1e-12, (what, devices, err)


@pytest.mark.slow
def test_the_verlet_run_breaks_bonds(solved):
    # the damage path was exercised: bonds broke in the unsharded run (and so in the sharded ones)
    assert np.sum(np.asarray(solved["solves"]["0"]["damage"]) > 0.05) >= 10


@pytest.mark.slow
def test_the_sharded_lps_force_equals_the_single_device_one(sharded):
    assert sharded["lps"] <= 1e-12
    assert sharded["lps_permutes"] == 6  # three halo exchanges, each both ways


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


def test_the_static_solve_of_a_sharded_unrolling_stencil_traces():
    # a stencil whose own static solve applies the unrolled force as its operator (at least
    # STATIC_MIN_NODES nodes): the sharded scene linearises its force instead, which shard_map
    # can transpose; equality with one device is checked on 1, 2 and 4 devices by the solves above
    plate = gpd.scenes.plate_with_hole(dx=5e-4, bonds="stencil")
    assert plate.bonds.unrolls
    sharded = gpd.distributed.shard(plate, Mesh(np.array(jax.devices()[:1]), ("x",)))
    u = jax.eval_shape(lambda: gpd.solve(sharded, "static", rtol=1e-10).u)
    assert u.shape == plate.particles.x.shape
