"""Verlet time-step sweep, 0.5× to 1.5× the computed stable step, on a free-vibration cantilever.

    python benchmarks/stability/timestep_sweep.py [--steps 5000]

For each factor f: energy drift per step (least-squares slope of E(t)/E0 per step) and the step
at which the run blows up (None if it does not). The true limit of velocity Verlet, 2/ω_max with
ω_max² the largest eigenvalue of M^{-1/2} K M^{-1/2} (K from jax.jacfwd of the internal force),
is computed independently and compared with both estimates of gpd_jax.stable_time_step ("bound",
the swept one, and "spectral"). Writes
benchmarks/results/stability_timestep.json.
"""

from __future__ import annotations

import argparse

import jax
import numpy as np
from common import stiffness_and_mass, table, write


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=5000)
    args = ap.parse_args()
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    import gpd_jax as gpd

    scene = gpd.scenes.cantilever(1.0, 0.25, 0.0625)
    n, d = scene.fixed.shape
    K, mass, free = stiffness_and_mass(scene)
    w_max = np.sqrt(np.linalg.eigvalsh(K / np.sqrt(mass[:, None] * mass[None]))[-1])
    exact = 2.0 / w_max
    dt_c = float(gpd.stable_time_step(scene))
    dt_s = float(gpd.stable_time_step(scene, estimate="spectral"))
    u0 = jnp.asarray(1e-6 * np.random.default_rng(0).normal(size=(n, d)))
    rows = []
    for f in np.round(np.arange(0.5, 1.51, 0.05), 2):
        sol = gpd.solve(scene, "verlet", steps=args.steps, dt=f * dt_c, force_dt=True, u0=u0, record_energy=True, checks=False)
        bad = int(sol.history["first_bad_step"])
        e = np.asarray(sol.history["kinetic"] + sol.history["strain"])
        e0 = float(e[0])
        good = e[: bad - 1] if bad > 0 else e
        slope = float(np.polyfit(np.arange(good.size), good / e0 - 1, 1)[0]) if good.size > 2 and np.all(np.isfinite(good)) else float("nan")
        grown = bool(bad > 0 or np.nanmax(np.abs(good / e0)) > 10)
        rows.append(dict(factor=float(f), dt=f * dt_c, dt_over_exact=f * dt_c / exact, blew_up_at=bad if bad > 0 else None,
                         unstable=grown, drift_per_step=slope, max_rel_energy_error=float(np.nanmax(np.abs(good / e0 - 1)))))
    first_bad = next((r["factor"] for r in rows if r["unstable"]), None)

    def unstable(f):
        sol = gpd.solve(scene, "verlet", steps=args.steps, dt=f * dt_c, force_dt=True, u0=u0, checks=False)
        return int(sol.history["first_bad_step"]) > 0 or float(jnp.abs(sol.u).max()) > 1e3 * float(jnp.abs(u0).max())

    lo, hi = (1.0, 3.0) if first_bad is None else (first_bad - 0.05, first_bad)
    for _ in range(8):  # bisection of the observed limit
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if unstable(mid) else (mid, hi)
    observed = 0.5 * (lo + hi) * dt_c
    summary = dict(particles=n, stable_time_step=dt_c, exact_limit=exact, ratio_computed_to_exact=dt_c / exact,
                   first_unstable_factor=first_bad, observed_limit=observed,
                   ratio_computed_to_observed=dt_c / observed, spectral_time_step=dt_s,
                   ratio_spectral_to_exact=dt_s / exact, ratio_spectral_to_observed=dt_s / observed, steps=args.steps)
    print(table(rows, ["factor", "dt_over_exact", "unstable", "blew_up_at", "drift_per_step", "max_rel_energy_error"]))
    print(f"\ncomputed stable step {dt_c:.4e} s; exact Verlet limit 2/ω_max = {exact:.4e} s; ratio {dt_c / exact:.3f}; "
          f"first unstable factor in the sweep {first_bad}; observed limit (bisection) {observed:.4e} s, "
          f"computed/observed = {dt_c / observed:.3f}; spectral estimate {dt_s:.4e} s, spectral/observed = {dt_s / observed:.3f}")
    write("stability_timestep", dict(summary=summary, rows=rows))


if __name__ == "__main__":
    main()
