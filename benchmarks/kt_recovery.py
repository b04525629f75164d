"""Kt of the plate with a hole: the nonlocal stress at the particle nearest (r, 0) against the
stress recovered at the edge from the annulus outside the hole's surface layer.

    python benchmarks/kt_recovery.py [--dx 1e-3 5e-4 2.5e-4] [--models bond lps]

For each Δx (m = 3) and model, solves the plate (static), then recovers σyy(r, 0) with
gpd_jax.postprocess.hole_edge_stress from the nonlocal stress of the particles with r − R in
[δ, δ + w·R], for annulus widths w ∈ {0.5, 1, 1.5} and Airy series up to cos and sin of 4θ, 8θ and 12θ, from
the GPD field and, as the recovery's own error, from FEM's stress at the same particles. Prints
the table and writes benchmarks/results/kt_recovery.json.
"""

from __future__ import annotations

import argparse
import json
import pathlib

import jax
import numpy as np


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dx", nargs="+", type=float, default=[1e-3, 5e-4, 2.5e-4])
    ap.add_argument("--models", nargs="+", default=["bond", "lps"])
    args = ap.parse_args()
    jax.config.update("jax_enable_x64", True)
    from gpd_jax import fem, postprocess, study

    radius, rows = 0.005, []
    print(f"{'model':6s}{'dx mm':>7s}{'w':>5s}{'n max':>6s}{'Kt probe':>10s}{'Kt edge':>9s}{'FEM rec.':>9s}{'FEM':>8s}{'edge err %':>11s}")
    for model in args.models:
        nu = 1 / 3 if model == "bond" else 0.3
        ref = fem.plate_with_hole_fem(nu=nu)
        for dx in args.dx:
            res = study.run_plate(dx=dx, model=model, nu=nu, fem_reference=ref, split_compile=False, solver_options={"rtol": 1e-10})
            q, scene = res.quantities, res.scene
            plate = np.asarray(scene.sets["plate"])
            x = np.asarray(scene.particles.x)
            r = np.hypot(x[plate, 0], x[plate, 1])
            delta = float(scene.horizon)
            for w in (0.5, 1.0, 1.5):
                ring = plate[(r >= radius + delta) & (r <= radius + delta + w * radius)]
                for top in (4, 8, 12):
                    edge = [(radius, 0.0)]
                    kt = postprocess.hole_edge_stress(x[ring], res.stress[ring], radius, order=top)(edge)[0, 1, 1] / ref.sigma0
                    kt_fem = postprocess.hole_edge_stress(x[ring], ref.stress_at(x[ring]), radius, order=top)(edge)[0, 1, 1] / ref.sigma0
                    row = {"model": model, "dx": dx, "m": 3.0, "annulus": w, "order": top, "samples": int(len(ring)), "kt_probe": q["kt_probe"],
                           "kt_recovered": float(kt), "fem_kt_recovered": float(kt_fem), "fem_kt": q["fem_kt"]}
                    rows.append(row)
                    print(f"{model:6s}{dx * 1e3:7.3f}{w:5.1f}{top:6d}{q['kt_probe']:10.4f}{kt:9.4f}{kt_fem:9.4f}{q['fem_kt']:8.4f}"
                          f"{100 * (kt / q['fem_kt'] - 1):11.2f}", flush=True)
    out = pathlib.Path(__file__).parent / "results" / "kt_recovery.json"
    out.write_text(json.dumps({"rows": rows}, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
