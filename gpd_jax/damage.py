"""Bond breaking: the critical stretch from the fracture energy, sharp or smooth (differentiable)
bond survival, pre-cracks and the per-particle damage.

A damage model sits on the scene (``Scene(..., damage=CriticalStretch(G0))``); ``damage=None``
compiles no damage at all. The solver carries the bond history, the largest stretch every bond
has reached, as an array of the bond system's own shape ((N, K) on the gather, (K, G) on the
grid stencil, see :mod:`gpd_jax.bonds`), so that a bond once broken stays broken. The bond
survival μ_ij multiplies each bond's contribution to the force density (bond-based) or removes
the bond from the weighted volume, the dilatation and the force state (LPS).

The stretch is the model's own linearised one, s_ij = ξ·η/|ξ|² (η = u_j − u_i), the stretch of
which the linearised materials' bond energies are quadratic forms.

Pre-cracks (:func:`precrack`) remove the bonds that cross a segment (2-D) or a parallelogram
(3-D) when the scene is built: ``Scene(..., damage=..., cracks=[precrack(a, b)])``.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from . import kernels, stencil
from ._checks import finite_array, positive
from .bonds import Bonds

#: a particle's family counts as full when its weight Σ_j ω V_j is within this fraction of the largest
FULL_FAMILY = 1e-3


class CriticalStretch(eqx.Module):
    """The critical-stretch bond failure criterion, with the critical stretch s0 set by the
    fracture energy.

    A bond's survival μ_ij depends on the largest stretch s_max the bond has reached (its
    history, which only grows, so breaking is irreversible):

    - ``smooth = 0`` (sharp): μ = 1 while s_max < s0, 0 from then on;
    - ``smooth = w > 0``: μ = 1 − S((s_max − s0)/(w s0) + ½) with the C² step
      S(t) = 10t³ − 15t⁴ + 6t⁵ on [0, 1] (0 below, 1 above): a transition of width w·s0 centred
      on s0, so that every result is differentiable in the fracture energy, E, δ and the loads.
      As w → 0 it tends to the sharp model; the energy a bond dissipates, ∫ μ(s) c s ds, differs
      from the sharp value by O(w²).

    The critical stretch follows from G0 = Γ s0², where Γ [J/m²] is the energy per unit crack
    area held by the bonds that cross a plane when each of them has unit stretch and no other
    bond is stretched (:meth:`crack_energy`). For bond-based PD, Γ s0² is the energy of the
    bonds crossing the crack at s0 (Silling & Askari 2005, Eq. 26: s0 = sqrt(5 G0/(9 κ δ)) in
    3-D; Ha & Bobaru 2010: s0 = sqrt(4π G0/(9 E δ)) in 2-D plane stress, both for constant
    influence; :func:`continuum_critical_stretch`); for LPS it is the state-based energy of
    that bond state, dilatation included (Madenci & Oterkus 2014, §6.2, whose closed forms are
    those of the influence δ/|ξ|). Γ is computed from the scene's discrete bonds, not the
    continuum integral: the particles' bond sums with the material's calibrated bond
    stiffnesses, influence functions and partial volumes, at the particles of the bulk. On a
    regular grid the continuum formula misses the discrete crack energy by several per cent at
    m = 3 (the energy of a crack would then not be G0); the discrete Γ makes it exact there for
    cracks along the grid's axes (and cracks between two rows of particles).

    Attributes:
        fracture_energy: G0 [J/m²] > 0 (differentiable).
        smooth: w >= 0, the transition width in units of s0 (differentiable; 0 is sharp).
    """

    fracture_energy: Float[Array, ""]
    smooth: Float[Array, ""]

    def __init__(self, fracture_energy, smooth=0.0):
        self.fracture_energy = jnp.asarray(fracture_energy, dtype=float)
        self.smooth = jnp.asarray(smooth, dtype=float)

    def __check_init__(self):
        positive("fracture_energy", self.fracture_energy)
        positive("smooth", self.smooth, allow_zero=True)

    def crack_energy(self, scene, data) -> Float[Array, ""]:
        """Γ [J/m²]: the crack energy per unit area at unit bond stretch (see the class)."""
        return crack_energy(scene, data)

    def critical_stretch(self, scene, data=None) -> Float[Array, ""]:
        """s0 = sqrt(G0 / Γ) [-] for the scene's material and bonds (``data``: the material's
        bond data, computed when None). :func:`critical_stretch` is the compiled form."""
        data = scene.material.bond_data(scene) if data is None else data
        return jnp.sqrt(self.fracture_energy / crack_energy(scene, data))

    def survival(self, history, s0):
        """Bond survival μ in [0, 1] from the history maximum stretch ``history`` (bond shaped)."""
        w = self.smooth
        width = jnp.where(w > 0, w * s0, 1.0)
        t = jnp.clip((history - s0) / width + 0.5, 0.0, 1.0)
        ramp = 1.0 - t**3 * (10.0 + t * (6.0 * t - 15.0))
        return jnp.where(w > 0, ramp, jnp.where(history < s0, 1.0, 0.0)).astype(history.dtype)

    def bond_survival(self, history, s0, intact):
        """μ_ij of every bond: :meth:`survival`, and 0 on the bonds that ``intact`` (the
        pre-cracks) removes."""
        return jnp.where(intact, self.survival(history, s0), jnp.zeros((), history.dtype))


@eqx.filter_jit
def critical_stretch(scene) -> Float[Array, ""]:
    """The critical stretch s0 [-] of the scene's damage model (:meth:`CriticalStretch.critical_stretch`),
    compiled once per scene structure."""
    if scene.damage is None:
        raise ValueError("critical_stretch: the scene has no damage model (scene.damage is None)")
    return scene.damage.critical_stretch(scene)


def bond_stretch(u, bonds: Bonds):
    """Linearised bond stretch s_ij = ξ·(u_j − u_i)/|ξ|² [-], bond shaped; 0 on empty slots.
    Summed component by component: on the grid stencil from shifted slices of the component
    planes of u, on the gather from gathers of (N,) columns with its ``xi_components``, which
    XLA:CPU runs faster than a difference of (N, d) rows (a trailing axis of length d)."""
    d = u.shape[1]
    components = getattr(bonds, "xi_components", None)
    if isinstance(bonds, stencil.GridStencil):
        s = _stencil_stretch(u, bonds)
    elif components is not None:
        s = sum(components[a] * bonds.difference(u[:, a]) for a in range(d))
    else:
        eta = bonds.difference(u)
        s = sum(bonds.xi[..., a] * eta[..., a] for a in range(d))
    s = s / bonds.length**2
    return jnp.where(bonds.mask, s, jnp.zeros((), s.dtype))


def _stencil_stretch(u, bonds):
    """The stencil's ξ·η (K, G) from the displacement's component planes (G,), read at node + step_k
    slot by slot (a loop of contiguous slices)."""
    d, n = u.shape[1], bonds.nodes
    plane = [bonds._padded(u[:, a]) for a in range(d)]
    centre = [bonds._at(p, 0) for p in plane]
    steps = jnp.asarray(bonds.steps, jnp.int32) + bonds._base
    xi = bonds.xi[:, 0]

    def body(k, out):
        at = lambda p: jax.lax.dynamic_slice_in_dim(p, steps[k], n, 0)  # noqa: E731
        return out.at[k].set(sum(xi[k, a] * (at(plane[a]) - centre[a]) for a in range(d)))

    return jax.lax.fori_loop(0, len(bonds.offsets), body, jnp.zeros((len(bonds.offsets), n), u.dtype), unroll=stencil.UNROLL)


def initial_history(scene):
    """The bond history of an unloaded body: zeros of the bond system's shape."""
    return jnp.zeros(jnp.shape(scene.bonds.mask), scene.prescribed.dtype)


