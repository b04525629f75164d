"""Several devices: halo bytes, time per step, memory per particle per device, and a projection
to a 3-D scene of 10^8 particles on 8 GPUs.

    PYTHONPATH=$PWD python benchmarks/sharding.py [--repeat 5] [--steps 50] [--gather-only]

The measurements run in a subprocess started with eight forced CPU devices
(``XLA_FLAGS=--xla_force_host_platform_device_count=8``; the device count of a JAX process is
fixed when JAX starts). The forced devices share the machine's cores, so the times show the
overhead of the slabs and their exchanges, not a speed-up.

1. Halo bytes per force evaluation of the slab decomposition (:mod:`gpd_jax.distributed`): the
   grid (X, n_1, ...) cut along X into P slabs; every slab sends its first and its last
   ``reach`` planes of (u, V) (d + 1 float64 per node) to its neighbours, so one evaluation
   moves 2 (P − 1) reach n_1 ... (d + 1) 8 bytes in all and at most 2 reach n_1 ... (d + 1) 8
   bytes out of one device. Counted analytically for 2-D and 3-D grids and P = 1, 2, 4, 8, and
   checked against the operands of the collective-permutes in the compiled program of
   ``ShardedForce.grid_force`` (the grid layout: no other collective) on the forced devices.
   The particle layout (``ShardedForce.__call__`` and the scenes of ``shard``) adds one
   all-reduce (``psum``) of the force (N, d) per evaluation: its operand bytes are read from the
   compiled program too.
2. Time per force evaluation on 1, 2, 4 forced devices (grid layout and particle layout, median
   of ``--repeat`` calls) and per Verlet step of the plate with a hole solved through
   ``gpd.distributed.shard`` (``--steps`` and 2 ``--steps`` steps, the difference over
   ``--steps``: leaves out the solve's set-up; minimum wall and process CPU times of
   ``--repeat`` runs). Beside them ``gpd.internal_force(u, scene, data)`` on one device
   (the bond data computed once, as the sharded force holds its coefficients).
3. Memory per particle per device: the bytes of each sharded array's shard on device 0
   (``addressable_shards``), summed over the arrays of a ``ShardedForce`` and of a scene from
   ``shard``, over the particles per device N / P.
4. The projection of one Verlet step of a 3-D bond-based scene of 10^8 particles (δ = 3Δx,
   K = 122 bond slots per node) on 8 GPUs of 80 GB, from stated bandwidths (the dict
   ``ASSUMED``) and the counts above; and whether its arrays fit in 80 GB per GPU.
5. Both bond paths of the plate with a hole (``--plate-dx``) on one device and sharded on 1, 2,
   4 devices: the grid stencil's slabs and the neighbour list's particle blocks through
   ``gpd.distributed.shard``, and XLA's automatic partitioning of the gather path
   (``gpd_jax._xla_partition.partition``, where that module exists): time per force evaluation
   and per Verlet step, the bytes of the compiled force's collectives, and the blocks' size and
   halo rows. ``--gather-only`` measures this table alone and replaces it in ``--out``.

Writes benchmarks/results/sharding.json. Timings on a shared machine are noisy.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import time
from pathlib import Path

#: the grids of the halo counts (nodes per axis; δ = 3Δx, reach 3)
GRIDS = {2: [(64, 64), (256, 256), (1024, 1024), (10_000, 10_000)], 3: [(24, 24, 24), (64, 64, 64), (200, 200, 200), (464, 464, 464)]}
#: the grids the compiled programs are checked and timed on
MEASURED = {2: [(48, 48), (96, 96)], 3: [(24, 12, 12), (32, 16, 16)]}  # X >= 8 slabs x reach 3
SHARDS = (1, 2, 4, 8)
TIMED = (1, 2, 4)
#: the horizon ratio δ/Δx and the stencil's bond radius (a little over δ: the nodes at exactly 3Δx)
M, RADIUS = 3.0, 3.015
#: the projection's assumptions
ASSUMED = {
    "particles": 1e8,
    "gpus": 8,
    "gpu_memory_GB": 80,
    "hbm_GBs": 3350.0,  # H100 SXM HBM3 bandwidth [GB/s]
    "nvlink_GBs": 450.0,  # NVLink 4, per direction per GPU [GB/s] (8 GPUs in one node)
    "infiniband_GBs": 25.0,  # one 200 Gb/s InfiniBand link per GPU [GB/s] (GPUs in several nodes)
    "latency_s": 10e-6,  # per exchange (two neighbours, both directions at once)
    # bytes a bond slot moves through memory per force evaluation in the stencil's loop over
    # the K slots: its coefficient c_k (8), the neighbour's (u, V) slice (8 (d + 1)), u_i (8 d)
    # and the force accumulator read and written (16 d): 8 (4 d + 2) = 112 in 3-D. The lower
    # bound: the coefficient alone (the rest stays in cache)
    "bytes_per_slot": 112,
    "bytes_per_slot_min": 8,
    # per-particle vectors of a Verlet step, replicated on every device in the particle layout:
    # u, v, f (force), prescribed, body force, mass/volume, fixed mask (counted as 8 d + ...)
    "replicated_vectors": 7,
}


def slots(dim: int, radius: float = RADIUS) -> int:
    """Bond slots K of the grid stencil: the nonzero offsets o with |o| <= radius."""
    import numpy as np

    r = int(radius)
    o = np.stack(np.meshgrid(*[np.arange(-r, r + 1)] * dim, indexing="ij"), -1).reshape(-1, dim)
    n = np.linalg.norm(o, axis=1)
    return int(np.count_nonzero((n > 0) & (n <= radius)))


def halo_bytes(grid, shards: int, reach: int = 3, itemsize: int = 8) -> dict:
    """Halo bytes of one force evaluation: in all and the most out of one device."""
    dim = len(grid)
    plane = 1
    for n in grid[1:]:
        plane *= n
    one = reach * plane * (dim + 1) * itemsize  # reach planes of (u, V) one way across one cut
    return {"total": 2 * (shards - 1) * one, "per_device": (2 if shards > 2 else shards - 1) * one, "per_cut_one_way": one}


# ------------------------------------------------------------------------------------ worker
def _collectives(hlo: str) -> dict:
    """Bytes of the operands of the collective-permutes and all-reduces of a compiled program
    (each instruction's result shape; its source-target pairs for the permutes)."""
    sizes = {"f64": 8, "f32": 4, "s32": 4, "pred": 1}
    out = {"collective_permute_bytes": 0, "collective_permutes": 0, "all_reduce_bytes": 0, "all_gathers": 0,
           "all_gather_bytes": 0}
    for line in hlo.splitlines():
        if "=" not in line:
            continue
        rhs = line.split("=", 1)[1]
        op = re.search(r"\b(collective-permute|all-reduce|all-gather)(-start)?\(", rhs)
        if not op:
            continue
        kind = op.group(1)
        shapes = re.findall(r"(f64|f32|s32|pred)\[([\d,]*)\]", rhs.split(op.group(0))[0])
        if not shapes:
            continue
        dtype, dims = shapes[-1] if kind != "collective-permute" or op.group(2) is None else shapes[0]
        n = 1
        for s in filter(None, dims.split(",")):
            n *= int(s)
        nbytes = n * sizes[dtype]
        if kind == "collective-permute":
            pairs = re.search(r"source_target_pairs=\{((?:\{\d+,\d+\},?)*)\}", rhs)
            count = len(re.findall(r"\{\d+,\d+\}", pairs.group(1))) if pairs else 1
            out["collective_permute_bytes"] += nbytes * count
            out["collective_permutes"] += 1
        elif kind == "all-reduce":
            out["all_reduce_bytes"] += nbytes
        else:
            out["all_gathers"] += 1
            out["all_gather_bytes"] += nbytes
    return out


def _box(grid, dx=1.0):
    import numpy as np

    import gpd_jax as gpd

    p = gpd.geometry.grid([0.0] * len(grid), [n * dx for n in grid], dx)
    assert tuple(int(round(v)) for v in np.ptp(np.asarray(p.x), axis=0) / dx + 1) == tuple(grid)
    material = gpd.BondBased(E=1e9, plane="3d") if len(grid) == 3 else gpd.BondBased(E=1e9)
    return gpd.Scene(p, gpd.stencil.build_bonds(p, RADIUS * dx, path="stencil"), material, M * dx)


def worker(args) -> dict:
    import equinox as eqx
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np
    from jax.sharding import Mesh

    import gpd_jax as gpd

    sys.path.insert(0, str(Path(__file__).parent))
    from _timing import shard_bytes, timed

    if args.verlet_only:
        return _verlet(args)
    if args.gather_only:
        return _gather(args)
    grid_force = eqx.filter_jit(lambda sf, g: sf.grid_force(g))
    particle_force = eqx.filter_jit(lambda sf, u: sf(u))
    single = eqx.filter_jit(gpd.internal_force)
    bond_data = eqx.filter_jit(lambda s: s.material.bond_data(s))
    rows, memory = [], []
    for dim, grids in MEASURED.items():
        for grid in grids:
            scene = _box(grid)
            n = int(scene.particles.n)
            u = 1e-4 * jax.random.normal(jax.random.PRNGKey(0), scene.particles.x.shape)
            data = bond_data(scene)
            ref = single(u, scene, data)
            _, t_single = timed(single, u, scene, data, repeat=args.repeat)
            for p in SHARDS:
                mesh = Mesh(np.array(jax.devices()[:p]), ("x",))
                sf = gpd.distributed.sharded_force(scene, mesh)
                g = sf.to_grid(u)
                hlo = jax.jit(lambda v: sf.grid_force(v)).lower(g).compile().as_text()  # noqa: B023
                hlo_particles = jax.jit(lambda v: sf(v)).lower(u).compile().as_text()  # noqa: B023
                row = {"dim": dim, "grid": list(grid), "particles": n, "shards": p, "reach": sf.reach,
                       "slots": len(sf.offsets), "analytic": halo_bytes(sf.grid, p, sf.reach),
                       "grid_layout": _collectives(hlo), "particle_layout": _collectives(hlo_particles)}
                if p in TIMED:
                    err = float(jnp.max(jnp.abs(particle_force(sf, u) - ref)) / jnp.max(jnp.abs(ref)))
                    _, row["grid_force_s"] = timed(grid_force, sf, g, repeat=args.repeat)
                    _, row["particle_force_s"] = timed(particle_force, sf, u, repeat=args.repeat)
                    row["single_device_force_s"], row["rel_diff"] = t_single, err
                    sharded = gpd.distributed.shard(scene, mesh)
                    memory.append({"dim": dim, "grid": list(grid), "particles": n, "shards": p,
                                   "sharded_force_bytes_per_particle": shard_bytes(sf) / (n / p),
                                   "shard_scene_bytes_per_particle": shard_bytes(sharded) / (n / p),
                                   "scene_bytes_per_particle": shard_bytes(scene) / n})
                rows.append(row)
                print(f"{dim}-D {grid} P={p}: permute {row['grid_layout']['collective_permute_bytes']} B "
                      f"(analytic {row['analytic']['total']}), all-reduce {row['particle_layout']['all_reduce_bytes']} B",
                      file=sys.stderr, flush=True)
    return {"rows": rows, "memory": memory, **_verlet(args), **_gather(args)}


def _verlet(args) -> dict:
    """The Verlet step of the plate with a hole through shard() on 1, 2, 4 devices: the minimum
    wall and process CPU times of ``--repeat`` runs of S and 2S steps, their difference over S."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from jax.sharding import Mesh

    import gpd_jax as gpd

    plate = gpd.scenes.plate_with_hole(dx=args.plate_dx, bonds="stencil")
    dt = 0.5 * float(gpd.stable_time_step(plate))
    verlet = []
    for p in TIMED:
        mesh = Mesh(np.array(jax.devices()[:p]), ("x",))
        scene = gpd.distributed.shard(plate, mesh)
        wall, cpu = {}, {}
        for s in (args.steps, 2 * args.steps):
            jax.block_until_ready(gpd.solve(scene, "verlet", dt=dt, steps=s, progress=False).u)  # compile
            runs = []
            for _ in range(args.repeat):
                t0, c0 = time.perf_counter(), time.process_time()
                jax.block_until_ready(gpd.solve(scene, "verlet", dt=dt, steps=s, progress=False).u)
                runs.append((time.perf_counter() - t0, time.process_time() - c0))
            wall[s], cpu[s] = min(r[0] for r in runs), min(r[1] for r in runs)
        s = args.steps
        verlet.append({"shards": p, "particles": int(plate.particles.n), "bonds": int(plate.bonds.n_bonds), "steps": s,
                       "step_s": (wall[2 * s] - wall[s]) / s, "cpu_step_s": (cpu[2 * s] - cpu[s]) / s})
        print(f"Verlet P={p}: {1e3 * verlet[-1]['step_s']:.3f} ms per step ({1e3 * verlet[-1]['cpu_step_s']:.3f} ms CPU)",
              file=sys.stderr, flush=True)
    base = gpd.solve(plate, "verlet", dt=dt, steps=args.steps, progress=False).u
    mesh = Mesh(np.array(jax.devices()[:4]), ("x",))
    on4 = gpd.solve(gpd.distributed.shard(plate, mesh), "verlet", dt=dt, steps=args.steps, progress=False).u
    check = float(jnp.max(jnp.abs(on4 - base)) / jnp.max(jnp.abs(base)))
    return {"verlet": verlet, "verlet_rel_diff_4": check, "plate_dx": args.plate_dx, "devices": jax.device_count(),
            "jax": jax.__version__}


def _step_s(scene, dt, steps, repeat):
    """Wall and process CPU time per Verlet step: the minima of ``repeat`` runs of S and 2S
    steps, their difference over S (the solve's set-up left out)."""
    import jax

    import gpd_jax as gpd

    wall, cpu = {}, {}
    for s in (steps, 2 * steps):
        jax.block_until_ready(gpd.solve(scene, "verlet", dt=dt, steps=s, progress=False).u)  # compile
        runs = []
        for _ in range(repeat):
            t0, c0 = time.perf_counter(), time.process_time()
            jax.block_until_ready(gpd.solve(scene, "verlet", dt=dt, steps=s, progress=False).u)
            runs.append((time.perf_counter() - t0, time.process_time() - c0))
        wall[s], cpu[s] = min(r[0] for r in runs), min(r[1] for r in runs)
    return (wall[2 * steps] - wall[steps]) / steps, (cpu[2 * steps] - cpu[steps]) / steps


def _gather(args) -> dict:
    """The plate with a hole on both bond paths, on one device and sharded on 1, 2, 4 devices:
    the grid stencil's slabs and the neighbour list's particle blocks (``shard``), and, where
    :mod:`gpd_jax._xla_partition` exists, XLA's automatic partitioning of the gather path
    (``partition``: every particle-axis array sharded, GSPMD's collectives). Per layout: time per
    force evaluation (the compiled ``internal_force`` with the bond data given, median of
    ``--repeat``), per Verlet step
    (as :func:`_verlet`), the collectives of the compiled force, and for the blocks their size
    and halo rows (the bytes of one force's exchange: 2 (P − 1) H (d + 1) 8)."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp
    import numpy as np
    from jax.sharding import Mesh, NamedSharding
    from jax.sharding import PartitionSpec as P

    import gpd_jax as gpd

    sys.path.insert(0, str(Path(__file__).parent))
    from _timing import timed

    try:
        from gpd_jax._xla_partition import partition
    except ImportError:  # the automatic partitioning is timed where the module exists
        partition = None
    rows = []
    for bonds in ("stencil", "gather"):
        plate = gpd.scenes.plate_with_hole(dx=args.plate_dx, bonds=bonds)
        n, d = plate.particles.x.shape
        u = 1e-6 * jax.random.normal(jax.random.PRNGKey(0), (n, d))
        dt = 0.5 * float(gpd.stable_time_step(plate))
        ref = None
        variants = [("one device", 1, None)] + [("shard", p, "shard") for p in TIMED]
        if bonds == "gather" and partition is not None:
            variants += [("xla partition", p, "xla") for p in TIMED]
        for layout, p, how in variants:
            mesh = Mesh(np.array(jax.devices()[:p]), ("x",))
            scene = {None: plate, "shard": lambda: gpd.distributed.shard(plate, mesh),  # noqa: B023
                     "xla": lambda: partition(plate, mesh)}[how]  # noqa: B023
            scene = scene if how is None else scene()
            m = int(scene.particles.x.shape[0])
            w = u if m == n else jnp.zeros((m, d), u.dtype).at[:n].set(u)
            if how == "xla":  # the solver state follows the particle blocks
                w = jax.device_put(w, NamedSharding(mesh, P("x")))
            # the force with the bond data given (computed once, as the solvers do), the scene's
            # arrays passed in (not embedded as constants)
            arrays, static = eqx.partition(scene, eqx.is_array)
            data = eqx.filter_jit(lambda s: s.material.bond_data(s))(scene)
            compiled = jax.jit(lambda v, a, c: gpd.internal_force(v, eqx.combine(a, static), c)  # noqa: B023
                               ).lower(w, arrays, data).compile()
            f = compiled(w, arrays, data)[:n]
            ref = f if ref is None else ref
            _, force_s = timed(compiled, w, arrays, data, repeat=args.repeat)
            step_s, cpu_step_s = _step_s(scene, dt, args.steps, args.repeat)
            row = {"bonds": bonds, "layout": layout, "shards": p, "particles": n, "rows": m,
                   "bonds_count": int(plate.bonds.n_bonds), "force_s": force_s, "step_s": step_s,
                   "cpu_step_s": cpu_step_s, "rel_diff": float(jnp.max(jnp.abs(f - ref)) / jnp.max(jnp.abs(ref))),
                   "collectives": _collectives(compiled.as_text())}
            if isinstance(scene.bonds, gpd.distributed.ShardedNeighbours):
                b = scene.bonds
                row.update(block=b.block, halo_rows=b.halo, halo_bytes=2 * (p - 1) * b.halo * (d + 1) * 8)
            rows.append(row)
            print(f"{bonds} {layout} P={p}: force {1e3 * force_s:.3f} ms, Verlet step {1e3 * step_s:.3f} ms, "
                  f"{row['collectives']}", file=sys.stderr, flush=True)
    return {"gather": {"plate_dx": args.plate_dx, "xla_partition": partition is not None, "rows": rows},
            "jax": jax.__version__}


# -------------------------------------------------------------------------------- projection
def projection(measured: dict) -> dict:
    """Time per Verlet step of a 10^8-particle 3-D bond-based cube on 8 GPUs, term by term."""
    a = ASSUMED
    n, p, d = a["particles"], a["gpus"], 3
    side = round(n ** (1 / 3))
    k = slots(3)
    per_gpu = n / p
    compute = per_gpu * k * a["bytes_per_slot"] / (a["hbm_GBs"] * 1e9)
    compute_min = per_gpu * k * a["bytes_per_slot_min"] / (a["hbm_GBs"] * 1e9)
    halo = halo_bytes((side, side, side), p)["per_device"]
    psum = 2 * (p - 1) / p * n * d * 8  # a ring all-reduce of the force (N, d): bytes out of each GPU
    terms = []
    for link, bw in (("NVLink (one node)", a["nvlink_GBs"]), ("InfiniBand (8 nodes)", a["infiniband_GBs"])):
        t_halo = halo / (bw * 1e9) + a["latency_s"]  # the bytes out of one GPU at its bandwidth per direction
        t_psum = psum / (bw * 1e9) + a["latency_s"] * 2 * (p - 1)
        terms.append({"network": link, "bandwidth_GBs": bw, "compute_s": compute, "compute_min_s": compute_min,
                      "halo_bytes_per_gpu": halo, "halo_s": t_halo, "psum_bytes_per_gpu": psum, "psum_s": t_psum,
                      "grid_layout_step_s": compute + t_halo, "particle_layout_step_s": compute + t_halo + t_psum})
    # memory per GPU: the grid layout keeps everything in slabs (coefficients K per node, u, v,
    # f, V and the slab's halo); ShardedForce's particle layout adds replicated (N, d) vectors;
    # shard()'s ShardedStencil keeps the bond data (K, G) replicated
    slab_nodes = per_gpu
    coefficients = k * slab_nodes * 8
    grid_state = slab_nodes * (3 * d + 1) * 8 + 2 * 3 * side * side * (d + 1) * 8
    replicated = a["replicated_vectors"] * n * d * 8
    bond_data_replicated = k * n * (8 + 1)  # one float64 and the mask per slot and node
    memory = {"coefficients_GB": coefficients / 1e9, "grid_layout_state_GB": grid_state / 1e9,
              "grid_layout_GB": (coefficients + grid_state) / 1e9,
              "particle_layout_GB": (coefficients + grid_state + replicated) / 1e9,
              "replicated_bond_data_GB": bond_data_replicated / 1e9,
              "shard_scene_GB": (bond_data_replicated + replicated) / 1e9}
    per_particle = [r for r in measured.get("memory", []) if r["dim"] == 3]
    if per_particle:  # the measured bytes per particle per device at the largest 3-D grid, P = 4
        r = max((r for r in per_particle if r["shards"] == 4), key=lambda r: r["particles"])
        memory["measured_sharded_force_B_per_particle_P4"] = r["sharded_force_bytes_per_particle"]
        memory["measured_shard_scene_B_per_particle_P4"] = r["shard_scene_bytes_per_particle"]
    memory["fits_grid_layout"] = memory["grid_layout_GB"] < a["gpu_memory_GB"]
    memory["fits_particle_layout"] = memory["particle_layout_GB"] < a["gpu_memory_GB"]
    memory["fits_shard_scene"] = memory["shard_scene_GB"] < a["gpu_memory_GB"]
    # for comparison: the bond slots per second of the grid-layout force on one forced CPU device, largest 3-D grid
    cpu = [r for r in measured.get("rows", []) if r["dim"] == 3 and r["shards"] == 1 and "grid_force_s" in r]
    cpu_rate = None
    if cpu:
        r = max(cpu, key=lambda r: r["particles"])
        cpu_rate = r["particles"] * r["slots"] / r["grid_force_s"]
    return {"assumed": a, "side": side, "slots": k, "particles_per_gpu": per_gpu, "terms": terms, "memory": memory,
            "gpu_slot_rate": a["hbm_GBs"] * 1e9 / a["bytes_per_slot"], "cpu_slot_rate_measured": cpu_rate}


def main(argv=None):
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--plate-dx", type=float, default=1e-3)
    parser.add_argument("--verlet-only", action="store_true",
                        help="measure the Verlet rows only and replace them in --out (the other rows kept)")
    parser.add_argument("--gather-only", action="store_true",
                        help="measure the plate's rows on both bond paths only (the 'gather' table) and replace them in --out")
    parser.add_argument("--project", action="store_true",
                        help="recompute the projection (ASSUMED) from the measurements already in --out, measuring nothing")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "sharding.json"))
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    if args.worker:
        print(json.dumps(worker(args)))
        return 0
    if args.project:
        out = json.loads(Path(args.out).read_text())
        out["projection"] = projection(out)
        Path(args.out).write_text(json.dumps(out, indent=1))
        _print(out)
        return 0
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=8", "JAX_PLATFORMS": "cpu",
           "GPD_JAX_COMPILATION_CACHE": "0", "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    t0 = time.perf_counter()
    cmd = [sys.executable, __file__, "--worker", "--repeat", str(args.repeat), "--steps", str(args.steps),
           "--plate-dx", str(args.plate_dx)] + (["--verlet-only"] if args.verlet_only else []) + (
           ["--gather-only"] if args.gather_only else [])
    done = subprocess.run(cmd, env=env, stdout=subprocess.PIPE, text=True)
    if done.returncode:
        return done.returncode
    measured = json.loads(done.stdout.strip().splitlines()[-1])
    command = "python benchmarks/sharding.py " + " ".join(sys.argv[1:] if argv is None else argv)
    commands = {"command": command}
    if args.verlet_only or args.gather_only:
        old = json.loads(Path(args.out).read_text())
        commands = {**old["meta"], "command_verlet" if args.verlet_only else "command_gather": command}
        measured = {**{k: v for k, v in old.items() if k not in ("meta", "halo", "projection")}, **measured}
    load = {"load_average": list(os.getloadavg()), "wall_s": time.perf_counter() - t0}
    if args.gather_only:  # the other rows keep their run's load; this run's is the gather table's
        load = {"load_average": old["meta"]["load_average"], "wall_s": old["meta"]["wall_s"],
                "load_average_gather": load["load_average"], "wall_s_gather": load["wall_s"]}
    commands = {k: commands[k] for k in ("command", "command_verlet", "command_gather") if k in commands}
    halo = [{"dim": len(g), "grid": list(g), "shards": p, **halo_bytes(g, p)} for dim, grids in GRIDS.items()
            for g in grids for p in SHARDS]
    for r in measured["rows"]:
        r["hlo_matches_analytic"] = r["grid_layout"]["collective_permute_bytes"] == r["analytic"]["total"]
    out = {"meta": {**commands, "forced_cpu_devices": 8, "cpu_count": os.cpu_count(), "platform": platform.platform(),
                    "jax": measured["jax"], **load,
                    "note": "the forced CPU devices share the machine's cores (2 here, shared with other jobs): the "
                            "times show the overhead of the slabs and their exchanges, not a speed-up"},
           "halo": halo, **measured, "projection": projection(measured)}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1))
    _print(out)
    return 0


def _print(out: dict) -> None:
    measured = out  # the rows of the worker and the projection
    print(f"{'grid':>16} {'P':>2} {'halo B (analytic)':>18} {'HLO permute B':>14} {'all-reduce B':>13} {'grid f [ms]':>11} "
          f"{'particle f [ms]':>15}")
    for r in measured["rows"]:
        print(f"{'x'.join(map(str, r['grid'])):>16} {r['shards']:>2} {r['analytic']['total']:>18} "
              f"{r['grid_layout']['collective_permute_bytes']:>14} {r['particle_layout']['all_reduce_bytes']:>13} "
              f"{1e3 * r.get('grid_force_s', float('nan')):>11.3f} {1e3 * r.get('particle_force_s', float('nan')):>15.3f}")
    for r in measured["verlet"]:
        print(f"Verlet step, plate with a hole ({r['particles']} particles), P = {r['shards']}: {1e3 * r['step_s']:.3f} ms")
    if "gather" in out:
        print(f"{'bonds':>8} {'layout':>14} {'P':>2} {'force [ms]':>10} {'Verlet step [ms]':>16} {'permute B':>10} "
              f"{'all-reduce B':>12} {'all-gather B':>12} {'rel. diff':>9}")
        for r in out["gather"]["rows"]:
            c = r["collectives"]
            print(f"{r['bonds']:>8} {r['layout']:>14} {r['shards']:>2} {1e3 * r['force_s']:>10.3f} {1e3 * r['step_s']:>16.3f} "
                  f"{c['collective_permute_bytes']:>10} {c['all_reduce_bytes']:>12} {c.get('all_gather_bytes', 0):>12} "
                  f"{r['rel_diff']:>9.1e}")
    pr = out["projection"]
    for t in pr["terms"]:
        print(f"10^8 particles on 8 GPUs, {t['network']}: compute {1e3 * t['compute_s']:.1f} ms (>= {1e3 * t['compute_min_s']:.1f}), "
              f"halo {1e3 * t['halo_s']:.2f} ms, psum {1e3 * t['psum_s']:.1f} ms; step {1e3 * t['grid_layout_step_s']:.1f} ms "
              f"(grid layout), {1e3 * t['particle_layout_step_s']:.1f} ms (particle layout)")
    print(json.dumps(pr["memory"]))


if __name__ == "__main__":
    sys.exit(main())
