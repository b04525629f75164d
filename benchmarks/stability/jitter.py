"""Irregular clouds: the plate with every particle jittered by up to 0, 10 and 25 % of Δx
(volumes kept); relative L2 error of u against FEM, and its ratio to the regular grid's. Each
jittered cloud is solved with the default angular bond factor (``calibration="auto"``, the
cloud's: ``"cloud"``) and without one (``"continuum"``); the regular grid with the lattice's
(the reference of the ratio) and without one. ``top_uy_error``: the mean top displacement against
FEM's, minus 1.

    python benchmarks/stability/jitter.py [--dx 1e-3 5e-4] [--seeds 3] [--model bond]

``--model`` bond (default), lps or correspondence; m = 3, rigid clamp, static solve. Writes benchmarks/results/stability_jitter.json.
"""

from __future__ import annotations

import argparse

import jax
from common import fem_reference, jittered_plate, plate_error, table, top_displacement_error, write


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dx", type=float, nargs="+", default=[1e-3, 5e-4])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--model", default="bond")
    args = ap.parse_args()
    jax.config.update("jax_enable_x64", True)
    import gpd_jax as gpd

    ref = fem_reference()
    rows = []
    for dx in args.dx:
        regular = None
        for fraction in (0.0, 0.1, 0.25):
            for seed in range(1 if fraction == 0 else args.seeds):
                calibrations = ("directional", "continuum") if fraction == 0 else ("cloud", "continuum")
                for calibration in calibrations if args.model != "correspondence" else ("auto",):
                    scene = jittered_plate(dx, 3.0, fraction, seed=seed, model=args.model, calibration=calibration)
                    sol = gpd.solve(scene, "static", rtol=1e-10)
                    err = plate_error(scene, sol, ref)
                    regular = err if calibration in ("directional", "auto") and fraction == 0 else regular
                    rows.append(dict(model=args.model, dx_mm=dx * 1e3, jitter=fraction, seed=seed, calibration=calibration,
                                     particles=int(scene.particles.n), iterations=int(sol.iterations),
                                     converged=bool(sol.converged), error_l2=err, ratio_to_regular=err / regular,
                                     top_uy_error=top_displacement_error(scene, sol, ref)))
                    print(rows[-1])
    print(table(rows, ["model", "dx_mm", "jitter", "seed", "calibration", "particles", "iterations", "converged", "error_l2",
                       "ratio_to_regular", "top_uy_error"]))
    write("stability_jitter" if args.model == "bond" else f"stability_jitter_{args.model}", rows)


if __name__ == "__main__":
    main()
