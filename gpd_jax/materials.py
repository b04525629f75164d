"""Constitutive models. Each is an ``eqx.Module`` whose float leaves (E, ν, density, thickness)
can be differentiated; the kind of model and its options are static.

A material turns a displacement field into the internal force density f_i [N/m^3] of the
momentum equation (Eq. 85): ``force_density(u, scene, bond_data)``. Quantities that do not
change during a solve (bond stiffnesses, weighted volumes, surface-correction factors) come from
``bond_data(scene)``, computed once per solve and passed back in. All bond sums go through the
scene's :class:`~gpd_jax.bonds.Bonds`, so the models run on any bond representation.
"""

from __future__ import annotations

import abc
import math
from typing import Any, ClassVar

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from . import kernels, operators
from ._checks import choice, in_range, positive

#: the :class:`gpd_jax.scene.Scene` a material's methods are handed; a scene holds its material, so
#: this module sits above ``scene`` in the import layers and names the class without importing it
Scene = Any

PLANES = ("plane_stress", "plane_strain", "3d")
CALIBRATIONS = ("auto", "continuum", "directional", "cloud")


def lame(E, nu, plane: str):
    """(λ, μ) of the effective 2-D or 3-D isotropic continuum [Pa]; plane stress uses
    λ* = 2λμ/(λ + 2μ) so that the in-plane response is that of a thin plate."""
    lam = E * nu / ((1 + nu) * (1 - 2 * nu))
    mu = E / (2 * (1 + nu))
    if plane == "plane_stress":
        lam = 2 * lam * mu / (lam + 2 * mu)
    return lam, mu


def elasticity_tensor(E, nu, plane: str, dim: int):
    """C_abcd = λ δ_ab δ_cd + μ (δ_ac δ_bd + δ_ad δ_bc) of the effective continuum."""
    lam, mu = lame(E, nu, plane)
    eye = jnp.eye(dim)
    return (
        lam * jnp.einsum("ab,cd->abcd", eye, eye)
        + mu * (jnp.einsum("ac,bd->abcd", eye, eye) + jnp.einsum("ad,bc->abcd", eye, eye))
    )


class Material(eqx.Module):
    """Common parameters of every model.

    Attributes:
        E: Young's modulus [Pa].
        nu: Poisson's ratio [-].
        density: mass density ρ [kg/m^3].
        thickness: plate thickness t [m] (2-D only): the bond-based micromodulus has 1/t and
            the scene's volumes (:attr:`Scene.volume`) scale with t, so the internal force
            density does not depend on it; forces and masses do.
        plane: "plane_stress", "plane_strain" or "3d" (static).
    """

    #: whether −∂f/∂u is symmetric (V-weighted), i.e. CG applies to the static solve
    symmetric: ClassVar[bool] = True
    #: whether f(u) is linear and the static solve should apply f itself as its operator where
    #: the bonds unroll their slot loop (:attr:`Bonds.unrolls`), rather than ``jax.linearize``,
    #: which hoists the primal work out of the iterations but streams it back as (K, N) arrays
    #: (faster for the unrolled bond-based sum; ``jax.linearize`` is faster on the gather, the
    #: rolled stencil, and for LPS)
    direct_operator: ClassVar[bool] = False
    #: whether the model takes bond survival (a :mod:`gpd_jax.damage` model on the scene)
    supports_damage: ClassVar[bool] = False

    E: jnp.ndarray
    nu: jnp.ndarray
    density: jnp.ndarray
    thickness: jnp.ndarray
    plane: str = eqx.field(static=True)

    def __check_init__(self):
        choice("plane", self.plane, PLANES)
        positive("E", self.E)
        positive("density", self.density)
        positive("thickness", self.thickness)
        in_range("nu", self.nu, -1.0, 0.5)

    @property
    def dim(self) -> int:
        return 3 if self.plane == "3d" else 2

    def check_scene(self, scene: Scene) -> None:
        if scene.particles.dim != self.dim:
            raise ValueError(
                f"material plane={self.plane!r} needs {self.dim}-D particles; the scene's particles are {scene.particles.dim}-D"
            )

    def data_checks(self, scene: Scene, data) -> list:
        """Checks of the bond data that depend on values: a list of (bad (N,) bool, message).
        The solvers run them on the host before tracing (naming the particles) or, when the
        scene is traced, inside jit with ``eqx.error_if`` (``solve(..., checks=False)`` skips
        them). None by default."""
        return []

    @abc.abstractmethod
    def bond_data(self, scene: Scene):
        """Bond quantities constant during a solve (a pytree of arrays)."""

    @abc.abstractmethod
    def force_density(self, u, scene: Scene, data=None, survival=None):
        """Internal force density f_i [N/m^3] for displacements u (N, d) [m]; ``survival``
        (bond shaped, in [0, 1], or None for intact bonds) is the bond survival μ_ij of a
        damage model (:mod:`gpd_jax.damage`), for the models that support it."""

    def bond_state_energy(self, e, scene: Scene, data):
        """Strain energy density W_i [J/m^3] (N,) of the bond extension state e_ij [m] (bond
        shaped; e = ξ·η/|ξ| for a displacement field, but any state): the quantity whose
        integral across a crack plane sets the critical stretch of
        :class:`gpd_jax.damage.CriticalStretch`. Models without damage support do not define it."""
        raise NotImplementedError(f"{type(self).__name__} does not support damage")

    @abc.abstractmethod
    def bond_stiffness(self, scene: Scene, data):
        """A bond spring constant C_ij [N/m^6] (per unit volume squared, per metre of
        relative displacement) estimating the model's stiffness: the Jacobi preconditioner is
        built from it."""

    def stiffness_bound(self, scene: Scene, data):
        """A bond spring constant C_ij [N/m^6] whose Gershgorin sum bounds the model's
        stiffness: 2 Σ_j C_ij V_j ≥ the largest eigenvalue of −∂f/∂u (per unit volume). The
        stable time step (Silling & Askari 2005) and the fictitious density of adaptive dynamic
        relaxation are built from it. Default: :meth:`bond_stiffness`."""
        return self.bond_stiffness(scene, data)


