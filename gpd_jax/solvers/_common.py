"""Pieces shared by the solvers: the solution value, residuals, stiffness estimates."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from ..equations import internal_force
from ..scene import Scene


class Solution(eqx.Module):
    """Result of a solve.

    Attributes:
        u: displacements (N, d) [m], aligned with ``scene.particles.x``.
        v: velocities (N, d) [m/s] (dynamic solvers; zeros for ``"static"``).
        rho: densities (N,) [kg/m^3] when the scene evolves them, else None.
        iterations: Krylov iterations, relaxation steps or time steps taken.
        residual: final relative residual ||V (f_int + b)||_free / ||V b||_free.
        converged: whether the tolerance was met (always True for ``"verlet"``).
        history: per-step diagnostics where a solver records them (e.g. Verlet energies), else None.
    """

    u: Float[Array, "N d"]
    v: Float[Array, "N d"]
    rho: Float[Array, " N"] | None
    iterations: Int[Array, ""]
    residual: Float[Array, ""]
    converged: Bool[Array, ""]
    history: dict | None = None


class BlowUpError(FloatingPointError):
    """A run blew up; ``solution`` holds the last finite state (and ``history`` says where)."""

    def __init__(self, message: str, solution: Solution | None = None):
        super().__init__(message)
        self.solution = solution


def in_jit_checks(scene: Scene, data, x):
    """``x`` with the material's value checks (:meth:`Material.data_checks`) attached by
    ``eqx.error_if``: they run inside the compiled solve (also under vmap and autodiff)."""
    for bad, message in scene.material.data_checks(scene, data):
        x = eqx.error_if(x, jnp.any(bad), message + "; call gpd_jax.solve outside jit to see the particles")
    return x


def error_if_not_finite(x, what: str):
    """``x`` with an in-jit check that every entry is finite."""
    return eqx.error_if(x, ~jnp.all(jnp.isfinite(x)), f"{what} is not finite; call gpd_jax.solve outside jit "
                        "to see the step and the particle")


def lifted(scene: Scene):
    """Displacements that satisfy the Dirichlet (and ghost) conditions and are 0 elsewhere."""
    return scene.constrain(jnp.zeros_like(scene.prescribed))


def residual_force(u, scene: Scene, data):
    """V_i (f_int + b) on free components, 0 on the others [N], for u constrained by the scene."""
    vol = scene.volume[:, None]
    return jnp.where(scene.fixed, 0.0, vol * (internal_force(scene.constrain(u), scene, data) + scene.external_force()))


def load_norm(scene: Scene, data):
    """||V (f_int(u_D) + b)|| on free components: the scale of the relative residual."""
    return jnp.linalg.norm(residual_force(lifted(scene), scene, data))


def stiffness_diagonal(scene: Scene, data):
    """Estimate of diag(−∂(V f)/∂u) per component [N/m]: V_i Σ_j C_ij (ξ_a/|ξ|)² V_j, from the
    material's bond stiffness C_ij. Used as the Jacobi preconditioner."""
    bonds, vol = scene.bonds, scene.volume
    c = scene.material.bond_stiffness(scene, data) * bonds.neighbour(vol)
    n2 = (bonds.xi / bonds.length[..., None]) ** 2
    return vol[:, None] * bonds.sum(c[..., None] * n2)


def stable_time_step(scene: Scene, data=None) -> Float[Array, ""]:
    """Critical time step of explicit integration, Silling & Askari (2005):
    Δt_c = min_i sqrt(2 ρ / Σ_j C_ij V_j) [s], with the material's bond stiffness C_ij
    (for bond-based PD, C_ij = c ω g / |ξ|)."""
    data = scene.material.bond_data(scene) if data is None else data
    bonds = scene.bonds
    c = scene.material.bond_stiffness(scene, data) * bonds.neighbour(scene.volume)
    return jnp.sqrt(2 * scene.material.density / jnp.max(bonds.sum(c)))


def report_non_finite(u, scene: Scene, step=None) -> None:
    """Raise FloatingPointError naming the first particle whose state is not finite."""
    bad = ~np.all(np.isfinite(np.asarray(u)), axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        at = "" if step is None else f" at step {int(step)}"
        raise FloatingPointError(
            f"the solve produced a non-finite state{at}: particle {i} at x = {np.asarray(scene.particles.x[i]).tolist()} "
            f"({int(bad.sum())} particle(s) affected)"
        )
