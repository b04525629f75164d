"""Both bond paths on several devices: XLA's automatic partitioning against ``shard()``'s
particle blocks and grid slabs, in memory per device, collectives and time.

    PYTHONPATH=$PWD python benchmarks/sharding_xla.py [--dx 5e-4] [--repeat 5] [--steps 100] [--paths gather stencil]

The plate with a hole on the gather path (``bonds="gather"``) and on the grid stencil
(``bonds="stencil"``) laid out three ways on 1, 2 and 4 forced CPU devices
(``XLA_FLAGS=--xla_force_host_platform_device_count=4``, in a subprocess: the device count of a
JAX process is fixed when JAX starts):

- ``xla``: :func:`gpd_jax._xla_partition.partition`, every particle-axis array sharded in blocks
  of N'/P particles (on the stencil also the (K, G') bond arrays in blocks of G'/P nodes) and
  XLA's sharding propagation deciding the collectives;
- ``blocks``: :func:`gpd_jax.distributed.shard` (on the gather path the particles sorted into
  blocks, each with its halo rows; on the stencil the grid cut into slabs with halo planes; bond
  sums under ``shard_map``, a ``psum`` of the force; the particle-layout vectors and the bond
  data replicated, as in every scene of ``shard``);
- ``none``: the scene itself on one device, the reference of the force.

Per layout and device count: bytes per particle per device of the scene (each array's shard on
device 0, ``addressable_shards``, over N/P) and of the compiled static solve and Verlet run
(``compiled.memory_analysis()``: arguments, temporaries and outputs per device, over N/P); the
collectives (all-gather, all-reduce, collective-permute, all-to-all, reduce-scatter) in the
compiled force and static solve, counted in the HLO text; time per force (the compiled
``internal_force``, bond data computed once, median of ``--repeat`` calls) and per Verlet step
(``--steps`` and 2 ``--steps`` steps, their difference over ``--steps``, minimum of ``--repeat``
runs). The forced devices share the machine's cores (2 on the reference host, shared with
other work), so the times show the overhead of each layout, not a speed-up.

Writes benchmarks/results/sharding_xla.json and prints a table.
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

DEVICES = (1, 2, 4)
COLLECTIVES = ("all-gather", "all-reduce", "collective-permute", "all-to-all", "reduce-scatter")


def collectives(hlo: str) -> dict:
    """The number of each collective instruction in a compiled program's text."""
    return {k: len(re.findall(rf"= [^=]*\b{k}(?:-start)?\(", hlo)) for k in COLLECTIVES}


def memory(compiled) -> dict:
    m = compiled.memory_analysis()
    return {"argument": int(m.argument_size_in_bytes), "temp": int(m.temp_size_in_bytes),
            "output": int(m.output_size_in_bytes)}


def worker(args) -> dict:
    import jax

    jax.config.update("jax_enable_x64", True)
    rows, sizes = [], {}
    for path in args.paths:
        rows += path_rows(args, path, sizes)
    return {"rows": rows, "dx": args.dx, "sizes": sizes, "particles": sizes[args.paths[0]]["particles"],
            "steps": args.steps, "repeat": args.repeat, "devices": jax.device_count(), "jax": jax.__version__}


