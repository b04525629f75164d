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