def _init(self, E, nu, density, thickness, plane):
    self.E = jnp.asarray(E, dtype=float)
    self.nu = jnp.asarray(nu, dtype=float)
    self.density = jnp.asarray(density, dtype=float)
    self.thickness = jnp.asarray(thickness, dtype=float)
    self.plane = plane


def micromodulus(E, thickness, horizon, plane: str, kernel):
    """Bond-based micromodulus c [N/m^6] for influence φ: c = c_1 ∫_0^1 q^d dq / ∫_0^1 φ q^d dq,
    with the constant-influence values c_1 = 9E/(π t δ³) in plane stress (ν = 1/3),
    48E/(5π t δ³) in plane strain (ν = 1/4) and 12E/(π δ⁴) in 3-D (ν = 1/4) (Silling & Askari
    2005; Madenci & Oterkus 2014, §2.5). The ratio of moments keeps the strain energy of a
    homogeneous deformation equal to the continuum's for any influence function."""
    if plane == "plane_stress":
        c1 = 9 * E / (math.pi * thickness * horizon**3)
    elif plane == "plane_strain":
        c1 = 48 * E / (5 * math.pi * thickness * horizon**3)
    else:
        c1 = 12 * E / (math.pi * horizon**4)
    d = 3 if plane == "3d" else 2
    return c1 / ((d + 1) * kernel.moment(d))