def update_history(history, u, bonds: Bonds):
    """The history maximum stretch after displacements u: max(history, s(u))."""
    return jnp.maximum(history, bond_stretch(u, bonds))


def particle_damage(survival, scene) -> Float[Array, " N"]:
    """φ_i = 1 − Σ_j μ_ij ω_ij V_j / Σ_j ω_ij V_j [-] (0 intact, 1 every bond broken; 0 on a
    particle without bonds, e.g. the padding of a partitioned scene)."""
    bonds = scene.bonds
    w = scene.influence() * bonds.neighbour(scene.volume)
    total = bonds.sum(w)
    kept = bonds.sum(w * survival)
    return jnp.where(total > 0, 1.0 - kept / jnp.where(total > 0, total, 1.0), 0.0)


def _bulk_mask(scene):
    """Particles deep in the bulk: a full family (Σ_j ω V_j within ``FULL_FAMILY`` of the
    largest) whose neighbours all have full families too; the full ones where there are none."""
    bonds = scene.bonds
    w = jax.lax.stop_gradient(scene.influence() * bonds.neighbour(scene.volume))
    total = bonds.sum(w)
    full = total >= (1.0 - FULL_FAMILY) * jnp.max(total)
    deep = full & (bonds.sum(w * bonds.neighbour(full.astype(w.dtype))) >= (1.0 - FULL_FAMILY) * total)
    return jnp.where(jnp.any(deep), deep, full)


