"""Disorder softening: on a jittered cloud a homogeneous strain is not an equilibrium of the
discrete model. Hold the particles outside a disc on the affine field u = εx, relax the disc's
particles (matrix-free CG on the linear model), and report the interior force of the affine
field and the energy the relaxation releases, as a fraction of the disc's affine energy: the
stiffness the cloud loses against the regular lattice.

    python benchmarks/stability/disorder_softening.py

A 1 m square, Δx = 0.02 m, m = 3, the cloud factor (calibration="cloud"); jitter 0 is a lattice
turned by 0.5 rad (exactly in equilibrium). Writes benchmarks/results/stability_disorder_softening.json.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from common import table, write

E, DX, T = 200e9, 0.02, 1e-3


def relaxation(model: str, nu: float, jitter: float, strain, seed: int = 0) -> dict:
    import gpd_jax as gpd
    from gpd_jax import materials as M

    p = gpd.grid([-0.5, -0.5], [0.5, 0.5], DX, thickness=T)
    x = np.asarray(p.x) + np.random.default_rng(seed).uniform(-jitter * DX, jitter * DX, p.x.shape)
    if jitter == 0:
        x = x @ np.array([[np.cos(0.5), np.sin(0.5)], [-np.sin(0.5), np.cos(0.5)]])
    p = gpd.Particles(x, p.volume, DX)
    mat = M.MODELS[model](E=E, nu=nu, thickness=T, calibration="cloud")
    scene = gpd.Scene(p, gpd.neighbours.build(p, 3 * DX), mat, 3 * DX)
    data = mat.bond_data(scene)
    n, radius = p.n, 0.3
    free = jnp.asarray(np.repeat(np.hypot(*x.T) < radius, 2))
    vol = jnp.repeat(jnp.asarray(p.volume), 2)
    force = jax.jit(lambda u: mat.force_density(u.reshape(n, 2), scene, data).ravel() * vol)  # [N]
    eps = 1e-3 * np.asarray(strain, float)
    f = jnp.where(free, force(jnp.asarray((x @ eps.T).ravel())), 0.0)
    du, _ = jax.scipy.sparse.linalg.cg(lambda v: -jnp.where(free, force(jnp.where(free, v, 0.0)), 0.0), f, tol=1e-10,
                                       maxiter=5000)
    C = np.asarray(M.elasticity_tensor(E, nu, "plane_stress", 2))
    affine = 0.5 * float(np.einsum("ab,abcd,cd->", eps, C, eps)) * np.pi * radius**2 * T
    return dict(model=model, jitter=jitter, strain=str(strain), max_force=float(jnp.abs(f).max()) / (E * 1e-3 * DX * T),
                released_fraction=0.5 * float(f @ du) / affine)


def main():
    jax.config.update("jax_enable_x64", True)
    rows = [relaxation(model, nu, jitter, strain)
            for model, nu in (("bond", 1 / 3), ("lps", 0.3)) for jitter in (0.0, 0.1, 0.25)
            for strain in ([[0, 1], [1, 0]], [[1, 0], [0, 0]])]
    print(table(rows, ["model", "jitter", "strain", "max_force", "released_fraction"]))
    print("max_force: the largest interior force of the affine field / (E ε Δx t); released_fraction: the energy "
          "the relaxation releases / the disc's affine energy")
    write("stability_disorder_softening", rows)


if __name__ == "__main__":
    main()