class BondBased(Material):
    """Linearised micro-elastic (PMB) bond model of Eq. 81-84:
    f_i = Σ_j c ω(|ξ|) g_ij (ξ ⊗ ξ / |ξ|³)(u_j − u_i) V_j.

    The micromodulus for influence φ is c = c_1 ∫_0^1 q^d dq / ∫_0^1 φ(q) q^d dq (d = 2 or 3),
    given by :func:`micromodulus`. ν is fixed
    by the model: 1/3 in plane stress, 1/4 in plane strain and 3-D.

    ``calibration="directional"`` multiplies each bond by a + b h(n), h the lattice's degree-4
    harmonic of the bond direction n = ξ/|ξ| (:func:`_lattice_harmonic`: cos 4θ in 2-D, θ the
    bond's angle; n_x⁴ + n_y⁴ + n_z⁴ − 3/5 in 3-D), with a, b chosen so that the full lattice
    stencil of the grid spacing reproduces the continuum strain energy of *every* homogeneous
    strain (both independent fourth moments of the square or cubic lattice); without it the
    grid is anisotropic (about 5 % soft in shear at m = 3 in 2-D). ``"cloud"`` takes a + Σ b_k
    h_k(n) in the degree-4 harmonics of the direction (cos 4θ and sin 4θ in 2-D, the nine
    spherical harmonics of degree 4 in 3-D) from the bond moments of the cloud itself
    (:func:`_cloud_factor`): exact in the bulk of a lattice of any orientation, and it removes
    the anisotropy a slightly perturbed grid or a cloud of tetrahedra keeps. ``"continuum"`` keeps the
    continuum micromodulus alone. ``"auto"`` (default) is "directional" when the particles sit
    on a grid (:attr:`Scene.lattice`) and "cloud" otherwise.

    ``surface_correction="energy"`` applies the energy method (Madenci & Oterkus 2014, §4.2):
    per particle and direction a, g_i^a = W_a / W_i^a, the ratio of the continuum strain energy
    density of the uniaxial strain ε_aa to the discrete one; bond factor
    g_ij = [Σ_a (n_a / ḡ^a)²]^{-1/2}, ḡ^a = (g_i^a + g_j^a)/2, n = ξ/|ξ|. It also removes the
    discrete-sum stiffening of the bulk at finite m. ``None`` uses g_ij = 1.
    """

    direct_operator: ClassVar[bool] = True
    supports_damage: ClassVar[bool] = True

    surface_correction: str | None = eqx.field(static=True)
    calibration: str = eqx.field(static=True)

    def __init__(self, E, nu=None, density=7850.0, thickness=1.0, plane="plane_stress", surface_correction="energy",
                 calibration="auto"):
        fixed = 1 / 3 if plane == "plane_stress" else 0.25
        _init(self, E, fixed if nu is None else nu, density, thickness, plane)
        self.surface_correction = surface_correction
        self.calibration = calibration

    def __check_init__(self):  # runs after Material.__check_init__ (equinox checks the whole MRO)
        choice("surface_correction", self.surface_correction, (None, "energy"))
        choice("calibration", self.calibration, CALIBRATIONS)
        fixed = 1 / 3 if self.plane == "plane_stress" else 0.25
        if abs(float(self.nu) - fixed) > max(1e-9, 4 * float(jnp.finfo(jnp.asarray(self.nu).dtype).eps)):  # float32 too
            raise ValueError(
                f"nu must be {fixed:.6g} for the bond-based model in {self.plane} (bond-based PD has a fixed Poisson ratio); "
                f"got {float(self.nu)!r}; use StateBased or Correspondence for other values"
            )

    def bond_data(self, scene: Scene):
        self.check_scene(scene)
        c = micromodulus(self.E, self.thickness, scene.horizon, self.plane, scene.kernel)
        k = c * scene.influence() / scene.bonds.length**3
        factor = _angular_factor(self.calibration, scene)
        if factor == "directional":
            a, b = self._directional_factor(c, scene)
            k = k * (a + b * _bond_harmonic(scene.bonds))
        elif factor == "cloud":
            k = k * _cloud_factor(k * scene.bonds.neighbour(scene.volume) * scene.bonds.length**4, scene.bonds)
        if self.surface_correction == "energy":
            k = k * self._energy_factor(k, scene)
        return k

    def _directional_factor(self, c, scene: Scene):
        """(a, b) of the bond factor a + b h(n) (:func:`_lattice_harmonic`: cos 4θ in 2-D,
        n_x⁴ + n_y⁴ + n_z⁴ − 3/5 in 3-D) from the full square or cubic lattice stencil: the two
        independent fourth moments T_1111 = Σ k |ξ|⁴ n_x⁴ V and T_1122 = Σ k |ξ|⁴ n_x² n_y² V
        of the factored bonds equal 2 C_1111 and 2 C_1122 of the continuum."""
        off, r, wv = _lattice_stencil(scene)
        k = c * wv / r**3
        n = off / r[:, None]
        h = _lattice_harmonic(n)
        xx, xy = n[:, 0] ** 4, (n[:, 0] * n[:, 1]) ** 2
        r4 = k * r**4
        m1, m2 = jnp.sum(r4 * xx), jnp.sum(r4 * xx * h)
        n1, n2 = jnp.sum(r4 * xy), jnp.sum(r4 * xy * h)
        C = elasticity_tensor(self.E, self.nu, self.plane, self.dim)
        t1, t2 = 2 * C[0, 0, 0, 0], 2 * C[0, 0, 1, 1]  # T_1111 = 2 C_1111, T_1122 = 2 C_1122
        det = m1 * n2 - m2 * n1
        return (t1 * n2 - m2 * t2) / det, (m1 * t2 - n1 * t1) / det

    def _energy_factor(self, k, scene: Scene):
        bonds = scene.bonds
        vj = bonds.neighbour(scene.volume)
        c_aaaa = elasticity_tensor(self.E, self.nu, self.plane, self.dim)[0, 0, 0, 0]
        # W_i^a = ¼ Σ_j k_ij ξ_a⁴ V_j for ε_aa = 1;  continuum W_a = ½ C_aaaa
        w_pd = 0.25 * bonds.sum((k * vj)[..., None] * bonds.xi**4)
        # (N, d); a particle without bonds (a padding particle) takes 1, with a double where so
        # that its 1/0 reaches neither the value nor the derivatives
        g = jnp.where(w_pd > 0, 0.5 * c_aaaa / jnp.where(w_pd > 0, w_pd, 1.0), 1.0)
        if scene.has_ghosts:  # a ghost mirrors its source: it takes the source's factors
            g = g[scene.ghost_source]
        g_bar = 0.5 * (bonds.here(g) + bonds.neighbour(g))
        n = bonds.xi / bonds.length[..., None]
        return jnp.where(bonds.mask, jnp.sum((n / jnp.where(bonds.mask[..., None], g_bar, 1.0)) ** 2, -1) ** -0.5, 0.0)

    def force_density(self, u, scene: Scene, data=None, survival=None):
        k = self.bond_data(scene) if data is None else data
        if survival is not None:  # a broken bond carries no force
            k = k * survival
        return scene.bonds.projection_sum(u, scene.volume, k)

    def bond_state_energy(self, e, scene: Scene, data):
        """W_i = ¼ Σ_j k_ij e_ij² |ξ|² V_j (the pair energy ½ k (ξ·η)² V_i V_j split between i and j)."""
        bonds = scene.bonds
        return 0.25 * bonds.sum(data * e**2 * bonds.length**2 * bonds.neighbour(scene.volume))

    def bond_stiffness(self, scene: Scene, data):
        return data * scene.bonds.length**2  # c ω g / |ξ|