def crack_energy(scene, data) -> Float[Array, ""]:
    """Γ [J/m²]: energy per unit area of a plane crack whose crossing bonds all have unit
    stretch, from the scene's discrete bonds (``data``: the material's bond data).

    For particle i and a plane at signed distance z along the normal n, W_i(z) is the
    material's strain energy density (:meth:`~gpd_jax.materials.Material.bond_state_energy`)
    of the bond state with e_ij = |ξ| on the bonds that cross the plane (0 < z < ξ·n or
    ξ·n < z < 0) and 0 on the others; the energy per unit area of the plane is
    Γ_i = ∫ W_i(z) dz (the particles of a column across the plane sit at every z). The integral
    is a midpoint sum with steps of Δx on a grid (exact there: W_i(z) only changes at the rows
    of the grid) and Δx/4 on other clouds; Γ is the mean of Γ_i over the bulk particles and the
    d axis normals.
    """
    bonds = scene.bonds
    material = scene.material
    d = scene.dim
    h = scene.particles.spacing
    dz = h if scene.lattice else 0.25 * h
    reach = float(getattr(bonds, "radius", None) or float(jnp.max(jnp.where(bonds.mask, bonds.length, 0.0))))
    rows = int(math.ceil(reach / dz))
    z = (np.arange(-rows, rows) + 0.5) * dz
    normals = np.repeat(np.arange(d), z.size)
    z = np.tile(z, d)
    dtype = scene.prescribed.dtype
    xi = bonds.xi

    def energy(k, acc):
        a, zk = jnp.asarray(normals)[k], jnp.asarray(z, dtype)[k]
        xn = jnp.take(xi, a, axis=-1)
        cross = jnp.where(zk > 0, xn > zk, xn < zk)
        e = jnp.where(cross, bonds.length, jnp.zeros((), dtype))
        return acc + material.bond_state_energy(e, scene, data)

    total = jax.lax.fori_loop(0, int(z.size), energy, jnp.zeros(bonds.n_points, dtype))
    bulk = _bulk_mask(scene)
    gamma = dz / d * total
    return jnp.sum(jnp.where(bulk, gamma, 0.0)) / jnp.sum(bulk)


def continuum_critical_stretch(fracture_energy, E, horizon, plane: str, kernel="constant"):
    """The bond-based critical stretch of the continuum [-], for the micromodulus of
    :func:`gpd_jax.materials.micromodulus` with influence φ (moments M_p = ∫_0^1 φ q^p dq):

    - 3-D: G0 = (3/2) E δ (M_4/M_3) s0²; constant φ: s0 = sqrt(5 G0/(6 E δ)) = sqrt(5 G0/(9 κ δ))
      (Silling & Askari 2005, Eq. 26, ν = 1/4);
    - plane stress: G0 = (3/π) E δ (M_3/M_2) s0²; constant φ: s0 = sqrt(4π G0/(9 E δ))
      (Ha & Bobaru 2010, ν = 1/3);
    - plane strain: G0 = (16/(5π)) E δ (M_3/M_2) s0² (ν = 1/4).

    These integrate the pair energy ½ c φ s0² |ξ| over the bonds crossing a plane; the discrete
    bonds of a grid differ from the integral (:class:`CriticalStretch` uses the discrete sum).
    """
    kernel = kernels.get(kernel)
    if plane == "3d":
        coefficient = 1.5 * kernel.moment(4) / kernel.moment(3)
    elif plane == "plane_stress":
        coefficient = 3.0 / math.pi * kernel.moment(3) / kernel.moment(2)
    elif plane == "plane_strain":
        coefficient = 16.0 / (5.0 * math.pi) * kernel.moment(3) / kernel.moment(2)
    else:
        raise ValueError(f"unknown plane {plane!r}; allowed: 'plane_stress', 'plane_strain', '3d'")
    return jnp.sqrt(fracture_energy / (coefficient * E * horizon))


