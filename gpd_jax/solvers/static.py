"""Matrix-free static solve of the linear(ised) equilibrium f_int(u) + b = 0 with lineax."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx

from ..equations import internal_force
from ..scene import Scene
from ._common import Solution, error_if_not_finite, in_jit_checks, lifted, load_norm, residual_force, stiffness_diagonal


def krylov_solve(matvec, b, *, krylov: str, rtol: float, max_steps: int, restart: int = 100):
    """x with matvec(x) = b by a lineax Krylov method, differentiable by the implicit function
    theorem (``lax.custom_linear_solve``: tangents and cotangents cost one more solve each).

    Every solve — the primal one and those of its derivatives — is measured against its own
    right-hand side: ||r|| <= rtol ||rhs|| (two-norm, elementwise guard rtol/√n), so derivatives
    with respect to parameters of any unit (E in Pa, δ in m) are as accurate as the solution.
    Returns (x, (iterations, lineax result)).
    """
    structure = jax.eval_shape(lambda: b)
    tags = (lx.symmetric_tag, lx.positive_semidefinite_tag) if krylov == "cg" else ()
    tol = dict(rtol=rtol, atol=rtol / b.size**0.5, norm=lx.internal.two_norm, max_steps=max_steps)
    if krylov == "cg":
        solver = lx.CG(**tol)
    elif krylov == "bicgstab":
        solver = lx.BiCGStab(**tol)
    else:
        solver = lx.GMRES(**tol, restart=restart, stagnation_iters=restart)

    def solve(mv, rhs):
        norm = jnp.linalg.norm(rhs)
        scale = jnp.where(norm > 0, norm, 1.0)
        sol = lx.linear_solve(lx.FunctionLinearOperator(mv, structure, tags=tags), rhs / scale, solver, throw=False)
        return sol.value * scale, (sol.stats["num_steps"], sol.result)

    return jax.lax.custom_linear_solve(matvec, b, solve, solve, symmetric=krylov == "cg", has_aux=True)


def choose_krylov(scene: Scene, krylov: str) -> str:
    """"auto": CG for symmetric materials without ghost particles, BiCGStab otherwise."""
    if krylov != "auto":
        return krylov
    return "cg" if scene.material.symmetric and not scene.has_ghosts else "bicgstab"


def scaled_operator(scene: Scene, data, linear):
    """(matvec, s): the Jacobi-scaled operator z -> s·L(s·z) on the free components (identity
    on the others) of a linear map ``linear`` of displacement-shaped arrays, and the scaling s =
    diag(−V ∂f/∂u)^{-1/2} from :func:`stiffness_diagonal`."""
    free = ~scene.fixed
    s = jnp.where(free, jax.lax.rsqrt(stiffness_diagonal(scene, data)), 1.0)

    def matvec(z):
        return jnp.where(free, s * linear(jnp.where(free, s * z, 0.0)), z)

    return matvec, s


@eqx.filter_jit
def solve_static(scene: Scene, *, rtol: float = 1e-8, max_steps: int = 20_000, krylov: str = "auto", restart: int = 100,
                 checks: bool = False) -> Solution:
    """Solve −V ∂f/∂u · δu = V (f_int(u_D) + b) on the free components, u = u_D + δu.

    The operator is ``jax.linearize`` of the internal force at the Dirichlet lift u_D (exact for
    the linear models), applied matrix-free and scaled symmetrically by the Jacobi diagonal
    (equivalent to Jacobi-preconditioned Krylov); ``rtol`` bounds ||D^{-1/2} r|| / ||D^{-1/2} b||.
    ``krylov``: "cg", "bicgstab", "gmres" (restarted every ``restart`` iterations) or "auto"
    (:func:`choose_krylov`). Differentiable with respect to every float leaf of the scene by the
    implicit function theorem (:func:`krylov_solve`): no iteration is stored. ``checks``
    compiles the in-jit checks (material data, finite result) of :func:`gpd_jax.solve`.
    """
    data = scene.material.bond_data(scene)
    if checks:
        data = in_jit_checks(scene, data, data)
    u_d = lifted(scene)
    vol = scene.volume[:, None]
    _, f_lin = jax.linearize(lambda u: internal_force(scene.constrain(u), scene, data), u_d)
    matvec, s = scaled_operator(scene, data, lambda du: -vol * f_lin(du))
    b = s * residual_force(u_d, scene, data)
    z, (steps, result) = krylov_solve(matvec, b, krylov=choose_krylov(scene, krylov), rtol=rtol, max_steps=max_steps, restart=restart)
    u = scene.constrain(u_d + jnp.where(~scene.fixed, s * z, 0.0))
    r = jnp.linalg.norm(residual_force(u, scene, data)) / jnp.maximum(load_norm(scene, data), jnp.finfo(u.dtype).tiny)
    if checks:  # a NaN load or stiffness can leave u finite (Krylov stops at once) but not the residual
        u = error_if_not_finite(u, "the static solve's displacement")
        u = eqx.error_if(u, ~jnp.isfinite(r), "the static solve's residual is not finite (a non-finite load, "
                         "prescribed value or material parameter)")
    return Solution(u=u, v=jnp.zeros_like(u), rho=None, iterations=steps, residual=r, converged=result == lx.RESULTS.successful)