class StateBased(Material):
    """Linear peridynamic solid (LPS, ordinary state-based; Silling et al. 2007; 2-D forms of
    Le, Silling & Bobaru 2014), linearised in the displacement. With the strain energy density

        W_i = (κ/2) θ_i² + (α/(2 m_i)) Σ_j ω f_ij (e^d_ij)² V_j,
        e_ij = ξ·η/|ξ|,  m_i = Σ_j ω |ξ|² V_j,  θ_i = (d/m_i) Σ_j ω |ξ| e_ij V_j,  e^d = e − θ|ξ|/d,

    the force state is t_ij = ∂W_i/∂e_ij / V_j and f_i = Σ_j (t_ij + t_ji) ξ/|ξ| V_j, with
    κ = K, α = 15μ in 3-D and κ = λ* + μ, α = 8μ in 2-D (λ* of plane stress or strain, see
    :func:`lame`). Any ν in (−1, 1/2).

    ``calibration="directional"`` sets f_ij = a + b h(n_ij) (h of :func:`_lattice_harmonic`:
    cos 4θ in 2-D, n_x⁴ + n_y⁴ + n_z⁴ − 3/5 in 3-D) with a, b from the square or cubic
    lattice's moments S_k = Σ ω |ξ|² h^k V so that the deviatoric energy of every homogeneous
    strain is isotropic and exact (b = −a S1/S2, a = S0/(S0 − S1²/S2): Σ ω f |ξ|² V = m and
    Σ ω f |ξ|² h V = 0, which makes the cubic lattice's fourth moment isotropic as well as
    the square one's); ``"cloud"`` takes f in the degree-4 harmonics of the direction from the
    cloud's own moments
    (:func:`_cloud_factor`); ``"continuum"`` uses f = 1; ``"auto"`` (default) as for
    :class:`BondBased`.

    ``dilatation="consistent"`` (default) replaces the weight d|ξ|/m_i of the dilatation by
    ξ·B_i ξ/|ξ|, with the symmetric B_i solving Σ_j ω (ξ·B_i ξ) n⊗n V_j = I (n = ξ/|ξ|), so
    that θ_i = tr ε for every homogeneous strain ε at every particle, near free surfaces
    too, where the standard weight is not (a truncated family has an anisotropic second
    moment; the plate with a hole then comes out 1.4 % too stiff at Δx = 0.5 mm, and 0.09 % with
    the consistent weight, which lowers its L2 error against FEM from 1.6 % to 0.36 %, mirror
    clamp). In a full family B_i =
    (d/m_i) I and the two agree. A particle whose bond directions do not determine B_i
    (collinear neighbours) is refused like an ill-conditioned shape tensor. ``"standard"`` is
    the LPS dilatation of Silling et al.
    """

    supports_damage: ClassVar[bool] = True

    calibration: str = eqx.field(static=True)
    dilatation: str = eqx.field(static=True)

    def __init__(self, E, nu, density=7850.0, thickness=1.0, plane="plane_stress", calibration="auto",
                 dilatation="consistent"):
        _init(self, E, nu, density, thickness, plane)
        self.calibration = calibration
        self.dilatation = dilatation

    def __check_init__(self):
        choice("calibration", self.calibration, CALIBRATIONS)
        choice("dilatation", self.dilatation, ("consistent", "standard"))

    def bond_data(self, scene: Scene):
        self.check_scene(scene)
        bonds = scene.bonds
        w = scene.influence() * bonds.neighbour(scene.volume)  # ω V_j
        m = bonds.sum(w * bonds.length**2)
        if scene.has_ghosts:  # a ghost's neighbourhood is its source's, mirrored
            m = m[scene.ghost_source]
        f = jnp.ones_like(w)
        factor = _angular_factor(self.calibration, scene)
        if factor == "directional":
            off, r, wl = _lattice_stencil(scene)
            h = _lattice_harmonic(off / r[:, None])
            s0, s1, s2 = (jnp.sum(wl * r**2 * h**k) for k in range(3))
            a = s0 / (s0 - s1**2 / s2)
            f = a * (1.0 - s1 / s2 * _bond_harmonic(bonds))
        elif factor == "cloud":
            f = _cloud_factor(w * bonds.length**2, bonds)
        if self.dilatation == "standard":
            B = (self.dim / m)[:, None, None] * jnp.eye(self.dim)
        else:
            B = _from_mandel(_solve_mandel(self._dilatation_moment(w, bonds), self.dim), self.dim)
            if scene.has_ghosts:  # as m: the source's (the reflection of B's off-diagonal is neglected)
                B = B[scene.ghost_source]
        return w, m, f, B

    def _dilatation_moment(self, w, bonds):
        """Σ_j ω V_j |ξ|² n⊗n⊗n⊗n as a symmetric (N, p, p) matrix in Mandel notation, p = d(d+1)/2."""
        n = bonds.xi / bonds.length[..., None]
        pairs = _pairs(self.dim)
        scale = [1.0 if a == b else math.sqrt(2.0) for a, b in pairs]
        rows = [[bonds.sum(w * bonds.length**2 * n[..., a] * n[..., b] * n[..., c] * n[..., e]) * (sp * sq)
                 for sq, (c, e) in zip(scale, pairs)] for sp, (a, b) in zip(scale, pairs)]
        return jnp.stack([jnp.stack(r, -1) for r in rows], -2)

    def data_checks(self, scene: Scene, data):
        """With the consistent dilatation, the fourth moment that determines B_i must be well
        conditioned (condition number <= :data:`~gpd_jax.operators.MAX_CONDITION`)."""
        if self.dilatation == "standard":
            return []
        moment = self._dilatation_moment(data[0], scene.bonds)
        cond = operators.shape_tensor_condition(moment)
        message = ("the fourth moment Σ ω |ξ|² n⊗n⊗n⊗n V of the consistent dilatation is singular or ill-conditioned "
                   f"(condition number > max_condition = {operators.MAX_CONDITION:.3g}; collinear neighbours)")
        return [(~(cond <= operators.MAX_CONDITION), message)]

    def _moduli(self):
        lam, mu = lame(self.E, self.nu, self.plane)
        if self.dim == 3:
            return lam + 2 * mu / 3, 15 * mu
        return lam + mu, 8 * mu

    def nonlocal_dilatation(self, u, scene: Scene, data=None):
        """The nonlocal dilatation θ_i = Σ_j ω V_j (ξ·B_i ξ/|ξ|) e_ij [-] (N,)."""
        w, _, _, B = self.bond_data(scene) if data is None else data

        def bond(pi, pj, w, xi, r):
            (ui, Bi), (uj, _) = pi, pj
            return w * _quadratic(Bi, xi) / r * _extension(ui, uj, xi, r)

        return scene.bonds.pair_sum(bond, (u, B), w)

    def damaged_data(self, scene: Scene, data, survival):
        """The bond data and influence (w, m, f, B), ω of the bonds that survive with μ_ij:
        w' = μ w, ω' = μ ω, the weighted volume m'_i = Σ_j μ ω |ξ|² V_j, and B'_i = B_i m_i/m'_i,
        so that a broken bond leaves the weighted volume and the dilatation (B' = (d/m') I in a
        full family, the standard LPS dilatation of the surviving bonds; an intact particle keeps
        its B). A particle without surviving bonds has θ = 0 and no force."""
        w, m, f, B = data
        bonds = scene.bonds
        w = w * survival
        m_new = bonds.sum(w * bonds.length**2)
        if scene.has_ghosts:
            m_new = m_new[scene.ghost_source]
        alive = m_new > 0
        safe = jnp.where(alive, m_new, 1.0)
        B = B * jnp.where(alive, m / safe, 0.0)[:, None, None]
        return (w, safe, f, B), scene.influence() * survival

    def bond_state_energy(self, e, scene: Scene, data):
        """W_i = (κ/2) θ_i² + (α/(2 m_i)) Σ_j ω f (e_ij − θ_i |ξ|/d)² V_j with
        θ_i = Σ_j ω V_j (ξ·B_i ξ/|ξ|) e_ij (the energy of the class docstring)."""
        w, m, f, B = data
        bonds, d = scene.bonds, self.dim
        kappa, alpha = self._moduli()
        theta = bonds.sum(w * _quadratic(bonds.here(B), bonds.xi) / bonds.length * e)
        dev = bonds.sum(w * f * (e - bonds.here(theta) * bonds.length / d) ** 2)
        return 0.5 * kappa * theta**2 + 0.5 * alpha / m * dev

    def force_density(self, u, scene: Scene, data=None, survival=None):
        data = self.bond_data(scene) if data is None else data
        if survival is None:
            omega = scene.influence()
        else:
            data, omega = self.damaged_data(scene, data, survival)
        w, m, f, B = data
        bonds, d = scene.bonds, self.dim
        kappa, alpha = self._moduli()
        vol = scene.volume
        theta = self.nonlocal_dilatation(u, scene, data)

        def deviatoric(pi, pj, b, xi, r):
            (ui, th_i), (uj, _) = pi, pj
            w, f = b
            return w * f * (_extension(ui, uj, xi, r) - th_i * r / d) * r

        q = bonds.pair_sum(deviatoric, (u, theta), (w, f))  # Σ ω f e^d |ξ| V (zero when f = 1)
        a = kappa * theta - alpha * q / (d * m)
        c = alpha / m

        # t_ij + t_ji with t_ij = ∂W_i/∂e_ij / V_j = ω (a_i ξ·B_i ξ/|ξ| + c_i f e^d_ij),
        # e^d_ij = e_ij − θ_i |ξ|/d: the reverse bond's state from the far end's point values
        # (ω, f, e and ξ·Bξ are the same for the reverse bond)
        def force(pi, pj, b, xi, r):
            (ui, th_i, a_i, c_i, B_i), (uj, th_j, a_j, c_j, B_j, vj) = pi, pj
            om, f = b
            e = _extension(ui, uj, xi, r)
            t = om * ((a_i * _quadratic(B_i, xi) + a_j * _quadratic(B_j, xi)) / r
                      + f * (c_i * (e - th_i * r / d) + c_j * (e - th_j * r / d)))
            return (t * vj / r)[..., None] * xi

        pts_i = (u, theta, a, c, B)
        return bonds.pair_sum(lambda pi, pj, b, xi, r: force(pi[:5], pj, b, xi, r), pts_i + (vol,), (omega, f))

    def bond_stiffness(self, scene: Scene, data):
        # the direct (deviatoric) part of ∂f_i/∂u_j: α ω f (1/m_i + 1/m_j)
        _, m, f, _ = data
        _, alpha = self._moduli()
        inv_m = 1.0 / m
        return alpha * f * scene.influence() * (scene.bonds.here(inv_m) + scene.bonds.neighbour(inv_m))

    def stiffness_bound(self, scene: Scene, data):
        # the deviatoric spring plus the Gershgorin row sum of the dilatation energy's Hessian,
        # κ ω (|β_ij| S_i + |β_ji| S_j), β_ij = ξ·B_i ξ/|ξ| = ∂θ_i/∂e_ij / (ω V_j),
        # S_i = Σ_k ω |β_ik| V_k: without it the bound fails as ν → 1/2 (κ → ∞)
        w, _, _, B = data
        bonds = scene.bonds
        kappa, _ = self._moduli()
        beta_i = jnp.abs(_quadratic(bonds.here(B), bonds.xi)) / bonds.length
        beta_j = jnp.abs(_quadratic(bonds.neighbour(B), bonds.xi)) / bonds.length
        s = bonds.sum(w * beta_i)
        if scene.has_ghosts:
            s = s[scene.ghost_source]
        dil = kappa * scene.influence() * (beta_i * bonds.here(s) + beta_j * bonds.neighbour(s))
        return self.bond_stiffness(scene, data) + dil


