"""Matrix-free static solve of the linear(ised) equilibrium f_int(u) + b = 0 with lineax."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx

from ..equations import internal_force
from ..scene import Scene
from ..stencil import GridStencil
from ._common import Solution, error_if_not_finite, in_jit_checks, lifted, load_norm, residual_force, stiffness_diagonal
from .multigrid import GridVCycle


def krylov_solve(matvec, b, *, krylov: str, rtol: float, max_steps: int, restart: int = 100, preconditioner=None):
    """x with matvec(x) = b by a lineax Krylov method, differentiable by the implicit function
    theorem (``lax.custom_linear_solve``: tangents and cotangents cost one more solve each).

    Every solve — the primal one and those of its derivatives — is measured against its own
    right-hand side: ||r|| <= rtol ||rhs|| (two-norm, elementwise guard rtol/√n), so derivatives
    with respect to parameters of any unit (E in Pa, δ in m) are as accurate as the solution.
    ``preconditioner``: a symmetric positive definite linear map approximating the inverse of
    ``matvec`` (used by every solve, derivatives included), or None.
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

    options = {}
    if preconditioner is not None:
        options["preconditioner"] = lx.FunctionLinearOperator(preconditioner, structure, tags=(lx.symmetric_tag, lx.positive_semidefinite_tag))

    def solve(mv, rhs):
        norm = jnp.linalg.norm(rhs)
        scale = jnp.where(norm > 0, norm, 1.0)
        sol = lx.linear_solve(lx.FunctionLinearOperator(mv, structure, tags=tags), rhs / scale, solver, options=options, throw=False)
        return sol.value * scale, (sol.stats["num_steps"], sol.result)

    return jax.lax.custom_linear_solve(matvec, b, solve, solve, symmetric=krylov == "cg", has_aux=True)


def choose_krylov(scene: Scene, krylov: str) -> str:
    """"auto": CG for symmetric materials without ghost particles, BiCGStab otherwise."""
    if krylov != "auto":
        return krylov
    return "cg" if scene.material.symmetric and not scene.has_ghosts else "bicgstab"


PRECONDITIONERS = ("auto", "jacobi", "multigrid")


def choose_preconditioner(scene: Scene, preconditioner: str) -> str:
    """"auto": the grid multigrid on the stencil bond path, Jacobi on any other cloud."""
    if preconditioner == "auto":
        return "multigrid" if isinstance(scene.bonds, GridStencil) else "jacobi"
    if preconditioner == "multigrid" and not isinstance(scene.bonds, GridStencil):
        raise ValueError("preconditioner='multigrid' needs particles on a regular grid (the stencil bond path); "
                         f"this scene's bonds are {type(scene.bonds).__name__}: use 'jacobi' or 'auto'")
    return preconditioner


def multigrid_preconditioner(scene: Scene, s):
    """q -> S⁻¹ M S⁻¹ q / c on the free components (identity on the others): the V-cycle M of
    :class:`~gpd_jax.solvers.multigrid.GridVCycle` in the Jacobi-scaled variables z = u/s of
    :func:`scaled_operator`, with c = Σ diag(A) / Σ diag(L) matching its scale to the operator."""
    free = ~scene.fixed
    vcycle = GridVCycle(scene.bonds, scene.fixed)
    inv_s = jnp.where(free, 1.0 / s, 0.0)
    c = jnp.sum(jnp.where(free, inv_s**2, 0.0)) / jnp.sum(jnp.where(free, vcycle.diagonal(), 0.0))

    def apply(q):
        return jnp.where(free, inv_s * vcycle(inv_s * q) / c, q)

    return apply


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
                 preconditioner: str = "auto", checks: bool = False) -> Solution:
    """Solve −V ∂f/∂u · δu = V (f_int(u_D) + b) on the free components, u = u_D + δu.

    The operator is ``jax.linearize`` of the internal force at the Dirichlet lift u_D (exact for
    the linear models), applied matrix-free and scaled symmetrically by the Jacobi diagonal
    (equivalent to Jacobi-preconditioned Krylov); ``rtol`` bounds ||D^{-1/2} r|| / ||D^{-1/2} b||.
    ``krylov``: "cg", "bicgstab", "gmres" (restarted every ``restart`` iterations) or "auto"
    (:func:`choose_krylov`). ``preconditioner``: "jacobi" (the scaling alone), "multigrid" (one
    V-cycle of :mod:`~gpd_jax.solvers.multigrid` per iteration, on a grid: iteration counts
    nearly independent of Δx) or "auto" (:func:`choose_preconditioner`). Differentiable with respect to every float leaf of the scene by the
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
    precondition = multigrid_preconditioner(scene, s) if choose_preconditioner(scene, preconditioner) == "multigrid" else None
    z, (steps, result) = krylov_solve(matvec, b, krylov=choose_krylov(scene, krylov), rtol=rtol, max_steps=max_steps, restart=restart,
                                      preconditioner=precondition)
    u = scene.constrain(u_d + jnp.where(~scene.fixed, s * z, 0.0))
    r = jnp.linalg.norm(residual_force(u, scene, data)) / jnp.maximum(load_norm(scene, data), jnp.finfo(u.dtype).tiny)
    if checks:  # a NaN load or stiffness can leave u finite (Krylov stops at once) but not the residual
        u = error_if_not_finite(u, "the static solve's displacement")
        u = eqx.error_if(u, ~jnp.isfinite(r), "the static solve's residual is not finite (a non-finite load, "
                         "prescribed value or material parameter)")
    return Solution(u=u, v=jnp.zeros_like(u), rho=None, iterations=steps, residual=r, converged=result == lx.RESULTS.successful)
