"""Adaptive dynamic relaxation against the static solve on the plate with a hole at Δx = 0.125 mm
(≈ 1.5 × 10⁵ particles, bond-based, m = 3, float64): wall time after compilation, iterations, and
the error against the FEM reference.

    python benchmarks/relaxation_vs_static.py [--dx 1.25e-4]

Static to rtol 1e-8, relaxation to 1e-6 (as in time_vs_error.py). Writes
benchmarks/results/relaxation_vs_static.json.
"""

from __future__ import annotations

import argparse
import json
import pathlib

import jax


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dx", type=float, default=1.25e-4)
    args = ap.parse_args()
    jax.config.update("jax_enable_x64", True)
    from gpd_jax import fem, study

    ref = fem.plate_with_hole_fem()
    out = {"dx": args.dx}
    for method, rtol in (("static", 1e-8), ("relaxation", 1e-6)):
        q = study.run_plate(dx=args.dx, method=method, fem_reference=ref, solver_options={"rtol": rtol}).quantities
        out[method] = {"rtol": rtol, **{k: q[k] for k in ("particles", "iterations", "converged", "residual", "error_l2", "time_solve_s")}}
        print(f"{method:10s} {q['particles']} particles, {q['iterations']} iterations, error {100 * q['error_l2']:.3f} %, "
              f"solve {q['time_solve_s']:.2f} s", flush=True)
    out["ratio_relaxation_to_static"] = out["relaxation"]["time_solve_s"] / out["static"]["time_solve_s"]
    print(f"relaxation / static: {out['ratio_relaxation_to_static']:.1f}×")
    path = pathlib.Path(__file__).parent / "results" / "relaxation_vs_static.json"
    path.write_text(json.dumps(out, indent=2))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