def _pairs(dim: int):
    """The index pairs (a, b), a <= b, of a symmetric d × d tensor."""
    return [(a, b) for a in range(dim) for b in range(a, dim)]


def _solve_mandel(moment, dim: int):
    """Mandel components of the symmetric B with moment : B = I."""
    rhs = jnp.asarray([1.0 if a == b else 0.0 for a, b in _pairs(dim)], moment.dtype)
    return jnp.linalg.solve(moment, jnp.broadcast_to(rhs, moment.shape[:-1])[..., None])[..., 0]


def _from_mandel(v, dim: int):
    """(N, d, d) symmetric tensors from Mandel components (N, p)."""
    out = jnp.zeros(v.shape[:-1] + (dim, dim), v.dtype)
    for k, (a, b) in enumerate(_pairs(dim)):
        x = v[..., k] if a == b else v[..., k] / math.sqrt(2.0)
        out = out.at[..., a, b].set(x).at[..., b, a].set(x)
    return out


def _quadratic(B, xi):
    """ξ·B ξ for symmetric (..., d, d) B and bond vectors (..., d), written out like :func:`_dot`."""
    d = xi.shape[-1]
    return sum(B[..., a, b] * xi[..., a] * xi[..., b] for a in range(d) for b in range(d))


def _extension(ui, uj, xi, r):
    """The bond extension e_ij = ξ·η/|ξ| (linearised; the same for the reverse bond)."""
    return _dot(xi, uj - ui) / r


