"""One problem: particles, bonds, horizon, material, boundary conditions and loads."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from . import kernels, operators
from ._checks import finite_array, is_concrete, positive
from .bonds import Bonds
from .geometry import Particles
from .kernels import Kernel
from .materials import Material


def _indices(name: str, indices, n: int) -> np.ndarray:
    idx = np.asarray(indices)
    if idx.ndim != 1 or (idx.size and not np.issubdtype(idx.dtype, np.integer)):
        raise ValueError(f"{name} must be a 1-D array of particle indices; got dtype {idx.dtype}, shape {idx.shape}")
    if idx.size == 0:
        raise ValueError(f"{name} must not be empty: it selects no particle")
    if idx.min() < 0 or idx.max() >= n:
        raise ValueError(f"{name} must hold indices in [0, {n - 1}]; got values in [{idx.min()}, {idx.max()}]")
    return idx


class Dirichlet(eqx.Module):
    """Prescribed displacement ``value`` [m] (a (d,) vector, or (n, d) for each particle) on
    the particles ``indices``, for the displacement ``components`` (default all)."""

    indices: Int[Array, " n"]
    value: Float[Array, "..."] = 0.0
    components: tuple[int, ...] | None = eqx.field(static=True, default=None)


class Ghost(eqx.Module):
    """Ghost particles whose displacement copies a partner's, scaled: u_i = scale · u_source(i).
    With scale = −1 and partners mirrored across a clamped edge this is an antisymmetric
    (mirrored) clamp: the odd extension makes u = 0 on the edge itself rather than on a rigid
    layer, at the price of a non-symmetric operator (GMRES instead of CG)."""

    indices: Int[Array, " n"]
    sources: Int[Array, " n"]
    scale: float = -1.0


class BodyForce(eqx.Module):
    """A body force density ``density`` [N/m^3] ((d,) vector) on the particles ``indices``."""

    indices: Int[Array, " n"]
    density: Float[Array, " d"]


class Traction(eqx.Module):
    """A surface traction ``traction`` [Pa] ((d,) vector) acting on a boundary of measure
    ``area`` [m^2] (2-D: edge length × thickness), applied as a uniform body force density on
    the boundary layer of particles ``indices``: b = traction · area / Σ_layer V_i, so the total
    force is exact whatever the layer's thickness."""

    indices: Int[Array, " n"]
    traction: Float[Array, " d"]
    area: float


