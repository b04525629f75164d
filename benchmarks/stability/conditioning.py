"""Conditioning of the static solve: Krylov iterations, final residual and error against FEM for
Δx from 1 mm down, in float32 and float64 (the plate with a hole, bond-based, m = 3, rigid clamp).

    python benchmarks/stability/conditioning.py [--dx 1e-3 5e-4 2.5e-4 1.25e-4]

float32 runs in a child process without jax_enable_x64 (everything float32); rtol is 1e-8 in
float64 and 1e-5 in float32 (the solver warns when float32 cannot reach a requested rtol).
Writes benchmarks/results/stability_conditioning.json.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
import warnings


def run(dtype: str, dxs):
    import jax

    jax.config.update("jax_enable_x64", dtype == "float64")
    import numpy as np
    from common import fem_reference, jittered_plate, plate_error

    import gpd_jax as gpd

    ref = fem_reference()
    rows = []
    for dx in dxs:
        scene = jittered_plate(dx, 3.0, 0.0, dtype=dtype)
        rtol = 1e-8 if dtype == "float64" else 1e-5
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                sol = jax.block_until_ready(gpd.solve(scene, "static", rtol=rtol, max_steps=20_000 if dtype == "float64" else 2_000))
        except FloatingPointError as err:  # e.g. a float32 Krylov breakdown: reported, not silent
            rows.append(dict(dtype=dtype, dx_mm=dx * 1e3, particles=int(scene.particles.n), rtol=rtol,
                             outcome=f"FloatingPointError: {str(err)[:120]}", error_l2=float("nan")))
            continue
        wall = time.perf_counter() - t0
        rows.append(dict(dtype=str(sol.u.dtype), dx_mm=dx * 1e3, particles=int(scene.particles.n), rtol=rtol,
                         iterations=int(sol.iterations), residual=float(sol.residual), converged=bool(sol.converged),
                         error_l2=plate_error(scene, sol, ref), warned=bool(caught), wall_s=wall))
        print(rows[-1], file=sys.stderr)
    del np
    return rows


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dx", type=float, nargs="+", default=[1e-3, 5e-4, 2.5e-4])
    ap.add_argument("--child", default=None)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(run(args.child, args.dx)))
        return
    rows = []
    for dtype in ("float32", "float64"):
        out = subprocess.run([sys.executable, __file__, "--child", dtype, "--dx", *map(str, args.dx)], capture_output=True,
                             text=True, check=True)
        rows += json.loads(out.stdout.strip().splitlines()[-1])
    from common import table, write

    for r in rows:  # float32 vs float64 at the same Δx
        ref = next(q for q in rows if q["dtype"] == "float64" and q["dx_mm"] == r["dx_mm"])
        r["error_vs_float64"] = abs(r["error_l2"] - ref["error_l2"])
    print(table(rows, ["dtype", "dx_mm", "particles", "rtol", "iterations", "residual", "converged", "error_l2", "warned", "wall_s"]))
    print("(wall times on a shared 2-core machine, compile included)")
    write("stability_conditioning", rows)


if __name__ == "__main__":
    main()