def _dot(a, b):
    """a · b over the last axis, written out (XLA:CPU reduces a trailing axis of 2 or 3 slowly)."""
    return sum(a[..., i] * b[..., i] for i in range(a.shape[-1]))


def _apply(a, xi):
    """a ξ on every bond for bond-broadcastable matrices a (..., d, d) and vectors ξ (..., d)."""
    return jnp.sum(a * xi[..., None, :], -1)


def _lattice_harmonic(n):
    """The lattice's degree-4 harmonic of unit bond directions n (..., d): cos 4θ =
    4 (n_x⁴ + n_y⁴) − 3 on the square lattice (2-D), n_x⁴ + n_y⁴ + n_z⁴ − 3/5 on the cubic one
    (3-D; the cubic harmonic, zero mean over the sphere). The fourth moment Σ_j w_ij n⊗n⊗n⊗n of
    a family with the lattice's symmetry is isotropic exactly when Σ_j w_ij h(n_ij) = 0."""
    p = sum(n[..., a] ** 4 for a in range(n.shape[-1]))
    return 4.0 * p - 3.0 if n.shape[-1] == 2 else p - 0.6


def _bond_harmonic(bonds):
    """:func:`_lattice_harmonic` of every bond."""
    return _lattice_harmonic(bonds.xi / bonds.length[..., None])


