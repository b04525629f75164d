"""Overhead of the progress bar on the default relaxation run (`gpd-jax plate-hole --method relaxation`).

    PYTHONPATH=$PWD python benchmarks/progress_overhead.py [--dx 5e-4] [--repeats 3]

Compiles the relaxation solve with and without ``progress`` (two compiled variants: progress
is a static option), then times each ``--repeats`` times, alternating, after compilation.
The bar is drawn to stderr (forced on). Prints a table and writes
benchmarks/results/progress_overhead.json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

from gpd_jax import scenes, solve


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--dx", type=float, default=5e-4)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args(argv)
    scene = scenes.plate_with_hole(args.dx)
    times = {False: [], True: []}
    cpu = {False: [], True: []}  # process CPU time: less sensitive than wall time to other jobs on a shared machine
    iterations = {}
    for flag in (False, True):  # compile both
        iterations[flag] = int(jax.block_until_ready(solve(scene, "relaxation", progress=flag)).iterations)
    for _ in range(args.repeats):
        for flag in (False, True):
            t0, c0 = time.perf_counter(), time.process_time()
            jax.block_until_ready(solve(scene, "relaxation", progress=flag).u)
            times[flag].append(time.perf_counter() - t0)
            cpu[flag].append(time.process_time() - c0)
    off, on = min(times[False]), min(times[True])
    # the host side alone: one update of an open bar (drawn to /dev/null), per call
    import io as _io

    from gpd_jax import progress

    calls = 2000
    with progress.bar("probe", enabled=True) as b:
        b.fp = _io.StringIO()
        t0 = time.perf_counter()
        for k in range(calls):
            progress.update(k, 1e-3)
        per_call = (time.perf_counter() - t0) / calls
    n_callbacks = -(-iterations[False] // 200)
    result = {"dx": args.dx, "particles": scene.particles.n, "iterations": iterations[False], "chunk": 200,
              "time_off_s": times[False], "time_on_s": times[True], "best_off_s": off, "best_on_s": on,
              "overhead_percent": 100 * (on - off) / off, "cpu_off_s": cpu[False], "cpu_on_s": cpu[True],
              "cpu_overhead_percent": 100 * (min(cpu[True]) - min(cpu[False])) / min(cpu[False]), "host_update_s": per_call, "callbacks_per_solve": n_callbacks,
              "host_bound_percent": 100 * n_callbacks * per_call / off}
    print(f"\nplate with a hole, Δx = {args.dx * 1e3:g} mm, {scene.particles.n} particles, relaxation, "
          f"{iterations[False]} iterations (chunks of 200)")
    print(f"{'progress':<10}{'best [s]':>10}{'all [s]':>30}")
    for flag in (False, True):
        print(f"{flag!s:<10}{min(times[flag]):>10.3f}{[round(t, 3) for t in times[flag]]!s:>30}")
    print(f"overhead of the bar: {result['overhead_percent']:+.2f} % wall (best of {args.repeats}), "
          f"{result['cpu_overhead_percent']:+.2f} % CPU time (best: {min(cpu[False]):.3f} s off, {min(cpu[True]):.3f} s on)")
    print(f"host cost of one update {1e6 * per_call:.1f} µs × {n_callbacks} callbacks per solve = "
          f"{result['host_bound_percent']:.4f} % of the solve")
    out = Path(__file__).parent / "results" / "progress_overhead.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
