"""Nonlocal vector calculus over a bond system (seed paper §2.2, §2.3, §3.3).

Point functions have shape (N, ...), two-point functions live on bonds with shape (N, K, ...).
Every sum Σ_j is a quadrature over the neighbours' volumes V_j and runs through the
:class:`~gpd_jax.bonds.Bonds` interface, so the same code serves the padded gather and the grid
stencil. ``omega`` is a vector kernel ω_loc(x_i, x_j) on bonds (N, K, d), antisymmetric
(ω_loc(x, y) = −ω_loc(y, x)); ``influence`` is a scalar influence ω⟨ξ⟩ on bonds (N, K).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from . import kernels
from ._checks import positive
from .bonds import Bonds
from .kernels import Kernel


def _points(name: str, f, bonds: Bonds, ndim: tuple[int, ...]):
    n = bonds.n_points
    if jnp.ndim(f) not in ndim or jnp.shape(f)[0] != n:
        raise ValueError(f"{name} must be a point function of shape (N, ...) with N = {n} and ndim in {ndim}; got {jnp.shape(f)}")


def _on_bonds(name: str, g, bonds: Bonds, trailing: int | None = None):
    n, k = jnp.shape(bonds.mask)[:2]
    if jnp.shape(g)[:2] != (n, k) or (trailing is not None and jnp.ndim(g) != 2 + trailing):
        raise ValueError(f"{name} must live on bonds with shape (N, K{', ...' * (trailing != 0)}) = ({n}, {k}, ...); got {jnp.shape(g)}")


def _dim(bonds: Bonds) -> int:
    return jnp.shape(bonds.xi)[-1]


# --- bond weights ------------------------------------------------------------------------------


def influence(kernel: Kernel | str, bonds: Bonds, horizon, *, spacing=None, dim: int | None = None) -> Float[Array, "N K"]:
    """Scalar influence ω(|ξ|, δ) on every bond (times the partial volume of the neighbour's
    cell when ``spacing`` [m] is given; normalised to unit integral in ``dim`` dimensions when
    given). ``horizon`` δ [m] may be traced. Empty slots hold 0."""
    positive("horizon", horizon)
    if spacing is not None:
        positive("spacing", spacing)
    return _influence(kernels.get(kernel), bonds, jnp.asarray(horizon), spacing, dim)


@eqx.filter_jit
def _influence(kernel, bonds, horizon, spacing, dim):
    w = kernels.bond_weight(kernel, bonds.length, horizon, spacing=spacing, dim=dim)
    return jnp.where(bonds.mask, w, 0.0)


def kernel_gradient(kernel: Kernel | str, bonds: Bonds, horizon, *, dim: int | None = None) -> Float[Array, "N K d"]:
    """∇_{x_j} W(|x_j − x_i|, δ) = W'(r) ξ/r on every bond (SPH kernel gradient). The vector
    kernel of the local limit (Eq. 36) is ω_loc = −kernel_gradient."""
    positive("horizon", horizon)
    return _kernel_gradient(kernels.get(kernel), bonds, jnp.asarray(horizon), dim)


@eqx.filter_jit
def _kernel_gradient(kernel, bonds, horizon, dim):
    dw = jnp.where(bonds.mask, kernel.derivative(bonds.length, horizon, dim), 0.0)
    return (dw / bonds.length)[..., None] * bonds.xi


# --- D, D*, N and the nonlocal gradient (Eq. 22-24) -------------------------------------------


@eqx.filter_jit
def nonlocal_divergence(G, omega, bonds: Bonds, volume) -> Array:
    """D(G)(x_i) = Σ_j [G(x_i, x_j) + G(x_j, x_i)] · ω_loc(x_i, x_j) V_j   (Eq. 22).

    G: vector two-point function (N, K, d), or a tensor one (N, K, m, d) taken row by row.
    Returns (N,) or (N, m).
    """
    _on_bonds("G", G, bonds)
    _on_bonds("omega", omega, bonds, 1)
    _points("volume", volume, bonds, (1,))
    s = G + bonds.reverse(G)
    flux = jnp.einsum("nk...d,nkd->nk...", s, omega) * _bond_volume(bonds, volume, s.ndim - 3)
    return bonds.sum(flux)


@eqx.filter_jit
def nonlocal_adjoint(u, omega, bonds: Bonds) -> Array:
    """D*(u)(x_i, x_j) = −[u(x_j) − u(x_i)] ω_loc(x_i, x_j)   (Eq. 23).

    u: scalar (N,) or vector (N, m) point function. Returns (N, K, d) or (N, K, m, d)
    (the outer product u ⊗ ω_loc for vector u, so that D(D*(u)) acts row by row).
    """
    _points("u", u, bonds, (1, 2))
    _on_bonds("omega", omega, bonds, 1)
    du = bonds.difference(u)
    out = -(du[..., None] * (omega if u.ndim == 1 else omega[..., None, :]))
    return jnp.where(_expand(bonds.mask, out.ndim), out, 0.0)


@eqx.filter_jit
def interaction(G, omega, bonds: Bonds, volume) -> Array:
    """N(G)(x) = −Σ_{y ∈ Ω ∪ Ω_I} [G(x, y) + G(y, x)] · ω_loc(x, y) V_y   (Eq. 24),
    meaningful at points x of the interaction layer Ω_I. Nonlocal Gauss (Eq. 25):
    Σ_Ω D(G) V = Σ_{Ω_I} N(G) V."""
    return -nonlocal_divergence(G, omega, bonds, volume)


@eqx.filter_jit
def nonlocal_gradient(u, omega, bonds: Bonds, volume) -> Array:
    """G(u)(x_i) = Σ_j [u(x_j) − u(x_i)] ⊗ ω_loc(x_i, x_j) V_j = −Σ_j D*(u)_ij V_j.

    With ω_loc = −∇_y W(y − x, ε) of a unit-integral kernel it tends to ∇u as ε → 0
    (the gradient counterpart of Eq. 33). u: (N,) -> (N, d); (N, m) -> (N, m, d).
    """
    star = nonlocal_adjoint(u, omega, bonds)
    return -bonds.sum(star * _bond_volume(bonds, volume, star.ndim - 2))


# --- PD shape tensor and deformation gradient (Eq. 47-50) --------------------------------------


@eqx.filter_jit
def shape_tensor(influence, bonds: Bonds, volume) -> Float[Array, "N d d"]:
    """K_i = Σ_j ω⟨ξ⟩ ξ ⊗ ξ V_j   (Eq. 47)."""
    _on_bonds("influence", influence, bonds, 0)
    _points("volume", volume, bonds, (1,))
    xi = bonds.xi
    w = influence * bonds.neighbour(volume)
    return bonds.sum(w[..., None, None] * xi[..., :, None] * xi[..., None, :])


#: largest condition number λ_max/λ_min of a shape tensor K_i accepted by the solvers and by
#: :func:`check_shape_tensors` (refused beyond it, never regularised)
MAX_CONDITION = 1e6


@eqx.filter_jit
def shape_tensor_condition(shape) -> Float[Array, " N"]:
    """Condition number λ_max/λ_min of every shape tensor K_i (symmetric positive semi-definite,
    (N, d, d) from :func:`shape_tensor`); inf where K_i is singular (λ_min <= 0) or not finite.

    A regular interior neighbourhood gives 1; a corner of a grid at m = δ/Δx = 1.5 gives about 2.
    K_i is singular when the neighbours of i are collinear (or coplanar in 3-D), e.g. for a single
    row of particles, and ill-conditioned when they nearly are.
    """
    lam = jnp.linalg.eigvalsh(shape)
    lo, hi = lam[..., 0], lam[..., -1]
    cond = hi / jnp.where(lo > 0, lo, 1.0)
    return jnp.where((lo > 0) & jnp.isfinite(cond), cond, jnp.inf)


def check_shape_tensors(shape, x=None, max_condition: float = MAX_CONDITION) -> None:
    """Raise ValueError naming the particles whose shape tensor K_i is singular or has a
    condition number above ``max_condition`` (host side; needs concrete values). Such particles
    have too few, or nearly collinear, neighbours: raise the horizon ratio m = δ/Δx, or remove
    them. gpd-jax refuses them rather than regularising K (a pseudo-inverse would silently drop
    the deformation along the missing directions)."""
    cond = np.asarray(shape_tensor_condition(shape))
    bad = np.flatnonzero(~(cond <= max_condition))
    if bad.size:
        where = [f"{i}" + ("" if x is None else f" at {np.asarray(x[i]).tolist()}") + f" (cond {cond[i]:.3g})" for i in bad[:5]]
        raise ValueError(
            f"the shape tensor K_i is singular or ill-conditioned (condition number > max_condition = {max_condition:.3g}) "
            f"at {bad.size} particle(s), e.g. particle {', '.join(where)}; their neighbours are (nearly) collinear: "
            "increase the horizon ratio m = δ/Δx or remove these particles"
        )


def error_if_ill_conditioned(x, shape, max_condition: float = MAX_CONDITION):
    """``x`` unchanged, with an in-jit check (``eqx.error_if``) that every K_i has a condition
    number <= ``max_condition``; works under jit, vmap and autodiff."""
    cond = jax.lax.stop_gradient(shape_tensor_condition(shape))
    return eqx.error_if(
        x, jnp.any(~(cond <= max_condition)),
        f"a shape tensor K_i is singular or ill-conditioned (condition number > {max_condition:.3g}); "
        "call gpd_jax.operators.check_shape_tensors outside jit to see which particles",
    )


@eqx.filter_jit
def deformation_gradient(u, influence, bonds: Bonds, volume, shape=None) -> Float[Array, "N d d"]:
    """F_i = I + [Σ_j ω⟨ξ⟩ (u_j − u_i) ⊗ ξ V_j] K_i^{-1}   (Eq. 50).

    ``shape`` is K from :func:`shape_tensor` (computed when omitted). Exact for affine u.
    """
    _points("u", u, bonds, (2,))
    d = _dim(bonds)
    if u.shape[1] != d:
        raise ValueError(f"u must have shape (N, {d}) to match the bonds' dimension; got {u.shape}")
    shape = shape_tensor(influence, bonds, volume) if shape is None else shape
    w = influence * bonds.neighbour(volume)
    a = bonds.sum(w[..., None, None] * bonds.difference(u)[..., :, None] * bonds.xi[..., None, :])
    return jnp.eye(d, dtype=a.dtype) + _right_solve(a, shape)


# --- corrected SPH (Eq. 61-63) -----------------------------------------------------------------


@eqx.filter_jit
def sph_correction(kernel_gradient, bonds: Bonds, volume) -> Float[Array, "N d d"]:
    """L_i = Σ_j ∇W_ij ⊗ (x_j − x_i) V_j, the corrected-SPH matrix (Eq. 61-62)."""
    _on_bonds("kernel_gradient", kernel_gradient, bonds, 1)
    _points("volume", volume, bonds, (1,))
    g = kernel_gradient * bonds.neighbour(volume)[..., None]
    return bonds.sum(g[..., :, None] * bonds.xi[..., None, :])


@eqx.filter_jit
def sph_deformation_gradient(u, kernel_gradient, bonds: Bonds, volume, correction=None) -> Float[Array, "N d d"]:
    """F_i = I + Σ_j (u_j − u_i) ⊗ L_i^{-1} ∇W_ij V_j   (Eq. 63).

    ``correction`` is L from :func:`sph_correction`. When ∇W_ij = ±ω⟨ξ⟩ ξ (|∇W|/|ξ| = ω, the
    condition under Eq. 64) this equals :func:`deformation_gradient`.
    """
    _points("u", u, bonds, (2,))
    d = _dim(bonds)
    if u.shape[1] != d:
        raise ValueError(f"u must have shape (N, {d}) to match the bonds' dimension; got {u.shape}")
    correction = sph_correction(kernel_gradient, bonds, volume) if correction is None else correction
    g = kernel_gradient * bonds.neighbour(volume)[..., None]
    b = bonds.sum(bonds.difference(u)[..., :, None] * g[..., None, :])
    return jnp.eye(d, dtype=b.dtype) + _right_solve(b, jnp.swapaxes(correction, -1, -2))


# --- helpers -----------------------------------------------------------------------------------


def _expand(mask, ndim):
    return jnp.reshape(mask, jnp.shape(mask) + (1,) * (ndim - jnp.ndim(mask)))


def _bond_volume(bonds: Bonds, volume, extra: int):
    """V_j on every bond, with ``extra`` trailing singleton axes."""
    v = bonds.neighbour(volume)
    return jnp.reshape(v, jnp.shape(v) + (1,) * extra)


def _right_solve(a, m):
    """a @ m^{-1} for batches of small matrices."""
    return jnp.swapaxes(jnp.linalg.solve(jnp.swapaxes(m, -1, -2), jnp.swapaxes(a, -1, -2)), -1, -2)
