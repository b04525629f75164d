"""Matrix-free static solve of the linear(ised) equilibrium f_int(u) + b = 0 with lineax."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx

from ..equations import internal_force
from ..scene import Scene
from ._common import Solution, lifted, load_norm, residual_force, stiffness_diagonal


@eqx.filter_jit
def solve_static(scene: Scene, *, rtol: float = 1e-8, max_steps: int = 20_000, krylov: str = "auto", restart: int = 100) -> Solution:
    """Solve −V ∂f/∂u · δu = V (f_int(u_D) + b) on the free components, u = u_D + δu.

    The operator is ``jax.linearize`` of the internal force at the Dirichlet lift u_D (exact for
    the linear models), applied matrix-free. It is scaled symmetrically by the Jacobi diagonal
    of :func:`stiffness_diagonal` (equivalent to Jacobi-preconditioned CG) and the right-hand
    side is normalised, so that ``rtol`` bounds ||D^{-1/2} r|| / ||D^{-1/2} b||. ``krylov``:
    "cg" (symmetric positive definite), "bicgstab", "gmres" (restarted every ``restart``
    iterations), or "auto": CG when the material's operator is symmetric and the scene has no
    ghost particles, BiCGStab otherwise. Differentiable by the implicit function theorem (lineax).
    """
    data = scene.material.bond_data(scene)
    u_d = lifted(scene)
    free = ~scene.fixed
    vol = scene.particles.volume[:, None]
    _, f_lin = jax.linearize(lambda u: internal_force(scene.constrain(u), scene, data), u_d)
    s = jnp.where(free, jax.lax.rsqrt(stiffness_diagonal(scene, data)), 1.0)
    b = s * residual_force(u_d, scene, data)
    b_norm = jnp.linalg.norm(b)
    scale = jnp.where(b_norm > 0, b_norm, 1.0)

    def matvec(y):
        du = jnp.where(free, s * y, 0.0)
        return jnp.where(free, -s * vol * f_lin(du), y)

    if krylov == "auto":
        krylov = "cg" if scene.material.symmetric and not scene.has_ghosts else "bicgstab"
    tags = (lx.symmetric_tag, lx.positive_semidefinite_tag) if krylov == "cg" else ()
    operator = lx.FunctionLinearOperator(matvec, jax.eval_shape(lambda: b), tags=tags)
    norm = lx.internal.two_norm
    if krylov == "cg":
        solver = lx.CG(rtol=0.0, atol=rtol, norm=norm, max_steps=max_steps)
    elif krylov == "bicgstab":
        solver = lx.BiCGStab(rtol=0.0, atol=rtol, norm=norm, max_steps=max_steps)
    else:
        solver = lx.GMRES(rtol=0.0, atol=rtol, norm=norm, max_steps=max_steps, restart=restart, stagnation_iters=restart)
    sol = lx.linear_solve(operator, b / scale, solver, throw=False)
    u = scene.constrain(u_d + jnp.where(free, s * sol.value * scale, 0.0))
    r = jnp.linalg.norm(residual_force(u, scene, data)) / jnp.maximum(load_norm(scene, data), jnp.finfo(u.dtype).tiny)
    return Solution(
        u=u,
        v=jnp.zeros_like(u),
        rho=None,
        iterations=sol.stats["num_steps"],
        residual=r,
        converged=sol.result == lx.RESULTS.successful,
    )
