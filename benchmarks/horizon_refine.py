"""The refinement of the 0.5 mm horizon-free calibration (LPS, E, ν and δ free), rerun on its own
after the fix for a start on the horizon's bound.

    python benchmarks/horizon_refine.py

Starts from E = 200 GPa, ν = 0.3 (the first fit's E and ν were lost with the NaN) and δ just
inside the upper bound, where `gpd-jax calibrate --params E,nu,horizon`'s batched curve had its
minimum. Writes benchmarks/results/calibration/E_nu_horizon/refine_from_curve_minimum.json.
"""

from __future__ import annotations

import json
import pathlib
import time

import jax


def main():
    jax.config.update("jax_enable_x64", True)
    from gpd_jax import fem, scenes, study
    from gpd_jax.calibrate import _bounds, calibrate

    dx, m = 5e-4, 3.0
    scene = scenes.plate_with_hole(dx, m, "lps", nu=0.3, horizon_max=(m + 1.5) * dx)
    target, masks = study.plate_target(scene, fem.plate_with_hole_fem(E=float(scene.material.E), nu=0.3))
    _, low, high = _bounds(scene, "horizon")
    start = {"E": 200e9, "nu": 0.3, "horizon": high - 1e-3 * (high - low)}
    t0 = time.perf_counter()
    r = calibrate(scene, target, ("E", "nu", "horizon"), start=start, mask=masks["interior"], steps=100, gtol=1e-9)
    out = {"start": start, "fitted": r.values, "steps": r.steps, "stopped": r.stopped, "loss": r.loss, "grad_norm": r.grad_norm,
           "time_s": time.perf_counter() - t0, "horizon_over_dx": r.values["horizon"] / dx, "bounds": [low, high], "note": __doc__}
    print(f"δ = {r.values['horizon'] / dx:.4f} Δx, E = {r.values['E'] / 1e9:.3f} GPa, ν = {r.values['nu']:.5f}, {r.steps} steps "
          f"({r.stopped}), misfit {r.loss[0]:.3e} -> {r.loss[-1]:.3e}, {out['time_s']:.0f} s")
    path = pathlib.Path(__file__).parent / "results" / "calibration" / "E_nu_horizon" / "refine_from_curve_minimum.json"
    path.write_text(json.dumps(out, indent=2))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
