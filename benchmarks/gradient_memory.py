"""Peak memory and time of forward solves and of their gradients.

    python benchmarks/gradient_memory.py [--steps 1000 10000 50000] [--checkpoints 16]

Memory is XLA's own account of the compiled program (``compiled.memory_analysis()``: temporary
buffers plus arguments and outputs), which is what reverse mode inflates. Writes
benchmarks/results/gradient_memory.json.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import equinox as eqx
import jax


def measure(fn, x):
    compiled = jax.jit(fn).lower(x).compile()
    mem = compiled.memory_analysis()
    peak = mem.temp_size_in_bytes + mem.argument_size_in_bytes + mem.output_size_in_bytes
    jax.block_until_ready(compiled(x))
    t0 = time.perf_counter()
    jax.block_until_ready(compiled(x))
    return peak / 2**20, time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, nargs="+", default=[1000, 10_000, 50_000])
    ap.add_argument("--checkpoints", type=int, default=16, help="stored states of the binomial checkpointing rows")
    args = ap.parse_args()
    jax.config.update("jax_enable_x64", True)
    import gpd_jax as gpd

    rows = []
    plate = gpd.scenes.plate_with_hole(dx=5e-4)
    top = plate.sets["top"]
    f = lambda E: gpd.solvers.solve_static(eqx.tree_at(lambda s: s.material.E, plate, E), rtol=1e-10).u[top, 1].mean()
    for kind, fn in (("forward", f), ("gradient", jax.grad(f))):
        mb, s = measure(fn, plate.material.E)
        rows.append(dict(case="static, default plate", kind=kind, steps=None, peak_MiB=mb, time_s=s))
        print(f"static plate  {kind:8s}  peak {mb:9.1f} MiB  time {s:7.3f} s", flush=True)

    beam = gpd.scenes.cantilever(tip_load=[0.0, -1e5])
    tip = beam.sets["tip"]
    dt = 0.5 * float(gpd.stable_time_step(beam))
    for steps in args.steps:
        for checkpoints in (None, args.checkpoints):  # √steps chunks, or binomial checkpointing
            g = lambda E, n=steps, k=checkpoints: gpd.solvers.solve_verlet(
                eqx.tree_at(lambda s: s.material.E, beam, E), dt, n, checkpoints=k).u[tip, 1].mean()
            scheme = "sqrt(steps) chunks" if checkpoints is None else f"{checkpoints} binomial checkpoints"
            for kind, fn in (("forward", g), ("gradient", jax.grad(g))):
                mb, s = measure(fn, beam.material.E)
                rows.append(dict(case=f"verlet, {beam.particles.n} particles, {scheme}", kind=kind, steps=steps, peak_MiB=mb, time_s=s))
                print(f"verlet {steps:6d}  {scheme:26s} {kind:8s}  peak {mb:9.3f} MiB  time {s:7.3f} s", flush=True)
    out = pathlib.Path(__file__).parent / "results" / "gradient_memory.json"
    out.write_text(json.dumps(rows, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