def path_rows(args, path: str, sizes: dict) -> list:
    """The rows of one bond path: every layout on 1, 2 and 4 devices."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp
    import numpy as np
    from jax.sharding import Mesh, NamedSharding
    from jax.sharding import PartitionSpec as P

    import gpd_jax as gpd
    from gpd_jax._xla_partition import partition

    sys.path.insert(0, str(Path(__file__).parent))
    from _timing import shard_bytes, timed

    plate = gpd.scenes.plate_with_hole(dx=args.dx, bonds=path)
    n, d = plate.particles.x.shape
    sizes[path] = {"particles": int(n), "bonds": int(plate.bonds.n_bonds), "capacity": int(plate.bonds.capacity)}
    if path == "stencil":
        sizes[path]["nodes"] = int(plate.bonds.nodes)
    dt = 0.5 * float(gpd.stable_time_step(plate))
    u = 1e-6 * jax.random.normal(jax.random.PRNGKey(0), (n, d))
    ref = None
    rows = []
    for p in DEVICES:
        mesh = Mesh(np.array(jax.devices()[:p]), ("x",))
        for layout in ("none", "xla", "blocks") if p == 1 else ("xla", "blocks"):
            scene = {"none": lambda: plate, "xla": lambda: partition(plate, mesh),  # noqa: B023
                     "blocks": lambda: gpd.distributed.shard(plate, mesh)}[layout]()  # noqa: B023
            m = int(scene.particles.x.shape[0])
            arrays, rest = eqx.partition(scene, eqx.is_array)  # the scene enters as arguments, not constants
            data = jax.jit(lambda a: (s := eqx.combine(a, rest)).material.bond_data(s))(arrays)  # noqa: B023
            w = jnp.zeros((m, d), u.dtype).at[:n].set(u)
            w = jax.device_put(w, NamedSharding(mesh, P("x") if layout == "xla" else P()))
            force = jax.jit(lambda a, k, v: gpd.internal_force(v, eqx.combine(a, rest), k)).lower(arrays, data, w).compile()  # noqa: B023
            f = np.asarray(force(arrays, data, w))[:n]
            ref = f if ref is None else ref
            _, force_s = timed(force, arrays, data, w, repeat=args.repeat)
            static = jax.jit(lambda a: gpd.solve(eqx.combine(a, rest), "static", rtol=1e-10, checks=False).u)  # noqa: B023
            row = {"path": path, "layout": layout, "shards": p, "particles": n, "rows": m,
                   "rel_diff": float(np.max(np.abs(f - ref)) / np.max(np.abs(ref))),
                   "scene_bytes_per_particle": shard_bytes(scene) / (n / p),
                   "force_collectives": collectives(force.as_text()), "force_s": force_s}
            try:  # a layout whose static solve does not compile keeps its other rows, with the error
                static = static.lower(arrays).compile()
                row.update(static_memory=memory(static), static_collectives=collectives(static.as_text()))
            except Exception as error:  # noqa: BLE001
                row["static_error"] = f"{type(error).__name__}: {str(error)[:300]}"
            verlet = {}
            for s in (args.steps, 2 * args.steps):
                run = jax.jit(lambda a, s=s: gpd.solve(eqx.combine(a, rest), "verlet", dt=dt, steps=s,  # noqa: B023
                                                       checks=False).u).lower(arrays).compile()
                jax.block_until_ready(run(arrays))
                times = []
                for _ in range(args.repeat):
                    t0, c0 = time.perf_counter(), time.process_time()
                    jax.block_until_ready(run(arrays))
                    times.append((time.perf_counter() - t0, time.process_time() - c0))
                verlet[s] = (min(t[0] for t in times), min(t[1] for t in times))
                if s == args.steps:
                    row["verlet_memory"] = memory(run)
                    row["verlet_collectives"] = collectives(run.as_text())
            s = args.steps
            row["step_s"] = (verlet[2 * s][0] - verlet[s][0]) / s
            row["cpu_step_s"] = (verlet[2 * s][1] - verlet[s][1]) / s
            for key in ("static_memory", "verlet_memory"):
                if key in row:
                    row[key + "_per_particle"] = sum(row[key].values()) / (n / p)
            rows.append(row)
            print(f"{path} {layout} P={p}: force {1e3 * force_s:.3f} ms, step {1e3 * row.get('step_s', float('nan')):.3f} ms, "
                  f"scene {row['scene_bytes_per_particle']:.0f} B/particle, static {row.get('static_collectives')}",
                  file=sys.stderr, flush=True)
    return rows


def table(out: dict) -> str:
    lines = [f"plate with a hole, dx = {out['dx']} m, N = {out['particles']}, load {out.get('load', '?')}",
             f"{'path':8} {'layout':8} {'P':>2} {'rows':>6} {'scene B/p':>10} {'static B/p':>11} {'verlet B/p':>11} {'force ms':>9} "
             f"{'step ms':>8}  static solve: gather/reduce/permute  force: gather/reduce/permute"]
    for r in out["rows"]:
        sc, fc = r.get("static_collectives", dict.fromkeys(COLLECTIVES, -1)), r["force_collectives"]
        lines.append(
            f"{r.get('path', 'gather'):8} {r['layout']:8} {r['shards']:>2} {r['rows']:>6} {r['scene_bytes_per_particle']:>10.0f} "
            f"{r.get('static_memory_per_particle', float('nan')):>11.0f} {r.get('verlet_memory_per_particle', float('nan')):>11.0f} "
            f"{1e3 * r['force_s']:>9.3f} {1e3 * r.get('step_s', float('nan')):>8.3f}  "
            f"{sc['all-gather']:>4}/{sc['all-reduce']:>3}/{sc['collective-permute']:>3}"
            f"{'':26}{fc['all-gather']:>3}/{fc['all-reduce']:>3}/{fc['collective-permute']:>3}")
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dx", type=float, default=5e-4)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--paths", nargs="+", default=["gather", "stencil"], choices=["gather", "stencil"])
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "sharding_xla.json"))
    args = parser.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(args)))
        return
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=4", "JAX_PLATFORMS": "cpu"}
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    cmd = [sys.executable, __file__, "--worker", "--dx", str(args.dx), "--repeat", str(args.repeat), "--steps", str(args.steps),
           "--paths", *args.paths]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if done.returncode:
        sys.exit(done.stderr[-4000:])
    out = json.loads(done.stdout.strip().splitlines()[-1])
    out.update(load=round((load + os.getloadavg()[0]) / 2, 2), cpus=os.cpu_count(), machine=platform.machine(),
               wall_s=round(time.perf_counter() - t0, 1))
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    print(table(out))


if __name__ == "__main__":
    main()
