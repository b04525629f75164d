"""Long Verlet run: relative energy drift over 10^5 steps on a small free-vibration cantilever.

    python benchmarks/stability/long_run.py [--steps 100000] [--factor 0.8]

The lowest bending mode (from the stiffness, 1e-4 m tip amplitude) is released at 0.8 × the
stable step. Reported: the maximum |E/E0 − 1| (the bounded oscillation of Verlet's shadow
energy) and the drift |<E>_last − <E>_first| / E0 of the means over the first and last 1 % of
the run. Writes benchmarks/results/stability_long_run.json.
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np
from common import stiffness_and_mass, table, write


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--factor", type=float, default=0.8)
    args = ap.parse_args()
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    import gpd_jax as gpd

    scene = gpd.scenes.cantilever(2.0, 0.5, 0.125)
    n, d = scene.fixed.shape
    K, mass, free = stiffness_and_mass(scene)
    _, vecs = np.linalg.eigh(K / np.sqrt(mass[:, None] * mass[None]))
    mode = np.zeros(n * d)
    shape = vecs[:, 0] / np.sqrt(mass)
    mode[free] = 1e-4 * shape / np.abs(shape).max()
    e0 = 0.5 * mode[free] @ K @ mode[free]
    dt = args.factor * float(gpd.stable_time_step(scene))
    t0 = time.perf_counter()
    sol = jax.block_until_ready(gpd.solve(scene, "verlet", steps=args.steps, dt=dt, u0=jnp.asarray(mode.reshape(n, d)),
                                          record_energy=True))
    wall = time.perf_counter() - t0
    e = np.asarray(sol.history["kinetic"] + sol.history["strain"])
    k = max(args.steps // 100, 10)
    row = dict(particles=n, steps=args.steps, dt=dt, factor=args.factor, max_rel_energy_error=float(np.abs(e / e0 - 1).max()),
               rel_drift=float(abs(e[-k:].mean() - e[:k].mean()) / e0), wall_s=wall)
    print(table([row], list(row)))
    print("(wall time on a shared 2-core machine, compile included)")
    write("stability_long_run", row)


if __name__ == "__main__":
    main()
