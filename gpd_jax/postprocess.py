"""Derived fields: nonlocal strain and stress at the particles."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from . import operators
from .materials import elasticity_tensor
from .scene import Scene


def strain(u, scene: Scene) -> Float[Array, "N d d"]:
    """Small strain ε = sym(F) − I with F the PD deformation gradient of Eq. 50 (the scene's
    influence function, partial volumes included)."""
    F = operators.deformation_gradient(u, scene.influence(), scene.bonds, scene.particles.volume)
    return 0.5 * (F + jnp.swapaxes(F, -1, -2)) - jnp.eye(scene.dim)


def stress(u, scene: Scene) -> Float[Array, "N d d"]:
    """Cauchy stress σ = C : ε [Pa] of the material's effective continuum (plane stress,
    plane strain or 3-D), from the nonlocal strain of :func:`strain`."""
    m = scene.material
    C = elasticity_tensor(m.E, m.nu, m.plane, scene.dim)
    return jnp.einsum("abcd,ncd->nab", C, strain(u, scene))


def nearest(scene: Scene, points, among=None) -> np.ndarray:
    """Index of the particle nearest to each point (optionally only ``among`` an index set)."""
    x = np.asarray(scene.particles.x)
    candidates = np.arange(len(x)) if among is None else np.asarray(among)
    d = np.linalg.norm(x[candidates][None] - np.asarray(points, float)[:, None], axis=-1)
    return candidates[np.argmin(d, axis=1)]


def recovered_gradient(u, scene: Scene, point, *, radius=None, degree: int = 3, among=None) -> np.ndarray:
    """∇u at ``point`` (d×d, H_ab = ∂u_a/∂x_b) from a least-squares polynomial of ``degree``
    fitted to the particle displacements within ``radius`` (default 4.5 Δx) of the point — a
    local patch recovery (in the spirit of Zienkiewicz–Zhu) that can evaluate the gradient at
    a point on the boundary, where the nonlocal strain of :func:`strain` is one-sided. 2-D."""
    x = np.asarray(scene.particles.x)
    h = scene.particles.spacing
    radius = 4.5 * h if radius is None else radius
    cand = np.arange(len(x)) if among is None else np.asarray(among)
    near = cand[np.linalg.norm(x[cand] - np.asarray(point), axis=1) < radius]
    powers = [(i, j) for i in range(degree + 1) for j in range(degree + 1 - i)]
    if len(near) < len(powers):
        raise ValueError(f"radius {radius:.3g} m holds {len(near)} particles; a degree-{degree} fit needs {len(powers)}")
    s = (x[near] - np.asarray(point)) / h
    A = np.stack([s[:, 0] ** i * s[:, 1] ** j for i, j in powers], 1)
    coef = np.linalg.lstsq(A, np.asarray(u)[near], rcond=None)[0]
    return np.stack([coef[powers.index((1, 0))], coef[powers.index((0, 1))]], 1) / h


def recovered_stress_at(u, scene: Scene, point, **kwargs) -> np.ndarray:
    """Cauchy stress [Pa] at ``point`` from :func:`recovered_gradient` and the material's
    effective continuum."""
    m = scene.material
    H = recovered_gradient(u, scene, point, **kwargs)
    C = np.asarray(elasticity_tensor(m.E, m.nu, m.plane, scene.dim))
    return np.einsum("abcd,cd->ab", C, 0.5 * (H + H.T))