class PreCrack(eqx.Module):
    """A pre-crack: a segment from ``points[0]`` to ``points[1]`` (2-D), or the parallelogram
    ``points[0] + a points[1] + b points[2]``, 0 <= a, b <= 1 (3-D: a corner and two edge
    vectors) [m]. Built by :func:`precrack`."""

    points: np.ndarray = eqx.field(converter=lambda p: np.asarray(p, dtype=float))

    @property
    def dim(self) -> int:
        return self.points.shape[1]

    def cuts(self, x_i, x_j):
        """Whether the bonds from x_i to x_j (arrays (..., d)) cross the crack (NumPy)."""
        if self.dim == 2:
            a, b = self.points
            side = lambda p, q, r: (q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1]) - (q[..., 1] - p[..., 1]) * (r[..., 0] - p[..., 0])  # noqa: E731
            return (side(a, b, x_i) * side(a, b, x_j) < 0) & (side(x_i, x_j, a) * side(x_i, x_j, b) <= 0)
        corner, ea, eb = self.points
        normal = np.cross(ea, eb)
        di, dj = (x_i - corner) @ normal, (x_j - corner) @ normal
        crossing = di * dj < 0
        t = np.where(crossing, di / np.where(crossing, di - dj, 1.0), 0.0)
        p = x_i + t[..., None] * (x_j - x_i) - corner
        # coordinates of p in the basis (ea, eb) of the plane
        g = np.array([[ea @ ea, ea @ eb], [ea @ eb, eb @ eb]])
        ab = np.linalg.solve(g, np.stack([p @ ea, p @ eb], -1)[..., None])[..., 0]
        return crossing & np.all((ab >= 0) & (ab <= 1), axis=-1)


def precrack(*points) -> PreCrack:
    """A pre-crack whose crossing bonds are removed when the scene is built
    (``Scene(..., cracks=[...])``).

    2-D: ``precrack(start, end)``, a segment [m]. 3-D: ``precrack(corner, edge_a, edge_b)``, the
    parallelogram corner + a edge_a + b edge_b (0 <= a, b <= 1) [m]. A bond is cut when it
    crosses the segment (parallelogram) strictly from one side of its line (plane) to the
    other: particles should not sit on the crack itself (place it between two rows of a grid).
    """
    pts = [np.asarray(p, dtype=float) for p in points]
    for k, p in enumerate(pts):
        finite_array(f"precrack point {k}", p)
    if len(pts) == 2 and all(p.shape == (2,) for p in pts):
        if np.allclose(pts[0], pts[1]):
            raise ValueError(f"precrack: start and end must differ; both are {pts[0].tolist()}")
    elif len(pts) == 3 and all(p.shape == (3,) for p in pts):
        if np.linalg.norm(np.cross(pts[1], pts[2])) <= 1e-12 * np.linalg.norm(pts[1]) * np.linalg.norm(pts[2]) or not (
                np.any(pts[1]) and np.any(pts[2])):
            raise ValueError(f"precrack: the edge vectors {pts[1].tolist()} and {pts[2].tolist()} must be non-zero and not "
                             "parallel")
    else:
        raise ValueError("precrack takes two 2-D points (start, end of a segment) or three 3-D vectors (corner, edge_a, "
                         f"edge_b of a parallelogram); got {len(pts)} of shapes {[p.shape for p in pts]}")
    return PreCrack(np.stack(pts))


def intact_bonds(cracks, particles, bonds: Bonds, name: str = "cracks") -> Bool[Array, "..."]:
    """The bond mask (bond shaped) with the bonds that cross any of ``cracks`` removed. Raises
    ValueError for a crack of the wrong dimension or one that cuts no bond (outside the body)."""
    mask = np.asarray(bonds.mask)
    intact = mask.copy()
    if not cracks:
        return jnp.asarray(intact)
    x = jnp.asarray(particles.x)
    x_i = np.asarray(bonds.here(x))
    x_j = np.asarray(bonds.neighbour(x))
    x_i = np.broadcast_to(x_i, x_j.shape)
    lo, hi = np.asarray(particles.x).min(0), np.asarray(particles.x).max(0)
    for k, crack in enumerate(cracks):
        if not isinstance(crack, PreCrack):
            raise TypeError(f"{name}[{k}] must be a gpd_jax.damage.precrack(...); got {type(crack).__name__}")
        if crack.dim != particles.dim:
            raise ValueError(f"{name}[{k}] is a {crack.dim}-D crack; the particles are {particles.dim}-D")
        cut = crack.cuts(x_i, x_j) & mask
        if not cut.any():
            raise ValueError(f"{name}[{k}] (points {crack.points.tolist()}) cuts no bond: it lies outside the body "
                             f"(particles span {lo.tolist()} to {hi.tolist()} m) or between two bonds' ends")
        intact &= ~cut
    return jnp.asarray(intact)