class Scene(eqx.Module):
    """A GPD problem. Float leaves (``horizon``, the material's E, ν, density, thickness,
    ``prescribed``, ``body_force``) can be swapped with ``eqx.tree_at`` and differentiated;
    static fields (kernels, ``continuity``) decide what is compiled.

    Attributes:
        particles: the reference cloud.
        bonds: the bond system (e.g. a :class:`~gpd_jax.neighbours.NeighbourList` built for a
            ``horizon_max`` >= ``horizon``).
        material: the constitutive model.
        horizon: δ [m].
        kernel: the influence function ω of the bond sums (partial volumes included).
        sph_kernel: the SPH kernel of the continuity equation.
        fixed: (N, d) True where the displacement is not an unknown (prescribed or ghost).
        prescribed: (N, d) prescribed displacements [m] (0 where free).
        ghost_source, ghost_scale: (N,) ghost particles take u_i = scale_i u_source(i);
            every other particle is its own source with scale 1.
        body_force: (N, d) external body force density b [N/m^3], tractions included.
        sets: named particle index sets.
        continuity: evolve the density with the nonlocal continuity equation (Eq. 78/85).
    """

    particles: Particles
    bonds: Bonds
    material: Material
    horizon: Float[Array, ""]
    fixed: Bool[Array, "N d"]
    prescribed: Float[Array, "N d"]
    body_force: Float[Array, "N d"]
    ghost_source: Int[Array, " N"]
    ghost_scale: Float[Array, " N"]
    sets: dict
    kernel: Kernel = eqx.field(default=kernels.constant)
    sph_kernel: Kernel = eqx.field(default=kernels.cubic_spline)
    continuity: bool = eqx.field(static=True, default=False)
    has_ghosts: bool = eqx.field(static=True, default=False)

    def __init__(
        self,
        particles: Particles,
        bonds: Bonds,
        material: Material,
        horizon,
        *,
        dirichlet=(),
        ghosts=(),
        loads=(),
        sets=None,
        kernel: Kernel | str = "constant",
        sph_kernel: Kernel | str = "cubic_spline",
        continuity: bool = False,
    ):
        n, d = particles.x.shape
        dtype = particles.x.dtype
        self.particles, self.bonds, self.material = particles, bonds, material
        self.horizon = jnp.asarray(horizon, dtype)
        self.kernel, self.sph_kernel = kernels.get(kernel), kernels.get(sph_kernel)
        self.continuity = bool(continuity)
        self.sets = {k: jnp.asarray(v) for k, v in (sets or {}).items()}
        fixed = np.zeros((n, d), bool)
        prescribed = np.zeros((n, d))
        for k, bc in enumerate(dirichlet):
            idx = _indices(f"dirichlet[{k}].indices", bc.indices, n)
            comps = list(range(d)) if bc.components is None else list(bc.components)
            if any(c < 0 or c >= d for c in comps):
                raise ValueError(f"dirichlet[{k}].components must lie in [0, {d - 1}]; got {comps}")
            finite_array(f"dirichlet[{k}].value", bc.value)
            value = np.broadcast_to(np.asarray(bc.value, float), (idx.size, d))
            fixed[np.ix_(idx, comps)] = True
            prescribed[np.ix_(idx, comps)] = value[:, comps]
        source, scale = np.arange(n), np.ones(n)
        for k, g in enumerate(ghosts):
            idx = _indices(f"ghosts[{k}].indices", g.indices, n)
            src = _indices(f"ghosts[{k}].sources", g.sources, n)
            if src.shape != idx.shape:
                raise ValueError(f"ghosts[{k}].sources must match indices in shape {idx.shape}; got {src.shape}")
            if np.any(fixed[src]) or np.any(np.isin(src, idx)):
                raise ValueError(f"ghosts[{k}].sources must be free particles, not prescribed or ghost ones")
            source[idx], scale[idx] = src, g.scale
            fixed[idx] = True
        body = np.zeros((n, d))
        vol = np.asarray(particles.volume)
        for k, load in enumerate(loads):
            idx = _indices(f"loads[{k}].indices", load.indices, n)
            if isinstance(load, Traction):
                finite_array(f"loads[{k}].traction", load.traction)
                positive(f"loads[{k}].area", load.area)
                density = np.asarray(load.traction, float) * load.area / vol[idx].sum()
            elif isinstance(load, BodyForce):
                finite_array(f"loads[{k}].density", load.density)
                density = np.asarray(load.density, float)
            else:
                raise TypeError(f"loads[{k}] must be a BodyForce or a Traction; got {type(load).__name__}")
            if density.shape != (d,):
                raise ValueError(f"loads[{k}] must be a vector of shape ({d},); got shape {density.shape}")
            np.add.at(body, idx, density)
        if np.any(fixed & (body != 0)):
            i = int(np.argwhere(fixed & (body != 0))[0, 0])
            raise ValueError(f"loads act on prescribed displacement components (e.g. particle {i}); a load there has no effect")
        self.fixed = jnp.asarray(fixed)
        self.prescribed = jnp.asarray(prescribed, dtype)
        self.body_force = jnp.asarray(body, dtype)
        self.ghost_source = jnp.asarray(source, jnp.int32)
        self.ghost_scale = jnp.asarray(scale, dtype)
        self.has_ghosts = bool(len(ghosts))

    def __check_init__(self):
        material, particles = self.material, self.particles
        material.check_scene(self)
        if not is_concrete(self.horizon):
            return
        positive("horizon", self.horizon)
        h = particles.spacing
        if float(self.horizon) < h:
            raise ValueError(f"horizon must be >= the particle spacing {h} m; got {float(self.horizon)}")
        reach = getattr(self.bonds, "radius", None)
        slack = max(1e-12, 4 * float(jnp.finfo(self.horizon.dtype).eps)) * reach if reach is not None else 0.0  # float32 too
        if reach is not None and float(self.horizon) > reach - 0.5 * h + slack:
            raise ValueError(
                f"horizon must be <= the neighbour list's horizon_max = {reach - 0.5 * h:.6g} m "
                f"(rebuild the list for a larger horizon_max); got {float(self.horizon)}"
            )

    @property
    def dim(self) -> int:
        return self.particles.dim

    def constrain(self, u):
        """u with the Dirichlet values and the ghost copies imposed."""
        u = jnp.where(self.fixed, self.prescribed, u)
        return self.ghost_scale[:, None] * u[self.ghost_source] if self.has_ghosts else u

    def influence(self):
        """ω(|ξ|, δ) × partial volume on every bond (the weight of every bond sum)."""
        return operators.influence(self.kernel, self.bonds, self.horizon, spacing=self.particles.spacing)
