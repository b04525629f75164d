"""Both stable-step estimates of gpd_jax.stable_time_step against the exact Verlet limit 2/ω_max.

    python benchmarks/stability/stable_step.py

ω_max² is the largest eigenvalue of M^{-1/2} K M^{-1/2} on the free components (K from
``jax.jacfwd`` of the internal force, dense ``eigvalsh``; SciPy Lanczos ``eigsh``/``eigs`` on a
jitted matvec for the plates), computed independently of gpd_jax.stable_time_step. Scenes: the
cantilever of timestep_sweep.py, a 0.8 × 0.4 LPS bar in plane strain at ν from 0 to 0.499, and
the plate with a hole at Δx = 1 mm for the three models. Writes
benchmarks/results/stability_stable_step.json.
"""

from __future__ import annotations

import jax
import numpy as np
from common import stiffness_and_mass, table, write


def dense_limit(scene):
    K, mass, _ = stiffness_and_mass(scene)
    A = K / np.sqrt(mass[:, None] * mass[None])
    return 2.0 / np.sqrt(np.linalg.eigvalsh(0.5 * (A + A.T))[-1])


def lanczos_limit(scene, symmetric):
    import jax.numpy as jnp
    import scipy.sparse.linalg as spl

    import gpd_jax as gpd

    n, d = scene.fixed.shape
    free = ~np.asarray(scene.fixed)
    vol = np.asarray(scene.volume)[:, None]
    root_mass = np.sqrt(float(scene.material.density) * vol)
    f = jax.jit(lambda u: gpd.internal_force(scene.constrain(u), scene) - gpd.internal_force(scene.constrain(jnp.zeros_like(u)), scene))

    def mv(z):
        z = np.where(free, z.reshape(n, d), 0.0) / root_mass
        return np.where(free, -vol * np.asarray(f(jnp.asarray(z))) / root_mass, 0.0).ravel()

    op = spl.LinearOperator((n * d, n * d), matvec=mv, dtype=float)
    lam = (spl.eigsh if symmetric else spl.eigs)(op, k=1, which="LM", tol=1e-8, return_eigenvectors=False)
    return 2.0 / np.sqrt(abs(lam[0]))


def main():
    jax.config.update("jax_enable_x64", True)
    import gpd_jax as gpd
    from gpd_jax import materials as M
    from gpd_jax import neighbours

    def bar(material, dx=0.1):
        p = gpd.grid([0, 0], [0.8, 0.4], dx, thickness=0.01)
        x = np.asarray(p.x)
        left, right = np.flatnonzero(x[:, 0] < dx), np.flatnonzero(x[:, 0] > 0.7)
        return gpd.Scene(p, neighbours.build(p, 3 * dx), material, 3 * dx, dirichlet=[gpd.Dirichlet(left)],
                         loads=[gpd.BodyForce(right, np.array([1e6, 0.0]))])

    cases = [("cantilever, bond", gpd.scenes.cantilever(1.0, 0.25, 0.0625), dense_limit)]
    for nu in (0.0, 0.3, 0.45, 0.49, 0.499):
        material = M.StateBased(E=1e9, nu=nu, density=1000.0, thickness=0.01, plane="plane_strain")
        cases.append((f"bar, LPS plane strain ν = {nu}", bar(material), dense_limit))
    for model in ("bond", "lps", "correspondence"):
        scene = gpd.scenes.plate_with_hole(1e-3, 3.0, model)
        cases.append((f"plate 1 mm, {model}", scene, lambda s, sym=model != "correspondence": lanczos_limit(s, sym)))
    rows = []
    for name, scene, limit in cases:
        exact = float(limit(scene))
        bound = float(gpd.stable_time_step(scene))
        spectral = float(gpd.stable_time_step(scene, estimate="spectral"))
        rows.append(dict(scene=name, exact_limit=exact, bound_over_exact=bound / exact, spectral_over_exact=spectral / exact))
        print(rows[-1], flush=True)
    print(table(rows, ["scene", "exact_limit", "bound_over_exact", "spectral_over_exact"]))
    write("stability_stable_step", rows)


if __name__ == "__main__":
    main()