def _harmonics(bonds):
    """(1, the degree-4 harmonics of the bond direction) on every bond, (..., 3) in 2-D
    (1, cos 4θ, sin 4θ) and (..., 10) in 3-D (1 and the nine real spherical harmonics of
    degree 4, unnormalised, as polynomials in n = ξ/|ξ|)."""
    n = bonds.xi / bonds.length[..., None]
    if n.shape[-1] == 2:
        c, s = n[..., 0], n[..., 1]
        return jnp.stack([jnp.ones_like(c), 1.0 - 8.0 * (c * s) ** 2, 4.0 * c * s * (c * c - s * s)], -1)
    x, y, z = n[..., 0], n[..., 1], n[..., 2]
    x2, y2, z2 = x * x, y * y, z * z
    return jnp.stack([
        jnp.ones_like(x),
        35.0 * z2 * z2 - 30.0 * z2 + 3.0,
        x * z * (7.0 * z2 - 3.0), y * z * (7.0 * z2 - 3.0),
        (x2 - y2) * (7.0 * z2 - 1.0), x * y * (7.0 * z2 - 1.0),
        x * z * (x2 - 3.0 * y2), y * z * (3.0 * x2 - y2),
        x2 * x2 - 6.0 * x2 * y2 + y2 * y2, x * y * (x2 - y2),
    ], -1)


def _cloud_factor(weight, bonds):
    """The bond factor a + Σ_k b_k h_k(n) in the degree-4 harmonics h_k of the bond direction
    (:func:`_harmonics`: cos 4θ and sin 4θ in 2-D, the nine of degree 4 in 3-D) that removes
    them from the bond moment Σ_i Σ_j weight_ij h(n_ij) and keeps its mean, summed over the
    particles with a full family (a truncated family's moments are those of the surface, not
    of the cloud): Σ_j weight_ij >= 0.99 of the median in 2-D and >= 0.97 of the largest in
    3-D, where most particles of a small body lie within a horizon of its surface (in a bar
    8 spacings wide at m = 3, 6 % of them have a full family). The fourth moment Σ weight n⊗n⊗n⊗n,
    i.e. the deviatoric energy (LPS, weight ω |ξ|² V) or the stiffness tensor (bond-based,
    weight k |ξ|⁴ V) of every homogeneous strain, then has no degree-4 anisotropy in the bulk:
    it is isotropic for a lattice of any orientation, whose second moment is isotropic."""
    h = _harmonics(bonds)
    gram = bonds.sum(weight[..., None, None] * h[..., :, None] * h[..., None, :])  # (N, p, p) per particle
    total = gram[:, 0, 0]
    full = total >= (0.99 * jnp.median(total) if h.shape[-1] == 3 else 0.97 * jnp.max(total))
    gram = jnp.sum(jnp.where(full[:, None, None], gram, 0.0), 0)
    coef = jnp.linalg.solve(gram, gram[0, 0] * jnp.eye(h.shape[-1], dtype=gram.dtype)[0])
    return h @ coef


def _angular_factor(calibration: str, scene: Scene) -> str | None:
    """The angular bond factor that ``calibration`` (of a model) takes on ``scene``: "directional"
    (the square or cubic lattice's), "cloud" (:func:`_cloud_factor`) or None (plain bonds)."""
    if calibration == "continuum":
        return None
    if calibration == "auto":
        return "directional" if scene.lattice else "cloud"
    return calibration


def _lattice_stencil(scene: Scene):
    """Bond offsets, lengths and ω·V of the full square (2-D) or cubic (3-D) lattice
    neighbourhood of the scene's spacing and horizon (the bulk stencil of a regular grid)."""
    h, d = scene.particles.spacing, scene.dim
    reach = int(np.ceil(scene.bonds.radius / h))
    axes = np.meshgrid(*[np.arange(-reach, reach + 1)] * d, indexing="ij")
    off = np.stack([a.ravel() for a in axes], 1) * h
    r = np.linalg.norm(off, axis=1)
    keep = (r > 0) & (r < scene.bonds.radius)
    off, r = jnp.asarray(off[keep]), jnp.asarray(r[keep])
    cell = h * h * scene.material.thickness if d == 2 else h**3
    w = kernels.bond_weight(scene.kernel, r, scene.horizon, spacing=h) * cell
    return off, r, w


