"""Large and small horizons: m = δ/Δx from 1.5 to 6 on the plate (Δx = 1 mm); every run must
either converge or fail with a clear message.

    python benchmarks/stability/horizons.py [--dx 1e-3] [--models bond lps correspondence]

Writes benchmarks/results/stability_horizons.json.
"""

from __future__ import annotations

import argparse

import jax
from common import fem_reference, plate_error, table, write


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dx", type=float, default=1e-3)
    ap.add_argument("--models", nargs="+", default=["bond", "lps", "correspondence"])
    ap.add_argument("--m", type=float, nargs="+", default=[1.5, 2.0, 2.5, 3.0, 4.0, 6.0])
    args = ap.parse_args()
    jax.config.update("jax_enable_x64", True)
    import numpy as np

    import gpd_jax as gpd

    ref = fem_reference()
    rows = []
    for model in args.models:
        for m in args.m:
            row = dict(model=model, m=m)
            try:
                scene = gpd.scenes.plate_with_hole(args.dx, m, model)
                sol = gpd.solve(scene, "static", rtol=1e-10)
                row |= dict(outcome="converged" if bool(sol.converged) else "not converged", iterations=int(sol.iterations),
                            residual=float(sol.residual), finite=bool(np.all(np.isfinite(np.asarray(sol.u)))),
                            error_l2=plate_error(scene, sol, ref))
            except (ValueError, FloatingPointError) as err:
                row |= dict(outcome=f"{type(err).__name__}: {str(err)[:160]}")
            rows.append(row)
            print(row)
    print(table(rows, ["model", "m", "outcome", "iterations", "residual", "finite", "error_l2"]))
    write("stability_horizons", rows)


if __name__ == "__main__":
    main()