class Correspondence(Material):
    """Non-ordinary state-based correspondence model (Eq. 51-52):
    T_ij = ω S_i K_i^{-1} ξ_ij, f_i = Σ_j (T_ij − T_ji) V_j, with F from Eq. 50 and the first
    Piola-Kirchhoff stress S of small-strain linear elasticity (``law="linear"``) or St Venant-
    Kirchhoff (``law="svk"``).

    Zero-energy modes are controlled by Silling's (2017) bond-level stabilisation: with
    z_ij = η_ij − (F_i − I) ξ_ij, an extra force state G_s c ω z_ij / |ξ| (c the bond-based
    micromodulus of the same E) acts on each bond; it vanishes for affine deformations.
    ``stabilisation`` is G_s (0 switches it off).

    Damage (:mod:`gpd_jax.damage`) is not supported: a broken bond would leave the shape tensor
    K_i singular near a crack; a Scene with a damage model and this material is refused.
    """

    symmetric: ClassVar[bool] = False  # the stabilisation force is not an energy gradient

    law: str = eqx.field(static=True)
    stabilisation: float = eqx.field(static=True)

    def __init__(self, E, nu, density=7850.0, thickness=1.0, plane="plane_stress", law="linear", stabilisation=0.1):
        _init(self, E, nu, density, thickness, plane)
        self.law = law
        self.stabilisation = float(stabilisation)

    def __check_init__(self):
        choice("law", self.law, ("linear", "svk"))
        positive("stabilisation", self.stabilisation, allow_zero=True)

    def bond_data(self, scene: Scene):
        self.check_scene(scene)
        bonds = scene.bonds
        w = scene.influence()
        K = operators.shape_tensor(w, bonds, scene.volume)
        c = micromodulus(self.E, self.thickness, scene.horizon, self.plane, scene.kernel)
        return w, jnp.linalg.inv(K), c

    def data_checks(self, scene: Scene, data):
        """K_i must be well conditioned (:func:`~gpd_jax.operators.shape_tensor_condition` <=
        :data:`~gpd_jax.operators.MAX_CONDITION`)."""
        cond = operators.shape_tensor_condition(operators.shape_tensor(data[0], scene.bonds, scene.volume))
        message = ("the shape tensor K_i is singular or ill-conditioned "
                   f"(condition number > max_condition = {operators.MAX_CONDITION:.3g})")
        return [(~(cond <= operators.MAX_CONDITION), message)]

    def stress(self, F):
        """First Piola-Kirchhoff stress [Pa] for deformation gradients F (N, d, d)."""
        d = self.dim
        C = elasticity_tensor(self.E, self.nu, self.plane, d)
        eye = jnp.eye(d)
        if self.law == "linear":
            eps = 0.5 * (F + jnp.swapaxes(F, -1, -2)) - eye
            return jnp.einsum("abcd,ncd->nab", C, eps)
        green = 0.5 * (jnp.swapaxes(F, -1, -2) @ F - eye)
        return F @ jnp.einsum("abcd,ncd->nab", C, green)

    def force_density(self, u, scene: Scene, data=None, survival=None):
        if survival is not None:
            raise NotImplementedError("Correspondence does not support damage (bond survival)")
        w, Kinv, c = self.bond_data(scene) if data is None else data
        bonds, vol = scene.bonds, scene.volume

        def gradient(pi, pj, w, xi, r):  # ω (u_j − u_i) ⊗ ξ V_j
            (ui, _), (uj, vj) = pi, pj
            return (w * vj)[..., None, None] * (uj - ui)[..., :, None] * xi[..., None, :]

        H = bonds.pair_sum(gradient, (u, vol), w) @ Kinv  # F − I (Eq. 50)
        SK = self.stress(H + jnp.eye(self.dim)) @ Kinv

        # T_ij − T_ji = ω (S_i K_i^-1 + S_j K_j^-1) ξ_ij, since ξ_ji = −ξ_ij and ω is symmetric
        def force(pi, pj, w, xi, r):
            (ski, _), (skj, vj) = pi, pj
            return (w * vj)[..., None] * _apply(ski + skj, xi)

        f = bonds.pair_sum(force, (SK, vol), w)
        if self.stabilisation:
            gs = self.stabilisation

            def stabilise(pi, pj, w, xi, r):  # G_s c ω V_j z / |ξ|, z = 2η − (H_i + H_j) ξ
                (ui, hi), (uj, hj, vj) = pi, pj
                z = 2 * (uj - ui) - _apply(hi + hj, xi)
                return (gs * c * w * vj / r)[..., None] * z

            f = f + bonds.pair_sum(lambda pi, pj, *a: stabilise(pi[:2], pj, *a), (u, H, vol), w)
        return f

    def bond_stiffness(self, scene: Scene, data):
        # the bond-based spring of the same E, scaled by 1 + G_s: a stiffness proxy
        w, _, c = data
        return (1.0 + self.stabilisation) * c * w / scene.bonds.length


MODELS = {"bond": BondBased, "lps": StateBased, "correspondence": Correspondence}
